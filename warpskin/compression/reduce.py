"""Part III: skinning weight reduction (Le & Deng 2013) - the same rig with at most K influences.

Given a rig's skinning (any UsdSkel-skinned asset, see
:func:`warpskin.io.load_skinned`, or a decomposition), keep its bones and
transforms and re-solve every vertex's weights under a K-sparse constraint so
that the deformation over the animation stays as close as possible to the
rig's own: Part I's weight step (:class:`warpskin.ssdr.steps.WeightStep`)
with the rig's skinned poses as the target. Per vertex it minimises
``sum_t |v'_ti - sum_j w_ij M_tj ṽ_i|^2`` with ``w >= 0``, ``sum w = 1``, at
most K nonzeros, over the vertex's own bones, starting from (and never worse
than the re-solved support of) plain truncation: the K largest weights
renormalised, the baseline that is reported beside it. The solver's choice
of K bones is then checked against every K-subset of the vertex's bones
(``kernels_reduce.best_subsets``, an exact solve each, where there are not
too many subsets), and the best kept.

Orchestration only; numpy in, numpy out.
"""

from __future__ import annotations

import time

import numpy as np
import warp as wp

from ..device import init_warp
from ..errors import InputError
from ..model import Skinning
from ..problem import check_rig, rig_error, upload_rig
from ..report import ReductionReport
from ..ssdr.steps import WeightStep
from ..ssdr.subspace import build_subspace
from .kernels_reduce import best_subsets


class WeightReduction:
    """The reduction on one device: the rig's deformation as the target, the
    weight step over each vertex's own bones, the subset search.

    Args:
        skinning: the dense rig; its own skinned poses are the reference.
        max_influences: K (at least 1; at most the rig's bone count is used).
        device: Warp device, ``"cpu"`` or ``"cuda:0"``.
    """

    def __init__(self, skinning: Skinning, max_influences: int, *, device: str = "cpu"):
        if int(max_influences) < 1:
            raise InputError(f"`max_influences` must be at least 1, got {max_influences}")
        check_rig(skinning)
        self.skinning = skinning
        self.max_influences = int(min(max_influences, skinning.bone_count))
        self.device = init_warp(device)
        with wp.ScopedDevice(self.device):
            self.rig = upload_rig(skinning, self.device)

    def solve(self, *, screen_rank: int = 12, subset_budget: int = 256) -> tuple[Skinning, ReductionReport]:
        """Reduce; see :func:`reduce_weights`."""
        start = time.perf_counter()
        sk, k, dev, rig = self.skinning, self.max_influences, self.device, self.rig
        trunc_idx, trunc_w = truncate(sk.indices, sk.weights, k)
        with wp.ScopedDevice(dev):
            truncation = rig_error(rig, trunc_idx, trunc_w)
            if trunc_idx.shape[1] < k or (sk.weights > 0.0).sum(axis=1).max() <= k:
                # Nothing to drop: the rig already has at most K influences.
                indices, weights, stats = trunc_idx, trunc_w, truncation
            else:
                # Candidates: the vertex's own bones only (the rig has no adjacency): truncation's
                # K first, the dropped ones as extras, so the solve sees the whole dense support.
                order = np.argsort(-sk.weights, axis=1, kind="stable")
                rest_idx = np.take_along_axis(sk.indices, order, axis=1)[:, k:]
                rest_w = np.take_along_axis(sk.weights, order, axis=1)[:, k:]
                extra = np.where(rest_w > 0.0, rest_idx, -1).astype(np.int32)
                step = WeightStep(rig.data, build_subspace(rig.data), sk.bone_count, trunc_idx.shape[1],
                                  extra_candidates=extra.shape[1], screen_rank=screen_rank)  # fmt: skip
                step.extra.assign(extra)
                step.start_from(trunc_idx, trunc_w)
                step.solve(rig.transforms, screen=False)
                if subset_budget > 0:
                    # Then every K-subset of the vertex's bones, exactly, where it does better.
                    dense = sk.dense_weights()
                    width = int((dense > 0.0).sum(axis=1).max())
                    by_weight = np.argsort(-dense, axis=1, kind="stable")[:, :width]
                    rig_w = np.take_along_axis(dense, by_weight, axis=1)
                    rig_idx = np.where(rig_w > 0.0, by_weight, 0).astype(np.int32)
                    best_subsets(
                        rig.data.rest, wp.array(rig_idx, dtype=wp.int32, device=dev),
                        wp.array(rig_w, dtype=wp.float64, device=dev), step.gram_q, step.indices, step.weights,
                        step.errors, budget=subset_budget,
                    )  # fmt: skip
                stats = rig_error(rig, step.indices, step.weights)
                indices, weights = step.indices.numpy(), step.weights.numpy()
        skinning = Skinning(rest=sk.rest.copy(), indices=indices, weights=weights, transforms=sk.transforms.copy())
        report = ReductionReport(
            e_rms=stats.e_rms, max_error=stats.max_error, frame_e_rms=[float(x) for x in stats.frame_e_rms],
            truncation_e_rms=truncation.e_rms, truncation_max_error=truncation.max_error,
            vertices=sk.vertex_count, frames=sk.frame_count, bones=sk.bone_count,
            max_influences=int(indices.shape[1]), input_max_influences=int((sk.weights > 0.0).sum(axis=1).max()),
            iterations=1, device=str(dev), seconds=time.perf_counter() - start,
        )  # fmt: skip
        return skinning, report


def reduce_weights(
    skinning: Skinning,
    max_influences: int,
    *,
    device: str = "cpu",
    screen_rank: int = 12,
    subset_budget: int = 256,
) -> tuple[Skinning, ReductionReport]:
    """The same rig with at most ``max_influences`` weights per vertex, re-solved.

    Bones and transforms are kept; each vertex's weights are solved again
    (non-negative, affine, at most K nonzeros) to reproduce the rig's own
    skinned poses over its animation, exactly per vertex over the chosen
    support. The support starts from truncation and the solve never ends
    worse than truncation's support re-solved, so the result is never worse
    than plain truncation with renormalisation (reported beside it).

    Args:
        skinning: the dense rig (e.g. ``load_skinned(path).skinning`` or a
            decomposition's); its own deformation is the reference.
        max_influences: K, the most bones per vertex (at least 1).
        device: Warp device, ``"cpu"`` or ``"cuda:0"``.
        screen_rank: trajectory-subspace directions used to rank a vertex's
            bones when it has more than the solve can take at once.
        subset_budget: then, per vertex, try every K-subset of its bones
            (exactly) where there are at most this many (of its largest ones
            when there are more); 0 skips the search.

    Returns:
        ``(skinning, report)``: the reduced :class:`~warpskin.model.Skinning`
        (same rest points and transforms) and a
        :class:`~warpskin.report.ReductionReport` (E_RMS against the rig's own
        deformation, and truncation's beside it).
    """
    return WeightReduction(skinning, max_influences, device=device).solve(
        screen_rank=screen_rank, subset_budget=subset_budget
    )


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
