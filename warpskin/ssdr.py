"""Part I: smooth skinning decomposition with rigid bones (Le & Deng 2012).

Orchestration only: the per-vertex and per-frame work is in ``kernels/``.
Data flows one way: MeshAnimation -> device problem (``problem.py``) ->
clustering (``clustering.py``) -> alternating transform / weight updates ->
:class:`Decomposition` (numpy).
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np
import warp as wp

from .animation import MeshAnimation
from .clustering import cluster_bones
from .device import init_warp
from .errors import InputError, SolveError
from .kernels import moments as km
from .kernels import skinning as ks
from .kernels import subspace as kss
from .kernels import weights as kw
from .metrics import e_rms_from_sum, stats_from_sums
from .model import Decomposition, Skeleton, Skinning
from .report import Report
from .problem import TransformFitter, build_subspace, check_problem, to_world, upload
from .resources import check_decompose_memory

ProgressCallback = Callable[[int, float], None]


def decompose(
    anim: MeshAnimation,
    bones: int,
    max_influences: int = 4,
    iterations: int = 30,
    tolerance: float = 1e-3,
    device: str = "cpu",
    seed: int = 0,
    *,
    transform_sweeps: int = 2,
    init_rounds: int = 10,
    global_candidates: int = 4,
    global_every: int = 2,
    fast_init: bool | None = None,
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
            (much cheaper for long sequences; a slightly different start);
            default: when vertices x frames exceeds 2e7.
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
    check_decompose_memory(anim, bones, k, dev, global_candidates=global_candidates)  # before any allocation
    with wp.ScopedDevice(dev):
        phases = {}
        mark = time.perf_counter()
        data = upload(anim, dev)
        fitter = TransformFitter(data, bones)
        subspace_fits = fast_init if fast_init is not None else anim.vertex_count * anim.frame_count > 2e7
        # Rankings need only screen_rank directions; subspace fits want all that hold the energy.
        subspace = build_subspace(data, keep=None if subspace_fits else screen_rank)
        wp.synchronize_device(dev)
        phases["upload_seconds"] = time.perf_counter() - mark
        mark = time.perf_counter()
        labels, transforms = cluster_bones(
            data, bones, seed=seed, rounds=init_rounds, fitter=fitter, subspace=subspace,
            screen_rank=screen_rank, subspace_fits=subspace_fits,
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
            transforms=to_world(transforms.numpy(), data.center, data.scale),
        )
    stats = stats_from_sums(sq_sum, float(np.sqrt(sq_max.max())), anim.vertex_count, 1.0)
    skeleton = Skeleton.free_bones(_bone_centers(skinning))
    report = Report(
        e_rms=stats.e_rms, max_error=stats.max_error, frame_e_rms=[float(x) for x in stats.frame_e_rms],
        history=history, history_seconds=clock, vertices=anim.vertex_count, frames=anim.frame_count,
        bones=bones, max_influences=k, iterations=rounds, tolerance=tolerance, seed=seed, device=str(dev),
        seconds=time.perf_counter() - start, **phases,
    )  # fmt: skip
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
        e_rms = e_rms_from_sum(sq, n, data.frame_count)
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
