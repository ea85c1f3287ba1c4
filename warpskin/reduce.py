"""Part III: skinning weight reduction (Le & Deng 2013) - the same rig with at most K influences.

Given a rig (any UsdSkel-skinned asset, see :func:`warpskin.io.load_skinned`,
or a :class:`~warpskin.model.Decomposition`), keep its bones and transforms
and re-solve every vertex's weights under a K-sparse constraint so that the
deformation over the animation stays as close as possible to the rig's own:
the SSDR weight solver (``kernels/weights.py``) with the rig's skinned poses
as the target. Per vertex it minimises ``sum_t |v'_ti - sum_j w_ij M_tj ṽ_i|^2``
with ``w >= 0``, ``sum w = 1``, at most K nonzeros, over the vertex's own
bones, starting from (and never worse than the re-solved support of) plain
truncation: the K largest weights renormalised, the baseline that is
reported beside it. The solver's choice of K bones is then checked against
every K-subset of the vertex's bones (``kernels/twolayer.best_subsets``, an
exact solve each, where there are not too many subsets), and the best kept.

Orchestration only; numpy in, numpy out. :class:`DeviceRig` (the rig on the
device in normalised units) is shared with :mod:`warpskin.compression`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import warp as wp

from .animation import vertex_adjacency
from .device import init_warp
from .errors import InputError
from .kernels import moments as km
from .kernels import prep
from .kernels import skinning as ks
from .kernels import subspace as kss
from .kernels import twolayer as k2
from .kernels import weights as kw
from .metrics import ErrorStats, stats_from_sums
from .model import Decomposition, Skinning
from .report import ReductionReport
from .problem import DeviceAnimation, build_subspace


@dataclass
class DeviceRig:
    """A rig on the device, in normalised units (rest box centred, diagonal 1).

    Attributes:
        data: ``frames`` are the rig's own skinned poses [T, N] (float32), with
            rest, trajectory norms and mesh adjacency as for SSDR.
        transforms: the rig's skinning transforms, [T, B] mat44d, normalised.
        indices, weights: the rig's sparse weights, [N, K] int32 / float64
            (unused slots: index 0, weight 0).
        center, scale: the normalisation (``scale`` = rest bounding-box diagonal).
    """

    data: DeviceAnimation
    transforms: wp.array
    indices: wp.array
    weights: wp.array
    center: np.ndarray
    scale: float

    @property
    def device(self):
        return self.data.device


def from_world(transforms: np.ndarray, center: np.ndarray, scale: float) -> np.ndarray:
    """Transforms into normalised units: ``A^-1 M A`` with ``A = [scale I, center; 0, 1]``
    (the inverse of :func:`warpskin.problem.to_world`)."""
    out = np.array(transforms, dtype=np.float64, copy=True)
    r = out[..., :3, :3]
    out[..., :3, 3] = (out[..., :3, 3] + r @ center - center) / scale
    return out


def check_rig(rig: Decomposition) -> None:
    """Raise :class:`InputError` for a rig that cannot be reduced or compressed."""
    sk = rig.skinning
    where = rig.animation.source or rig.animation.name
    if sk.vertex_count == 0:
        raise InputError("the mesh has no vertices", where)
    if sk.frame_count == 0:
        raise InputError("the rig has no animation frames", where)
    if sk.indices.shape != sk.weights.shape or sk.indices.shape[0] != sk.vertex_count:
        raise InputError(f"joint indices {sk.indices.shape} and weights {sk.weights.shape} do not match", where)
    if not (np.isfinite(sk.weights).all() and np.isfinite(sk.transforms).all() and np.isfinite(sk.rest).all()):
        raise InputError("the rig has NaN or infinite weights, transforms or points", where)
    if (sk.weights < 0.0).any():
        raise InputError("the rig has negative skinning weights", where)
    used = sk.weights > 0.0
    if ((sk.indices < 0) | (sk.indices >= sk.bone_count))[used].any():
        raise InputError(f"a weighted joint index is outside [0, {sk.bone_count})", where)
    totals = sk.weights.sum(axis=1)
    bad = np.flatnonzero(np.abs(totals - 1.0) > 1e-4)
    if bad.size:
        raise InputError(f"the weights of vertex {int(bad[0])} sum to {totals[bad[0]]:.6g}, not 1", where)
    if float(np.linalg.norm(sk.rest.max(axis=0) - sk.rest.min(axis=0))) <= 0.0:
        raise InputError("the rest pose has zero extent (all points coincide)", where)


def upload_rig(rig: Decomposition, device) -> DeviceRig:
    """Copy a rig to ``device``, normalise it and skin its poses there (the reduction's target)."""
    sk = rig.skinning
    anim = rig.animation
    lo, hi = sk.rest.min(axis=0), sk.rest.max(axis=0)
    center = 0.5 * (lo + hi)
    scale = float(np.linalg.norm(hi - lo))
    rest = wp.array((sk.rest - center) / scale, dtype=wp.vec3d, device=device)
    transforms = wp.array(from_world(sk.transforms, center, scale), dtype=wp.mat44d, device=device)
    weights_np = np.ascontiguousarray(sk.weights, dtype=np.float64)
    indices_np = np.where(weights_np > 0.0, sk.indices, 0).astype(np.int32)
    indices = wp.array(indices_np, dtype=wp.int32, device=device)
    weights = wp.array(weights_np, dtype=wp.float64, device=device)
    frames = ks.skin_sparse(rest, indices, weights, transforms)
    if anim.vertex_count == sk.vertex_count:
        offsets, neighbours = vertex_adjacency(anim.face_counts, anim.face_indices, sk.vertex_count)
    else:
        offsets, neighbours = np.zeros(sk.vertex_count + 1, np.int32), np.zeros(0, np.int32)
    data = DeviceAnimation(
        frames=frames,
        rest=rest,
        traj_sq=prep.trajectory_norms(frames),
        adj_offsets=wp.array(offsets, dtype=wp.int32, device=device),
        adj=wp.array(neighbours if neighbours.size else np.zeros(1, np.int32), dtype=wp.int32, device=device),
        center=center,
        scale=scale,
    )
    return DeviceRig(data, transforms, indices, weights, center, scale)


def truncate(indices: np.ndarray, weights: np.ndarray, max_influences: int) -> tuple[np.ndarray, np.ndarray]:
    """The baseline: each vertex's K largest weights, renormalised to sum to one.

    Args:
        indices, weights: sparse weights, shape [N, K_in].
        max_influences: K.

    Returns:
        (indices, weights), shape [N, min(K, K_in)], largest first.
    """
    k = min(int(max_influences), indices.shape[1])
    order = np.argsort(-weights, axis=1, kind="stable")[:, :k]
    w = np.take_along_axis(weights, order, axis=1)
    idx = np.take_along_axis(indices, order, axis=1).astype(np.int32)
    total = w.sum(axis=1, keepdims=True)
    w = np.where(total > 0.0, w / np.where(total > 0.0, total, 1.0), w)
    return np.where(w > 0.0, idx, 0).astype(np.int32), w


def rig_error(rig: DeviceRig, indices: np.ndarray | wp.array, weights: np.ndarray | wp.array) -> ErrorStats:
    """Error of sparse weights (with the rig's transforms) against the rig's own poses (E_RMS scale)."""
    d = rig.device
    if isinstance(indices, np.ndarray):
        indices = wp.array(np.ascontiguousarray(indices, dtype=np.int32), dtype=wp.int32, device=d)
        weights = wp.array(np.ascontiguousarray(weights, dtype=np.float64), dtype=wp.float64, device=d)
    data = rig.data
    sq_sum, sq_max = ks.skin_errors(data.frames, data.rest, indices, weights, rig.transforms)
    return stats_from_sums(sq_sum, float(np.sqrt(sq_max.max(initial=0.0))), data.vertex_count, 1.0)


def reduce_weights(
    rig: Decomposition,
    max_influences: int,
    *,
    device: str = "cpu",
    screen_rank: int = 12,
    subset_budget: int = 256,
) -> Decomposition:
    """The same rig with at most ``max_influences`` weights per vertex, re-solved.

    Bones, transforms and skeleton are kept; each vertex's weights are solved
    again (non-negative, affine, at most K nonzeros) to reproduce the rig's
    own skinned poses over its animation, exactly per vertex over the chosen
    support. The support starts from truncation and the solve never ends
    worse than truncation's support re-solved, so the result is never worse
    than plain truncation with renormalisation (reported beside it).

    Args:
        rig: the dense rig (e.g. from :func:`warpskin.io.load_skinned` or
            :func:`warpskin.decompose`); its ``skinning`` is the reference.
        max_influences: K, the most bones per vertex (at least 1).
        device: Warp device, ``"cpu"`` or ``"cuda:0"``.
        screen_rank: trajectory-subspace directions used to rank a vertex's
            bones when it has more than the solve can take at once.
        subset_budget: then, per vertex, try every K-subset of its bones
            (exactly) where there are at most this many (of its largest ones
            when there are more); 0 skips the search.

    Returns:
        A :class:`Decomposition` (same animation and skeleton) whose report
        holds ``e_rms``, ``max_error`` and ``frame_e_rms`` against the rig's
        own deformation, ``truncation_e_rms`` / ``truncation_max_error`` of
        the baseline, ``input_max_influences``, ``max_influences``, ``bones``,
        ``vertices``, ``frames``, ``seconds`` and ``device``.
    """
    start = time.perf_counter()
    if int(max_influences) < 1:
        raise InputError(f"`max_influences` must be at least 1, got {max_influences}")
    check_rig(rig)
    sk = rig.skinning
    k = int(min(max_influences, sk.bone_count))
    dev = init_warp(device)
    trunc_idx, trunc_w = truncate(sk.indices, sk.weights, k)
    with wp.ScopedDevice(dev):
        r = upload_rig(rig, dev)
        n = r.data.vertex_count
        truncation = rig_error(r, trunc_idx, trunc_w)
        if trunc_idx.shape[1] < k or (sk.weights > 0.0).sum(axis=1).max() <= k:
            # Nothing to drop: the rig already has at most K influences.
            indices, weights, stats = trunc_idx, trunc_w, truncation
        else:
            # Candidates: the vertex's own bones only (no mesh neighbours): truncation's
            # K first, the dropped ones as extras, so the solve sees the whole dense support.
            order = np.argsort(-sk.weights, axis=1, kind="stable")
            rest_idx = np.take_along_axis(sk.indices, order, axis=1)[:, k:]
            rest_w = np.take_along_axis(sk.weights, order, axis=1)[:, k:]
            extra_np = np.where(rest_w > 0.0, rest_idx, -1).astype(np.int32)
            extra = wp.array(extra_np, dtype=wp.int32, device=dev)
            no_offsets = wp.zeros(n + 1, dtype=wp.int32, device=dev)
            no_adj = wp.zeros(1, dtype=wp.int32, device=dev)
            adj_weights = wp.zeros(1, dtype=wp.float64, device=dev)
            old_idx = wp.array(trunc_idx, dtype=wp.int32, device=dev)
            old_w = wp.array(trunc_w, dtype=wp.float64, device=dev)
            new_idx = wp.empty_like(old_idx)
            new_w = wp.empty_like(old_w)
            errors = wp.zeros(n, dtype=wp.float64, device=dev)
            gram_q = km.transform_gram(r.transforms)
            subspace = build_subspace(r.data)
            basis = kss.bone_basis(subspace.basis, r.transforms, sk.bone_count)
            kw.solve_weights(
                r.data.frames, r.data.rest, r.transforms, gram_q, subspace.coeffs, basis, r.data.traj_sq,
                no_offsets, no_adj, extra, old_idx, old_w, adj_weights, new_idx, new_w, errors, rank=screen_rank,
            )
            if subset_budget > 0:
                # Then every K-subset of the vertex's bones, exactly, where it does better.
                dense = sk.dense_weights()
                width = int((dense > 0.0).sum(axis=1).max())
                by_weight = np.argsort(-dense, axis=1, kind="stable")[:, :width]
                rig_w = np.take_along_axis(dense, by_weight, axis=1)
                rig_idx = np.where(rig_w > 0.0, by_weight, 0).astype(np.int32)
                k2.best_subsets(
                    r.data.rest, wp.array(rig_idx, dtype=wp.int32, device=dev),
                    wp.array(rig_w, dtype=wp.float64, device=dev), gram_q, new_idx, new_w, errors,
                    budget=subset_budget,
                )
            stats = rig_error(r, new_idx, new_w)
            indices, weights = new_idx.numpy(), new_w.numpy()
    skinning = Skinning(rest=sk.rest.copy(), indices=indices, weights=weights, transforms=sk.transforms.copy())
    report = ReductionReport(
        e_rms=stats.e_rms, max_error=stats.max_error, frame_e_rms=[float(x) for x in stats.frame_e_rms],
        truncation_e_rms=truncation.e_rms, truncation_max_error=truncation.max_error,
        vertices=sk.vertex_count, frames=sk.frame_count, bones=sk.bone_count,
        max_influences=int(indices.shape[1]), input_max_influences=int((sk.weights > 0.0).sum(axis=1).max()),
        iterations=1, device=str(dev), seconds=time.perf_counter() - start,
    )  # fmt: skip
    return Decomposition(rig.animation, skinning, rig.skeleton, report)
