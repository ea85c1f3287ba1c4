"""The problem on the device: an animation in normalised units, its trajectory
subspace, and the fit of rigid bone transforms to fixed weights.

Shared by the solvers (SSDR, skeleton extraction); orchestration only, the
work is in ``kernels/``. Normalised units (rest box centred, diagonal 1) keep
float32 frames accurate at any unit scale and make E_RMS = 1000 * RMS.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from .animation import MeshAnimation, vertex_adjacency
from .errors import InputError
from .kernels import moments as km
from .kernels import prep
from .kernels import subspace as kss
from .kernels import transforms as kt
from .kernels.segments import build_segments


def check_problem(anim: MeshAnimation, bones: int, max_influences: int) -> None:
    """Raise :class:`InputError` for bone or influence counts the data cannot support."""
    where = anim.source or anim.name
    if int(bones) < 1:
        raise InputError(f"`bones` must be at least 1, got {bones}")
    if int(max_influences) < 1:
        raise InputError(f"`max_influences` must be at least 1, got {max_influences}")
    if bones > anim.vertex_count:
        raise InputError(f"{bones} bones asked for but the mesh has only {anim.vertex_count} vertices", where)


@dataclass
class DeviceAnimation:
    """An animation on the device, in normalised units.

    Attributes:
        frames: poses, [T, N] vec3 (float32), ``(p - center) / scale``.
        rest: rest points, [N] vec3d.
        traj_sq: ``sum_t |v'_ti|^2`` per vertex, [N] float64.
        adj_offsets, adj: one-ring neighbours in CSR form (int32).
        center, scale: the normalisation (scale = rest bounding-box diagonal).
    """

    frames: wp.array
    rest: wp.array
    traj_sq: wp.array
    adj_offsets: wp.array
    adj: wp.array
    center: np.ndarray
    scale: float

    @property
    def device(self):
        return self.rest.device

    @property
    def vertex_count(self) -> int:
        return self.rest.shape[0]

    @property
    def frame_count(self) -> int:
        return self.frames.shape[0]


def upload(anim: MeshAnimation, device) -> DeviceAnimation:
    """Copy ``anim`` to ``device`` and normalise it there."""
    lo, hi = anim.rest.min(axis=0), anim.rest.max(axis=0)
    center = 0.5 * (lo + hi)
    scale = float(np.linalg.norm(hi - lo))
    offsets, neighbours = vertex_adjacency(anim.face_counts, anim.face_indices, anim.vertex_count)
    frames = wp.array(anim.frames, dtype=wp.vec3, device=device)
    prep.normalise_in_place(frames, center.astype(np.float32), 1.0 / scale)
    rest = wp.array((anim.rest - center) / scale, dtype=wp.vec3d, device=device)
    return DeviceAnimation(
        frames=frames,
        rest=rest,
        traj_sq=prep.trajectory_norms(frames),
        adj_offsets=wp.array(offsets, dtype=wp.int32, device=device),
        adj=wp.array(neighbours if neighbours.size else np.zeros(1, np.int32), dtype=wp.int32, device=device),
        center=center,
        scale=scale,
    )


@dataclass
class Subspace:
    """Principal directions of the vertex trajectories (see kernels/subspace.py).

    Attributes:
        basis: U, [T, r] of vec3 (float32).
        coeffs: ``U^T f_i`` per vertex, [N, r] float32.
    """

    basis: wp.array
    coeffs: wp.array

    @property
    def rank(self) -> int:
        return self.basis.shape[1]


def build_subspace(
    data: DeviceAnimation, max_rank: int = 48, residual: float = 1e-5, samples: int = 2048, keep: int | None = None
) -> Subspace:
    """Smallest basis keeping all but ``residual`` of the trajectory energy (at most ``max_rank``).

    Principal directions of the stacked trajectories of ``samples`` evenly
    spaced vertices, by a randomised SVD (only the leading directions are
    needed, and 3T can be in the thousands). ``keep`` returns only that many
    leading directions (the sketch is the same, so they are too).
    """
    n, t = data.vertex_count, data.frame_count
    picks = np.unique(np.linspace(0, n - 1, min(n, samples)).astype(np.int32))
    sample = kss.gather(data.frames, wp.array(picks, dtype=wp.int32, device=data.device)).numpy()
    x = sample.astype(np.float64).transpose(1, 0, 2).reshape(picks.size, 3 * t)
    width = min(max_rank + 10, *x.shape)
    rng = np.random.default_rng(0)
    y = x @ rng.standard_normal((3 * t, width))
    for _ in range(2):
        # Power iterations sharpen the leading directions; QR keeps them independent.
        y, _ = np.linalg.qr(y)
        y = x @ (x.T @ y)
    q, _ = np.linalg.qr(y)
    _, sigma, vt = np.linalg.svd(q.T @ x, full_matrices=False)
    energy = max(float(np.sum(x * x)), 1e-300)
    left = 1.0 - np.cumsum(sigma**2) / energy
    rank = int(min(max_rank, sigma.size, 1 + np.searchsorted(-left, -residual)))
    if keep is not None:
        rank = max(1, min(rank, int(keep)))
    basis_np = vt[:rank].T.reshape(t, 3, rank).transpose(0, 2, 1)
    basis = wp.array(np.ascontiguousarray(basis_np, dtype=np.float32), dtype=wp.vec3, device=data.device)
    return Subspace(basis=basis, coeffs=kss.project(data.frames, basis))


class TransformFitter:
    """Fits rigid bone transforms to fixed weights; owns the moment buffers."""

    def __init__(self, data: DeviceAnimation, bone_count: int):
        d = data.device
        self.data = data
        self.frame_mom = wp.empty((data.frame_count, bone_count), dtype=wp.mat44d, device=d)
        self.pair_mom = wp.empty((bone_count, bone_count), dtype=wp.mat44d, device=d)
        self.counts = wp.empty(bone_count, dtype=wp.int32, device=d)
        self.neighbours = wp.empty((bone_count, bone_count), dtype=wp.int32, device=d)
        self.segments = None

    def moments(
        self, indices: wp.array, weights: wp.array, bone_count: int, subspace: "Subspace | None" = None
    ) -> None:
        """Moment tables of the given sparse weights (``pair_mom`` is then readable).

        With ``subspace``, the frame moments are those of the subspace-projected
        frames: O(N r) instead of O(N T), close enough for the clustering.
        """
        data = self.data
        self.segments = build_segments(indices, weights, bone_count, out=self.segments)
        self._frame = self.frame_mom if bone_count == self.frame_mom.shape[1] else None
        self._pair = self.pair_mom if bone_count == self.pair_mom.shape[0] else None
        self._pair = km.pair_moments(data.rest, indices, weights, self.segments, bone_count, out=self._pair)
        self._counts, self._neighbours = km.pair_neighbours(
            self._pair,
            self.counts if bone_count == self.counts.shape[0] else None,
            self.neighbours if bone_count == self.neighbours.shape[0] else None,
        )
        if subspace is None:
            self._frame = km.frame_moments(data.frames, data.rest, weights, self.segments, bone_count, out=self._frame)
        else:
            self._frame = kss.subspace_frame_moments(
                subspace.basis, subspace.coeffs, data.rest, self.segments, bone_count, out=self._frame
            )

    def update(self, transforms: wp.array, sweeps: int, joints: "kt.JointConstraints | None" = None) -> None:
        """Gauss-Seidel transform update from the last :meth:`moments` (columns [0, bone_count))."""
        kt.update_transforms(
            self._frame, self._pair, self._counts, self._neighbours, transforms, sweeps=sweeps, joints=joints
        )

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


def to_world(transforms: np.ndarray, center: np.ndarray, scale: float) -> np.ndarray:
    """Undo the normalisation: ``A M A^-1`` with ``A = [scale I, center; 0, 1]``."""
    out = transforms.copy()
    r = transforms[..., :3, :3]
    out[..., :3, 3] = scale * transforms[..., :3, 3] + center - r @ center
    out[..., 3, :] = (0.0, 0.0, 0.0, 1.0)
    return out
