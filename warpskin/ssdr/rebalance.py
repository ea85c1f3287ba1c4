"""Split and merge during the SSDR alternation: bones that earn least move to where the error is.

The alternation only ever refines the bones the clustering placed; a bone that
carries little weight stays idle and a cluster whose vertices move in two ways
keeps one bone. :func:`plan_moves` pairs the bones whose loss would cost least
(smallest weight mass) with the clusters of largest error, and gives each
freed bone the motion of the worse-fitted half of its target cluster (a rigid
2-means on the cluster's trajectories, Kabsch per frame). The solver then runs
a couple of rounds and keeps the move only when the error is lower than the
plain alternation's would be (:meth:`warpskin.ssdr.solver.SSDRSolver.iterate`).

Host numpy, one cluster a thread, run every few rounds: no per-vertex or
per-frame Python loop. The splits of one event touch disjoint bones, so they
run side by side (BLAS is kept to one thread a process, and numpy's products
release the GIL); on the H100 host's 16 cores one event at 1M x 1000 x 100
spent 4.7 s splitting 20 clusters one after the other. A cluster of more than
:data:`SPLIT_POINT_FRAMES` / T
vertices is split on evenly spaced members only: the split is a proposal that
the trial rounds judge, and on a 1M-vertex, 300-frame sequence whole
clusters (tens of thousands of vertices) made the host spend 22.5 s of a
31 s solve here.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..resources import thread_map

SPLIT_POINT_FRAMES = 1 << 17
"""The most (vertex, frame) pairs a split looks at (131 vertices of a 1000-frame cluster).

At 1M x 1000 x 100 on the H100's host one event took 1.66 s at 2^20 (1.11 s of it the 20
splits), 0.90 s at 2^18 and 0.67 s at 2^17 (``benchmarks/results/gpu_h100_s15``); on the
2-core CPU, horse_gallop and samba ended at the same E_RMS and synthetic rigs up to
60k x 300 x 100 within 0.12% (``benchmarks/split_cap.py``)."""


def kabsch(p: np.ndarray, q: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Best rigid transform per frame taking rest points ``p`` [n, 3] to ``q`` [T, n, 3],
    weighted by ``w`` [n]; returns [T, 4, 4]."""
    return _kabsch_t(p, np.ascontiguousarray(q.transpose(0, 2, 1)), w)


def rigid_errors(m: np.ndarray, p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Per point, the squared error of one rigid bone ``m`` [T, 4, 4] over all frames, [n]."""
    return _errors_t(m, p, np.ascontiguousarray(q.transpose(0, 2, 1)))


# The two below take the frames as ``qt`` [T, 3, n]: every product over the frames is then one
# matrix product ([T*3, n] against [n, 3] or [3, n]), not T small ones.


def _kabsch_t(p: np.ndarray, qt: np.ndarray, w: np.ndarray) -> np.ndarray:
    t, n = qt.shape[0], qt.shape[2]
    w = w / max(float(w.sum()), 1e-300)
    flat = qt.reshape(t * 3, n)
    pc_mean = w @ p
    qc_mean = (flat @ w).reshape(t, 3)
    # sum_i w_i (q_i - qbar)(p_i - pbar)^T = sum_i q_i (w_i (p_i - pbar))^T: the weighted p are centred.
    h = (flat @ ((p - pc_mean) * w[:, None])).reshape(t, 3, 3)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(u @ vt))
    d[d == 0] = 1.0
    u[:, :, 2] *= d[:, None]
    r = u @ vt
    out = np.zeros((t, 4, 4))
    out[:, :3, :3] = r
    out[:, :3, 3] = qc_mean - r @ pc_mean
    out[:, 3, 3] = 1.0
    return out


def _errors_t(m: np.ndarray, p: np.ndarray, qt: np.ndarray) -> np.ndarray:
    t = m.shape[0]
    d = (np.ascontiguousarray(m[:, :3, :3]).reshape(t * 3, 3) @ p.T).reshape(t, 3, -1)
    d += m[:, :3, 3, None]
    d -= qt
    d *= d
    return d.sum(axis=(0, 1))


def split_cluster(m: np.ndarray, p: np.ndarray, q: np.ndarray, rounds: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Two rigid bones for one cluster: (refit of the kept half, motion of the split-off half).

    Starts the new bone on the quarter of the points nearest (at rest) to the
    worst-fitted point, then alternates assignment (each point to the bone that
    fits its trajectory better) and Kabsch refits.
    """
    return _split_t(m, p, np.ascontiguousarray(q.transpose(0, 2, 1)), rounds)


def _split_t(m: np.ndarray, p: np.ndarray, qt: np.ndarray, rounds: int = 4) -> tuple[np.ndarray, np.ndarray]:
    n = p.shape[0]
    e_old = _errors_t(m, p, qt)
    worst = int(np.argmax(e_old))
    near = np.argsort(((p - p[worst]) ** 2).sum(axis=1), kind="stable")[: max(4, n // 4)]
    group = np.zeros(n, bool)
    group[near] = True
    keep = m
    # A half is fitted as all points with 0/1 weights: no copy of its frames.
    new = _kabsch_t(p, qt, group.astype(np.float64))
    fitted = None
    for _ in range(rounds):
        e_new = _errors_t(new, p, qt)
        e_keep = _errors_t(keep, p, qt)
        group = e_new < e_keep
        if group.sum() < 3 or (~group).sum() < 3:
            break
        if fitted is not None and np.array_equal(group, fitted):
            break  # the halves the two bones were fitted on: the refits, and all rounds after, are the same
        new = _kabsch_t(p, qt, group.astype(np.float64))
        keep = _kabsch_t(p, qt, (~group).astype(np.float64))
        fitted = group
    return keep, new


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
    dominant = indices[np.arange(indices.shape[0]), np.argmax(weights, axis=1)]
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


def apply_moves(
    transforms: np.ndarray, indices: np.ndarray, weights: np.ndarray, rest: np.ndarray,
    frames: np.ndarray | Callable[[np.ndarray], np.ndarray], pairs: list[tuple[int, int]],
    threads: int | None = None,
) -> np.ndarray:  # fmt: skip
    """``transforms`` [T, B, 4, 4] with each pair's freed bone on the split-off half of its target.

    ``frames``: the frames [T, N, 3], or a function giving those of some vertices (an index
    array) as [T, n, 3], so that only the target clusters' frames need be on the host.
    ``threads``: splits run at once (default :func:`~warpskin.resources.cpu_threads`); the
    result does not depend on it (each split reads and writes only its own two bones)."""
    out = transforms.copy()
    dominant = indices[np.arange(indices.shape[0]), np.argmax(weights, axis=1)]
    limit = max(64, SPLIT_POINT_FRAMES // max(int(transforms.shape[0]), 1))

    def split(pair: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        target = pair[1]
        members = np.flatnonzero(dominant == target)
        if members.size > limit:  # evenly spaced over the cluster's vertex order: deterministic
            members = members[np.linspace(0, members.size - 1, limit).astype(np.int64)]
        p = rest[members].astype(np.float64)
        q = frames(members) if callable(frames) else frames[:, members]
        qt = q.astype(np.float64).transpose(0, 2, 1).copy()
        return _split_t(transforms[:, target], p, qt)

    splits = thread_map(split, pairs, threads, "warpskin-split")
    for (victim, target), (keep, new) in zip(pairs, splits):
        out[:, target] = keep
        out[:, victim] = new
    return out
