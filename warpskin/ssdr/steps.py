"""The two steps of the SSDR alternation, each owning its device buffers.

* :class:`TransformFitter` - rigid bone transforms for fixed weights: per-bone
  and per-bone-pair moments of the weights (one O(N K T) pass), then a
  Gauss-Seidel weighted absolute orientation per frame, independent of N.
* :class:`WeightStep` - K-sparse weights for fixed transforms: one exact
  non-negative, affine solve per vertex over its candidate bones.

Shared by SSDR (:mod:`warpskin.ssdr.solver`), its clustering, skeleton
extraction and weight reduction.
"""

from __future__ import annotations

import contextlib
import os

import numpy as np
import warp as wp

from ..kernels.segments import build_segments
from ..kernels.sums import scratch_array
from ..problem import DeviceAnimation
from . import kernels_moments as km
from . import kernels_subspace as kss
from . import kernels_transforms as kt
from . import kernels_weights as kw
from .joints import JointConstraints
from .subspace import Subspace


class TransformFitter:
    """Fits rigid bone transforms to fixed weights; owns the moment buffers.

    ``schedule``: how the transform update is spread over threads (see
    :func:`warpskin.ssdr.kernels_transforms.transform_schedule`; default: by device).
    Once the bone count is fixed, :meth:`fit` allocates nothing (graph capture).
    """

    def __init__(self, data: DeviceAnimation, bone_count: int, schedule: str | None = None):
        d = data.device
        self.schedule = schedule
        self.scratch: dict = {}
        self._joints: JointConstraints | None = None
        self._levels: kt.LevelScratch | None = None
        self.data = data
        self.frame_mom = wp.empty((data.frame_count, bone_count), dtype=wp.mat44d, device=d)
        self.pair_mom = wp.empty((bone_count, bone_count), dtype=wp.mat44d, device=d)
        self.counts = wp.empty(bone_count, dtype=wp.int32, device=d)
        self.neighbours = wp.empty((bone_count, bone_count), dtype=wp.int32, device=d)
        self.segments = None
        self._unshared = False  # set by moments(): every vertex on one bone
        self._side: "wp.Stream | None" = None

    def moments(
        self, indices: wp.array, weights: wp.array, bone_count: int, subspace: "Subspace | None" = None
    ) -> None:
        """Moment tables of the given sparse weights (``pair_mom`` is then readable).

        With ``subspace``, the frame moments are those of the subspace-projected
        frames: O(N r) instead of O(N T), close enough for the clustering.
        """
        data = self.data
        self._unshared = indices.shape[1] == 1
        self.segments = build_segments(indices, weights, bone_count, out=self.segments)
        if bone_count == self.pair_mom.shape[0]:
            self._frame, self._pair = self.frame_mom, self.pair_mom
            counts, neighbours = self.counts, self.neighbours
        else:
            # Fewer bones (the clustering's levels): tables of that size, kept while the count
            # stays, so that a level's rounds allocate nothing after the first (graph capture).
            d, t, b = data.device, data.frame_count, bone_count
            self._frame = scratch_array(self.scratch, "frame_mom", (t, b), wp.mat44d, d)
            self._pair = scratch_array(self.scratch, "pair_mom", (b, b), wp.mat44d, d)
            counts = scratch_array(self.scratch, "counts", (b,), wp.int32, d)
            neighbours = scratch_array(self.scratch, "neighbours", (b, b), wp.int32, d)
        # On CUDA the pair moments run on a second stream beside the frame moments (both only
        # read the segments): on a small mesh each is a few short latency-bound kernels that
        # leave most of the GPU idle. Forked from and joined back to the current stream, so a
        # graph capture records the two branches (and an eager caller sees one ordered stream).
        side, main = self._streams()
        with wp.ScopedStream(side) if side is not None else contextlib.nullcontext():
            self._pair = km.pair_moments(data.rest, indices, weights, self.segments, bone_count, out=self._pair,
                                         scratch=self.scratch)  # fmt: skip
            self._counts, self._neighbours = km.pair_neighbours(self._pair, counts, neighbours)
        if subspace is None:
            self._frame = km.frame_moments(data.frames, data.rest, weights, self.segments, bone_count,
                                           out=self._frame, scratch=self.scratch)  # fmt: skip
        else:
            self._frame = kss.subspace_frame_moments(
                subspace.basis, subspace.coeffs, data.rest, self.segments, bone_count, out=self._frame
            )
        if side is not None:
            main.wait_stream(side)

    def _streams(self) -> tuple["wp.Stream | None", "wp.Stream | None"]:
        # (second stream, current stream) of :meth:`moments`; (None, None) on the CPU or where
        # WARPSKIN_SIDE_STREAM=0 (for A/B runs; the same sums either way: the horse's warm solve
        # 0.161 -> 0.156 s with it on an H100, the same E_RMS to 16 digits, results/gpu_h100_s30).
        d = self.data.device
        if not d.is_cuda or os.environ.get("WARPSKIN_SIDE_STREAM", "1").strip() == "0":
            return None, None
        if self._side is None:
            self._side = wp.Stream(d)
        return self._side, wp.get_stream(d)

    def move_vertices(self, old: np.ndarray, new: np.ndarray, bone_count: int, most: float = 0.25) -> bool:
        """Moment tables of one-bone-a-vertex labels ``new`` from those of the last :meth:`moments`
        (or move) of labels ``old`` (both [N] int32, weight one), where few vertices moved.

        A k-means round of the clustering moves a few percent of the vertices: their moments
        alone cost that share of a fresh pass over the frames. Returns False, changing nothing,
        where the last tables were not of one bone a vertex at ``bone_count`` bones, or more than
        ``most`` of the vertices moved (their two slots each then cost at least half of a fresh pass).
        """
        if not self._unshared or self._pair.shape[0] != bone_count or old.shape != new.shape:
            return False
        moved = np.flatnonzero(old != new).astype(np.int32)
        if moved.size > most * new.size:
            return False
        if moved.size == 0:
            return True
        # Slots: each moved vertex leaves its old bone (-1) and joins its new one (+1), grouped by bone.
        bones = np.concatenate([old[moved], new[moved]])
        order = np.argsort(bones, kind="stable")
        vertex = np.concatenate([moved, moved])[order]
        weight = np.repeat(np.array([-1.0, 1.0]), moved.size)[order]
        offsets = np.searchsorted(bones[order], np.arange(bone_count + 1)).astype(np.int32)
        d = self.data.device
        km.add_moves(self.data.frames, self.data.rest, wp.array(vertex, dtype=wp.int32, device=d),
                     wp.array(weight, dtype=wp.float64, device=d), wp.array(offsets, dtype=wp.int32, device=d),
                     bone_count, self._frame, self._pair, scratch=self.scratch)  # fmt: skip
        return True

    def update(
        self, transforms: wp.array, sweeps: int, joints: "JointConstraints | None" = None,
        locked: wp.array | None = None,
    ) -> None:  # fmt: skip
        """Gauss-Seidel transform update from the last :meth:`moments` (columns [0, bone_count)).

        ``locked`` ([bone_count] int32, nonzero: locked) bones keep their transforms
        exactly; the others are fitted around them.
        """
        if self._unshared and joints is None and locked is None:
            # One bone a vertex: no two bones share a vertex, so each updates on its own.
            kt.update_unshared(self._frame, self._pair, transforms, sweeps=sweeps)
            return
        if locked is not None:
            kt.lock_bones(self._pair, locked)
        b = self._pair.shape[0]
        if joints is None:
            # Kept between calls: building them is a host-to-device copy.
            if self._joints is None or self._joints.pivot_bone.shape[0] != b:
                self._joints = JointConstraints.empty(b, transforms.device)
            joints = self._joints
        if kt.use_levels(transforms.device, self.schedule):
            if self._levels is None or self._levels.level.shape[0] != b:
                self._levels = kt.LevelScratch.make(b, transforms.device)
        kt.update_transforms(
            self._frame, self._pair, self._counts, self._neighbours, transforms, sweeps=sweeps, joints=joints,
            schedule=self.schedule, scratch=self._levels,
        )  # fmt: skip

    def fit(
        self,
        indices: wp.array,
        weights: wp.array,
        bone_count: int,
        transforms: wp.array,
        sweeps: int,
        subspace: "Subspace | None" = None,
    ) -> None:
        """Update ``transforms[:, :bone_count]`` in place (transforms may have more columns:
        the clustering grows into the array)."""
        self.moments(indices, weights, bone_count, subspace)
        self.update(transforms, sweeps)


