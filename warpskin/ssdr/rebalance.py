"""Split and merge during the SSDR alternation: bones that earn least move to where the error is.

The alternation only ever refines the bones the clustering placed; a bone that
carries little weight stays idle and a cluster whose vertices move in two ways
keeps one bone. :func:`plan_moves` pairs the bones whose loss would cost least
(smallest weight mass) with the clusters of largest error, and gives each
freed bone the motion of the worse-fitted half of its target cluster (a rigid
2-means on the cluster's trajectories, Kabsch per frame). The solver then runs
a couple of rounds and keeps the move only when the error is lower than the
plain alternation's would be (:meth:`warpskin.ssdr.solver.SSDRSolver.iterate`).

The splits run on the solver's device, all of one event in the same launches
(:mod:`warpskin.ssdr.kernels_rebalance`); the host only picks each split's
members and starting halves. Done in host numpy, one cluster a thread, the 20
splits of one event at 1M x 1000 x 100 took 0.5 s of the H100 host's 16 cores
(``benchmarks/results/gpu_h100_s16``). A cluster of more than
:data:`SPLIT_POINT_FRAMES` / T vertices is split on evenly spaced members
only: the split is a proposal that the trial rounds judge, and on a
1M-vertex, 300-frame sequence whole clusters (tens of thousands of vertices)
made the host spend 22.5 s of a 31 s solve here.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from ..kernels.launch import launch
from . import kernels_rebalance as kr

SPLIT_POINT_FRAMES = 1 << 17
"""The most (vertex, frame) pairs a split looks at (131 vertices of a 1000-frame cluster).

At 1M x 1000 x 100 on the H100's host one event took 1.66 s at 2^20 (1.11 s of it the 20
splits), 0.90 s at 2^18 and 0.67 s at 2^17 (``benchmarks/results/gpu_h100_s15``); on the
2-core CPU, horse_gallop and samba ended at the same E_RMS and synthetic rigs up to
60k x 300 x 100 within 0.12% (``benchmarks/split_cap.py``)."""


def plan_moves(
    indices: np.ndarray, weights: np.ndarray, errors: np.ndarray, bone_count: int, moves: int,
    *, exclude: set[int] | None = None, idle: float = 0.5,
) -> list[tuple[int, int]]:  # fmt: skip
    """Pairs ``(freed bone, cluster to split)``: the ``moves`` bones of least weight
    mass ``sum_i w_ij^2`` with the clusters (vertices by dominant bone) of largest
    error, no bone in two pairs; ``exclude``: clusters not to split (their split did not pay);
    only bones under ``idle`` times the mean mass are freed.

    A bone whose cluster holds at least half the error of the cluster it would
    split is not freed: the move could not pay.
    """
    b, exclude = int(bone_count), exclude or set()
    mass = np.bincount(indices.ravel(), weights=(weights * weights).ravel(), minlength=b)
    dominant = dominant_bones(indices, weights)
    share = np.bincount(dominant, weights=errors, minlength=b)
    size = np.bincount(dominant, minlength=b)
    targets = [int(j) for j in np.argsort(-share, kind="stable") if size[j] >= 12 and int(j) not in exclude]
    limit = idle * mass.mean()
    victims = [int(j) for j in np.argsort(mass, kind="stable") if mass[j] < limit]
    pairs: list[tuple[int, int]] = []
    used: set[int] = set()
    for victim in victims:
        if len(pairs) >= moves:
            break
        target = next((t for t in targets if t not in used and t != victim), None)
        if target is None or victim in used:
            continue
        if share[victim] >= share[target] * 0.5:
            break
        pairs.append((victim, target))
        used.update((victim, target))
    return pairs


def dominant_bones(indices: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Each vertex's bone of largest weight: the clusters that moves split, [N]."""
    return indices[np.arange(indices.shape[0]), np.argmax(weights, axis=1)]


