"""Part I: smooth skinning decomposition with rigid bones (Le & Deng 2012).

Orchestration only: the per-vertex and per-frame work is in ``kernels/``.
The solver works in normalised units (rest box centred, diagonal 1), which
keeps float32 frames accurate at any unit scale and makes E_RMS = 1000 * RMS.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import warp as wp

from .animation import MeshAnimation, vertex_adjacency
from .device import init_warp
from .errors import InputError, SolveError
from .kernels import clustering as kc
from .kernels import moments as km
from .kernels import prep
from .kernels import skinning as ks
from .kernels import subspace as kss
from .kernels import transforms as kt
from .kernels import weights as kw
from .kernels.segments import build_segments
from .metrics import stats_from_sums
from .model import Decomposition, Skeleton, Skinning

ProgressCallback = Callable[[int, float], None]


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


def build_subspace(data: DeviceAnimation, max_rank: int = 48, residual: float = 1e-5, samples: int = 2048) -> Subspace:
    """Smallest basis keeping all but ``residual`` of the trajectory energy (at most ``max_rank``).

    Principal directions of the stacked trajectories of ``samples`` evenly
    spaced vertices, by a randomised SVD (only the leading directions are
    needed, and 3T can be in the thousands).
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

    def fit(
        self,
        indices: wp.array,
        weights: wp.array,
        bone_count: int,
        transforms: wp.array,
        sweeps: int,
        subspace: "Subspace | None" = None,
    ) -> None:
        """Update ``transforms[:, :bone_count]`` in place (transforms may have more columns).

        With ``subspace``, the frame moments are those of the subspace-projected
        frames: O(N r) instead of O(N T), close enough for the clustering.
        """
        data = self.data
        self.segments = build_segments(indices, weights, bone_count, out=self.segments)
        frame_mom = self.frame_mom if bone_count == self.frame_mom.shape[1] else None
        pair_mom = self.pair_mom if bone_count == self.pair_mom.shape[0] else None
        pair_mom = km.pair_moments(data.rest, indices, weights, self.segments, bone_count, out=pair_mom)
        counts, neighbours = km.pair_neighbours(
            pair_mom,
            self.counts if bone_count == self.counts.shape[0] else None,
            self.neighbours if bone_count == self.neighbours.shape[0] else None,
        )
        if subspace is None:
            frame_mom = km.frame_moments(data.frames, data.rest, weights, self.segments, bone_count, out=frame_mom)
        else:
            frame_mom = kss.subspace_frame_moments(
                subspace.basis, subspace.coeffs, data.rest, self.segments, bone_count, out=frame_mom
            )
        # Only columns [0, bone_count) are read or written: the clustering grows into the array.
        kt.update_transforms(frame_mom, pair_mom, counts, neighbours, transforms, sweeps=sweeps)


def _identity_transforms(frame_count: int, bone_count: int, device) -> wp.array:
    eye = np.tile(np.eye(4), (frame_count, bone_count, 1, 1))
    return wp.array(eye, dtype=wp.mat44d, device=device)