def identity_transforms(frame_count: int, bone_count: int, device) -> wp.array:
    eye = np.tile(np.eye(4), (frame_count, bone_count, 1, 1))
    return wp.array(eye, dtype=wp.mat44d, device=device)




class WeightStep:
    """The per-vertex weight solve, with its buffers: current and next weights,
    candidate bones, per-vertex errors.

    Candidates of a vertex: the bones it and its mesh neighbours use, plus
    ``extra`` bones (the best single-bone fits, refreshed by :meth:`solve`
    with ``screen=True``, or fixed by the caller). ``neighbour_weights``
    holds the smoothness weights of the mesh edges (zero: no smoothing).

    Attributes:
        indices, weights: the current K-sparse weights, [N, K] int32 / float64.
        errors: each vertex's fit error after the last solve, [N] float64.
        extra: [N, C] extra candidates (-1: none).
        neighbour_weights: smoothness weight per adjacency entry, float64.
        swap_passes: sweeps of the K-subset swap search after the truncation (0: none).
    """

    def __init__(self, data: DeviceAnimation, subspace: Subspace, bone_count: int, max_influences: int,
                 *, extra_candidates: int = 4, screen_rank: int = 12, swap_passes: int = 2):  # fmt: skip
        d = data.device
        n, k = data.vertex_count, int(max_influences)
        self.data, self.subspace = data, subspace
        self.bone_count = int(bone_count)
        self.screen_rank = int(screen_rank)
        self.swap_passes = int(swap_passes)
        self.indices = wp.zeros((n, k), dtype=wp.int32, device=d)
        self.weights = wp.zeros((n, k), dtype=wp.float64, device=d)
        self._next_indices = wp.empty_like(self.indices)
        self._next_weights = wp.empty_like(self.weights)
        self.errors = wp.zeros(n, dtype=wp.float64, device=d)
        # sum_t A_t^T v'_t for the current weights and the transforms they were solved for
        # (what the rest fit reads); None when the weights were set, not solved.
        self._rest_rhs = wp.zeros(n, dtype=wp.vec3d, device=d)
        self.rest_rhs: wp.array | None = None
        self._total = wp.zeros(1, dtype=wp.float64, device=d)
        self.extra = wp.full((n, max(int(extra_candidates), 1)), -1, dtype=wp.int32, device=d)
        self.neighbour_weights = wp.zeros(max(data.adj.shape[0], 1), dtype=wp.float64, device=d)
        self.gram_q = wp.empty((bone_count, bone_count), dtype=wp.mat44d, device=d)
        self._all_alive = wp.ones(bone_count, dtype=wp.int32, device=d)
        self._basis = wp.empty((bone_count, subspace.rank), dtype=wp.vec4, device=d)
        # The transforms' point rows that the CPU's weight solve reads (CUDA's reads the table).
        self._rows = wp.empty((bone_count, data.frame_count, 3) if d.is_cpu else (0, 0, 3), dtype=wp.vec4d, device=d)

    def start_from_labels(self, labels: wp.array) -> None:
        """Every vertex wholly on its cluster's bone (the clustering's answer)."""
        n, k = self.indices.shape
        idx = np.zeros((n, k), np.int32)
        idx[:, 0] = labels.numpy()
        w = np.zeros((n, k))
        w[:, 0] = 1.0
        self.indices.assign(idx)
        self.weights.assign(w)
        self.rest_rhs = None

    def start_from(self, indices: np.ndarray, weights: np.ndarray) -> None:
        """Given sparse weights [N, K] as the starting point."""
        self.indices.assign(np.ascontiguousarray(indices, dtype=np.int32))
        self.weights.assign(np.ascontiguousarray(weights, dtype=np.float64))
        self.rest_rhs = None

    def solve(self, transforms: wp.array, *, screen: bool, alive: wp.array | None = None) -> float:
        """New weights for ``transforms`` [T, B]; returns the total squared fit error.

        Args:
            transforms: the bones' skinning transforms (normalised units).
            screen: refresh ``extra`` with the best single-bone fits over all bones first.
            alive: [B] int32, 0 for bones no vertex may use (pruned ones).
        """
        self.solve_next(transforms, screen=screen, alive=alive)
        self.indices, self._next_indices = self._next_indices, self.indices
        self.weights, self._next_weights = self._next_weights, self.weights
        return float(self.total.numpy()[0])

    @property
    def total(self) -> wp.array:
        """[1] float64 on the device: the total squared fit error of the last solve."""
        return self._total

    @property
    def next_indices(self) -> wp.array:
        """Where :meth:`solve_next` writes the new indices (the current ones are read)."""
        return self._next_indices

    @property
    def next_weights(self) -> wp.array:
        """Where :meth:`solve_next` writes the new weights."""
        return self._next_weights

    def solve_next(self, transforms: wp.array, *, screen: bool, alive: wp.array | None = None) -> None:
        """:meth:`solve` without its host read and buffer swap: the new weights go to
        ``next_indices`` / ``next_weights``, their error to ``total``, all on the device.
        Allocates nothing and waits for nothing (it can be captured in a CUDA graph)."""
        data, sub, b = self.data, self.subspace, self.bone_count
        if alive is None and transforms.shape[1] == self._all_alive.shape[0]:
            alive = self._all_alive
        km.transform_gram(transforms, out=self.gram_q)
        kss.bone_basis(sub.basis, transforms, b, out=self._basis)
        if screen:
            kss.screen_bones(sub.coeffs, data.rest, self._basis, self.gram_q, b, self.extra, rank=self.screen_rank,
                             alive=alive)  # fmt: skip
        kw.solve_weights(
            data.frames, data.rest, transforms, self.gram_q, sub.coeffs, self._basis, data.traj_sq,
            data.adj_offsets, data.adj, self.extra, self.indices, self.weights, self.neighbour_weights,
            self._next_indices, self._next_weights, self.errors, rest_rhs=self._rest_rhs, rows=self._rows,
            rank=self.screen_rank,
            alive=alive, swaps=self.swap_passes,
        )  # fmt: skip
        self.rest_rhs = self._rest_rhs
        wp.utils.array_sum(self.errors, out=self._total)

    def undo(self) -> None:
        """Back to the weights before the last :meth:`solve` (``errors`` then belong to that solve)."""
        self.indices, self._next_indices = self._next_indices, self.indices
        self.weights, self._next_weights = self._next_weights, self.weights
        self.rest_rhs = None