def split_members(
    dominant: np.ndarray, pairs: list[tuple[int, int]], frame_count: int,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The vertices each pair's split looks at: its target's cluster (``dominant``: each vertex's
    bone, :func:`dominant_bones`), evenly spaced members only beyond :data:`SPLIT_POINT_FRAMES` / T
    of them (deterministic). Returns ``(members [M] int32, starts [S + 1])``, pair s owning
    ``members[starts[s]:starts[s + 1]]``."""
    limit = max(64, SPLIT_POINT_FRAMES // max(int(frame_count), 1))
    lists = []
    for _, target in pairs:
        members = np.flatnonzero(dominant == target)
        if members.size > limit:
            members = members[np.linspace(0, members.size - 1, limit).astype(np.int64)]
        lists.append(members.astype(np.int32))
    starts = np.zeros(len(pairs) + 1, np.int64)
    starts[1:] = np.cumsum([m.size for m in lists])
    return (np.concatenate(lists) if lists else np.zeros(0, np.int32)), starts


def apply_moves(
    transforms: np.ndarray, dominant: np.ndarray, rest: np.ndarray, frames: wp.array,
    pairs: list[tuple[int, int]], rounds: int = 4,
) -> np.ndarray:  # fmt: skip
    """``transforms`` [T, B, 4, 4] with each pair's freed bone on the split-off half of its target.

    A rigid 2-means on each target cluster (``dominant``: each vertex's bone,
    :func:`dominant_bones`) over its trajectories (``frames``: the [T, N] vec3 array
    the solver fits, on its device): the new bone starts on the quarter of the members nearest
    (at rest, ``rest`` [N, 3]) to the worst-fitted one, then each member goes to the bone that
    fits it better and both bones are refitted (Kabsch per frame), up to ``rounds`` times or
    until the halves stop changing. All pairs run in the same launches; each split reads only
    its own members, so its result does not depend on the others."""
    out = transforms.copy()
    if not pairs:
        return out
    device = frames.device
    members_np, starts_np = split_members(dominant, pairs, transforms.shape[0])
    count, slots = len(pairs), members_np.size
    points_np = np.ascontiguousarray(rest[members_np], dtype=np.float64)
    keep_np = np.ascontiguousarray(transforms[:, [t for _, t in pairs]].transpose(1, 0, 2, 3))
    members = wp.array(members_np, dtype=wp.int32, device=device)
    points = wp.array(points_np, dtype=wp.vec3d, device=device)
    owner = np.repeat(np.arange(count, dtype=np.int32), np.diff(starts_np))
    split_of = wp.array(owner, dtype=wp.int32, device=device)
    starts = wp.array(starts_np.astype(np.int32), dtype=wp.int32, device=device)
    keep = wp.array(keep_np, dtype=wp.mat44d, device=device)
    fresh = wp.clone(keep)
    keep_err = wp.empty(slots, dtype=wp.float64, device=device)
    fresh_err = wp.empty(slots, dtype=wp.float64, device=device)
    group_np = np.zeros(slots, np.int32)
    group = wp.zeros(slots, dtype=wp.int32, device=device)
    refit = wp.zeros(count, dtype=wp.int32, device=device)
    t_count = frames.shape[0]

    def errors() -> tuple[np.ndarray, np.ndarray]:
        inputs = [split_of, members, points, frames, keep, fresh, keep_err, fresh_err]
        launch(kr._slot_errors, slots, inputs, device, min_chunk=8)
        return keep_err.numpy(), fresh_err.numpy()

    def fit(mode: np.ndarray) -> None:
        group.assign(group_np)
        refit.assign(mode)
        inputs = [starts, members, points, group, frames, refit, keep, fresh]
        launch(kr._fit_halves, (t_count, count), inputs, device, min_chunk=8)

    e_old, _ = errors()
    for s in range(count):  # the fresh bone's start: the quarter nearest the worst-fitted member
        lo, hi = int(starts_np[s]), int(starts_np[s + 1])
        p = points_np[lo:hi]
        worst = int(np.argmax(e_old[lo:hi]))
        near = np.argsort(((p - p[worst]) ** 2).sum(axis=1), kind="stable")[: max(4, (hi - lo) // 4)]
        group_np[lo + near] = 1
    fit(np.ones(count, np.int32))
    settled = np.zeros(count, bool)
    fitted = np.zeros(count, bool)  # whether both bones were fitted on the current halves
    for _ in range(rounds):
        e_keep, e_fresh = errors()
        halves = (e_fresh < e_keep).astype(np.int32)
        mode = np.zeros(count, np.int32)
        for s in np.flatnonzero(~settled):
            lo, hi = int(starts_np[s]), int(starts_np[s + 1])
            side = halves[lo:hi]
            taken = int(side.sum())
            # Too few on one side, or the halves the bones were fitted on: every later round is the same.
            if taken < 3 or hi - lo - taken < 3 or (fitted[s] and np.array_equal(side, group_np[lo:hi])):
                settled[s] = True
                continue
            group_np[lo:hi] = side
            fitted[s] = True
            mode[s] = 2
        if not mode.any():
            break
        fit(mode)
    keep_np, fresh_np = keep.numpy(), fresh.numpy()
    for s, (victim, target) in enumerate(pairs):
        out[:, target] = keep_np[s]
        out[:, victim] = fresh_np[s]
    return out