def cluster_bones(
    data: DeviceAnimation,
    bone_count: int,
    seed: int = 0,
    rounds: int = 10,
    fitter: TransformFitter | None = None,
    subspace: Subspace | None = None,
    screen_rank: int = 12,
    subspace_fits: bool = False,
):
    """Clustering initialisation: every vertex on one of exactly ``bone_count`` bones.

    Starts from one cluster; at each level splits the clusters that explain
    their vertices worst (seeds: two far-apart vertices in trajectory space,
    the first chosen with a ``seed``-dependent jitter), then runs ``rounds``
    k-means rounds (fit each cluster's rigid motion per frame by Kabsch, move
    every vertex to the bone that predicts its trajectory best, ranked in the
    trajectory subspace). Empty clusters are dropped and re-split, never left
    to produce NaNs. ``screen_rank`` leading subspace directions rank the bones
    (a coarse ranking is enough to assign clusters, and it is the costly step).
    ``subspace_fits`` also fits the clusters' motions to the subspace-projected
    frames (O(N r) per fit instead of O(N T): for long sequences).

    Returns:
        (labels [N] int32 on the device, transforms [T, bone_count] mat44d).
    """
    d = data.device
    n = data.vertex_count
    fitter = fitter or TransformFitter(data, bone_count)
    subspace = subspace or build_subspace(data)
    labels = wp.zeros(n, dtype=wp.int32, device=d)
    spare = wp.zeros(n, dtype=wp.int32, device=d)
    ones = wp.array(np.ones((n, 1)), dtype=wp.float64, device=d)
    errors = wp.zeros(n, dtype=wp.float64, device=d)
    scratch = [wp.zeros(n, dtype=wp.float64, device=d) for _ in range(3)]
    transforms = _identity_transforms(data.frame_count, bone_count, d)
    gram_q = wp.empty((bone_count, bone_count), dtype=wp.mat44d, device=d)
    basis = wp.empty((bone_count, subspace.rank), dtype=wp.vec4, device=d)
    unsplittable: set[int] = set()

    def fit(nb: int) -> None:
        fitter.fit(labels.reshape((n, 1)), ones, nb, transforms, sweeps=1, subspace=subspace if subspace_fits else None)

    def reassign(nb: int) -> None:
        # New labels into `spare`, approximate fit errors into `errors`.
        km.transform_gram(transforms, nb, out=gram_q)
        kss.bone_basis(subspace.basis, transforms, nb, out=basis)
        kss.reassign(
            subspace.coeffs, data.rest, basis, gram_q, nb, labels, data.traj_sq, spare, errors, rank=screen_rank
        )

    nb = 1
    fit(nb)
    reassign(nb)
    for _level in range(4 * bone_count + 16):
        segments = build_segments(labels.reshape((n, 1)), ones, nb)
        if nb == bone_count and (np.diff(segments.offsets.numpy()) > 0).all():
            return labels, transforms
        counts = np.diff(segments.offsets.numpy())
        if (counts == 0).any():
            # Drop empty clusters; their slots are refilled by the next splits.
            keep = np.flatnonzero(counts > 0)
            mapping = np.full(nb, -1, np.int32)
            mapping[keep] = np.arange(keep.size, dtype=np.int32)
            kc.relabel(labels, wp.array(mapping, dtype=wp.int32, device=d))
            full = transforms.numpy()
            full[:, : keep.size] = full[:, keep]
            transforms.assign(full)
            unsplittable = {int(mapping[c]) for c in unsplittable if mapping[c] >= 0}
            nb = int(keep.size)
            continue
        cluster_err = wp.zeros(nb, dtype=wp.float64, device=d)
        kc.segment_sum(errors, segments.order, segments.offsets, cluster_err)
        err_host = cluster_err.numpy()
        order = [int(c) for c in np.argsort(-err_host, kind="stable") if counts[c] >= 2 and int(c) not in unsplittable]
        chosen = order[: min(nb, bone_count - nb)]
        if not chosen:
            raise SolveError(
                f"cannot make {bone_count} distinct bones: only {nb} groups of vertices move differently"
            )
        active = np.zeros(nb, np.int32)
        active[chosen] = 1
        active_d = wp.array(active, dtype=wp.int32, device=d)
        seeds = wp.zeros(nb, dtype=wp.int32, device=d)
        kc.jittered(errors, seed + 7919 * nb, scratch[0])
        kc.segment_argmax(scratch[0], segments.order, segments.offsets, active_d, seeds)
        # Two passes of "farthest from" approximate the cluster's farthest pair.
        kss.seed_distance(subspace.coeffs, data.rest, labels, seeds, scratch[0])
        seed_a = wp.zeros(nb, dtype=wp.int32, device=d)
        kc.segment_argmax(scratch[0], segments.order, segments.offsets, active_d, seed_a)
        kss.seed_distance(subspace.coeffs, data.rest, labels, seed_a, scratch[1])
        seed_b = wp.zeros(nb, dtype=wp.int32, device=d)
        kc.segment_argmax(scratch[1], segments.order, segments.offsets, active_d, seed_b)
        kss.seed_distance(subspace.coeffs, data.rest, labels, seed_b, scratch[2])
        new_label_of = np.full(nb, -1, np.int32)
        a_host, b_host = seed_a.numpy(), seed_b.numpy()
        dist_a = scratch[1].numpy()
        full = transforms.numpy()
        made = 0
        for c in chosen:
            if a_host[c] == b_host[c] or dist_a[b_host[c]] <= 0.0:
                unsplittable.add(c)
                continue
            new_label_of[c] = nb + made
            full[:, nb + made] = full[:, c]
            made += 1
        if made == 0:
            continue
        transforms.assign(full)
        kc.split(scratch[1], scratch[2], wp.array(new_label_of, dtype=wp.int32, device=d), labels)
        # The seed itself always starts the new cluster (ties keep the others home).
        lab = labels.numpy()
        for c in chosen:
            if new_label_of[c] >= 0:
                lab[b_host[c]] = new_label_of[c]
        labels.assign(lab)
        nb += made
        for _ in range(rounds):
            fit(nb)
            reassign(nb)
            labels, spare = spare, labels
        fit(nb)
    raise SolveError(f"the clustering could not settle on {bone_count} distinct bones (reached {nb})")


def check_problem(anim: MeshAnimation, bones: int, max_influences: int) -> None:
    """Raise :class:`InputError` for bone or influence counts the data cannot support."""
    where = anim.source or anim.name
    if int(bones) < 1:
        raise InputError(f"--bones must be at least 1, got {bones}")
    if int(max_influences) < 1:
        raise InputError(f"--max-influences must be at least 1, got {max_influences}")
    if bones > anim.vertex_count:
        raise InputError(f"{bones} bones asked for but the mesh has only {anim.vertex_count} vertices", where)


def decompose(
    anim: MeshAnimation,
    bones: int,
    max_influences: int = 4,
    iterations: int = 30,
    tolerance: float = 1e-3,
    device: str = "cpu",
    seed: int = 0,
    *,
    transform_sweeps: int = 3,
    init_rounds: int = 10,
    global_candidates: int = 4,
    global_every: int = 2,
    fast_init: bool = False,
    screen_rank: int = 12,
    callback: ProgressCallback | None = None,
) -> Decomposition:
    """SSDR: rigid bones and K-sparse skinning weights that reproduce ``anim``.

    Alternates per-frame rigid transform updates (Gauss-Seidel over bones,
    weighted absolute orientation from per-bone moments) with per-vertex
    weight solves (non-negative, affine, at most ``max_influences``
    nonzeros, exact), after a clustering initialisation that gives exactly
    ``bones`` bones.

    Args:
        anim: the animation (see :func:`warpskin.load_animation`).
        bones: number of bones B (1 <= B <= vertex count).
        max_influences: K, the most bones per vertex.
        iterations: most rounds of (transforms, weights).
        tolerance: stop when a round improves the squared error by less than this fraction.
        device: Warp device, ``"cpu"`` or ``"cuda:0"``.
        seed: seeds the clustering; the same seed on the same device gives the same result.
        transform_sweeps: Gauss-Seidel sweeps over the bones per transform update.
        init_rounds: k-means rounds after each split of the clustering.
        global_candidates: per vertex, this many best single-bone fits over all
            bones join its weight candidates (0: mesh neighbours' bones only).
        global_every: refresh those global candidates every this many rounds.
        fast_init: fit the clustering's motions in the trajectory subspace
            (much cheaper for long sequences; a slightly different start).
        screen_rank: leading trajectory-subspace directions used to rank bones
            for a vertex (rankings only: every kept fit is exact).
        callback: called as ``callback(iteration, e_rms)`` after every round.

    Returns:
        A :class:`Decomposition` with free (unparented) bones; ``report`` holds
        ``e_rms``, ``max_error``, ``frame_e_rms``, ``history``, ``seconds`` and the settings.
    """
    start = time.perf_counter()
    anim.validate()
    check_problem(anim, bones, max_influences)
    if not 0 <= int(global_candidates) <= 8:
        raise ValueError(f"global_candidates must be in [0, 8], got {global_candidates}")
    bones = int(bones)
    k = int(min(max_influences, bones))
    dev = init_warp(device)
    with wp.ScopedDevice(dev):
        phases = {}
        mark = time.perf_counter()
        data = upload(anim, dev)
        fitter = TransformFitter(data, bones)
        subspace = build_subspace(data)
        wp.synchronize_device(dev)
        phases["upload_seconds"] = time.perf_counter() - mark
        mark = time.perf_counter()
        labels, transforms = cluster_bones(
            data, bones, seed=seed, rounds=init_rounds, fitter=fitter, subspace=subspace,
            screen_rank=screen_rank, subspace_fits=fast_init,
        )
        wp.synchronize_device(dev)
        phases["init_seconds"] = time.perf_counter() - mark
        mark = time.perf_counter()
        indices, weights, history, clock, rounds = _alternate(
            data, fitter, subspace, labels, transforms, bones, k, iterations, tolerance,
            transform_sweeps, global_candidates, global_every, screen_rank, callback,
        )
        wp.synchronize_device(dev)
        phases["iterate_seconds"] = time.perf_counter() - mark
        sq_sum, sq_max = ks.skin_errors(data.frames, data.rest, indices, weights, transforms)
        skinning = Skinning(
            rest=anim.rest.copy(),
            indices=indices.numpy(),
            weights=weights.numpy(),
            transforms=_to_world(transforms.numpy(), data.center, data.scale),
        )
    stats = stats_from_sums(sq_sum, float(np.sqrt(sq_max.max())), anim.vertex_count, 1.0)
    skeleton = Skeleton.free_bones(_bone_centers(skinning))
    report = {
        "e_rms": stats.e_rms,
        "max_error": stats.max_error,
        "frame_e_rms": [float(x) for x in stats.frame_e_rms],
        "history": history,
        "history_seconds": clock,
        "vertices": anim.vertex_count,
        "frames": anim.frame_count,
        "bones": bones,
        "max_influences": k,
        "iterations": rounds,
        "tolerance": tolerance,
        "seed": seed,
        "device": str(dev),
        "seconds": time.perf_counter() - start,
        **phases,
    }
    return Decomposition(anim, skinning, skeleton, report)


def _alternate(
    data, fitter, subspace, labels, transforms, bones, k, iterations, tolerance, sweeps, global_candidates,
    global_every, screen_rank, callback,
):
    d = data.device
    n = data.vertex_count
    lab = labels.numpy()
    idx0 = np.zeros((n, k), np.int32)
    idx0[:, 0] = lab
    w0 = np.zeros((n, k))
    w0[:, 0] = 1.0
    indices = wp.array(idx0, dtype=wp.int32, device=d)
    weights = wp.array(w0, dtype=wp.float64, device=d)
    new_indices = wp.empty_like(indices)
    new_weights = wp.empty_like(weights)
    errors = wp.zeros(n, dtype=wp.float64, device=d)
    total = wp.zeros(1, dtype=wp.float64, device=d)
    extra = wp.full((n, max(global_candidates, 1)), -1, dtype=wp.int32, device=d)
    adj_weights = wp.zeros(max(data.adj.shape[0], 1), dtype=wp.float64, device=d)
    gram_q = wp.empty((bones, bones), dtype=wp.mat44d, device=d)
    basis = wp.empty((bones, subspace.rank), dtype=wp.vec4, device=d)
    history: list[float] = []
    clock: list[float] = []
    start = time.perf_counter()
    prev = None
    rounds = 0
    for it in range(max(int(iterations), 1)):
        if it > 0:
            fitter.fit(indices, weights, bones, transforms, sweeps)
        km.transform_gram(transforms, out=gram_q)
        kss.bone_basis(subspace.basis, transforms, bones, out=basis)
        if global_candidates > 0 and it % max(global_every, 1) == 0:
            kss.screen_bones(subspace.coeffs, data.rest, basis, gram_q, bones, extra, rank=screen_rank)
        kw.solve_weights(
            data.frames, data.rest, transforms, gram_q, subspace.coeffs, basis, data.traj_sq,
            data.adj_offsets, data.adj, extra,
            indices, weights, adj_weights, new_indices, new_weights, errors, rank=screen_rank,
        )
        indices, new_indices = new_indices, indices
        weights, new_weights = new_weights, weights
        wp.utils.array_sum(errors, out=total)
        sq = float(total.numpy()[0])
        e_rms = 1000.0 * float(np.sqrt(max(sq, 0.0) / (3.0 * n * data.frame_count)))
        if not np.isfinite(e_rms):
            raise SolveError(f"the solve diverged at iteration {it + 1} (non-finite error)")
        history.append(e_rms)
        clock.append(time.perf_counter() - start)
        rounds = it + 1
        if callback is not None:
            callback(rounds, e_rms)
        # Relative progress, or nothing left to fit (an exact rig: E_RMS ~ 1e-4 is float32 round-off).
        if (prev is not None and prev - sq <= tolerance * prev) or e_rms < 1e-4:
            break
        prev = sq
    return indices, weights, history, clock, rounds


def _to_world(transforms: np.ndarray, center: np.ndarray, scale: float) -> np.ndarray:
    """Undo the normalisation: ``A M A^-1`` with ``A = [scale I, center; 0, 1]``."""
    out = transforms.copy()
    r = transforms[..., :3, :3]
    out[..., :3, 3] = scale * transforms[..., :3, 3] + center - r @ center
    out[..., 3, :] = (0.0, 0.0, 0.0, 1.0)
    return out


def _bone_centers(skinning: Skinning) -> np.ndarray:
    """Weighted rest centroid of each bone's vertices (where its joint is drawn)."""
    b = skinning.bone_count
    flat_idx = skinning.indices.reshape(-1)
    flat_w = skinning.weights.reshape(-1)
    pts = np.repeat(skinning.rest, skinning.max_influences, axis=0)
    mass = np.bincount(flat_idx, weights=flat_w, minlength=b)
    centers = np.stack([np.bincount(flat_idx, weights=flat_w * pts[:, c], minlength=b) for c in range(3)], axis=1)
    fallback = skinning.rest.mean(axis=0)
    safe = mass > 0
    centers[safe] /= mass[safe, None]
    centers[~safe] = fallback
    return centers
