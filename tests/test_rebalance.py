"""Split and merge during the alternation (``warpskin.ssdr.rebalance``, ``SSDRSolver(reseed_every=...)``).

The device's splits against a numpy reference (Kabsch per frame, the
2-means split of a two-part cluster); the solver on a known rig started with
one bone idle and two true bones merged on one: the moves must find the
missing bone, the plain alternation cannot; same seed, same arrays.
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from warpskin import synthetic
from warpskin.ssdr import decompose
from warpskin.ssdr import rebalance
from warpskin.ssdr.rebalance import apply_moves, dominant_bones, plan_moves, split_members
from warpskin.ssdr.solver import SSDRSolver


def random_motion(rng: np.random.Generator, frames: int) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(frames, 3, 3)))
    q *= np.sign(np.linalg.det(q))[:, None, None]  # proper rotations
    m = np.zeros((frames, 4, 4))
    m[:, :3, :3] = q
    m[:, :3, 3] = rng.normal(size=(frames, 3))
    m[:, 3, 3] = 1.0
    return m


def moved(m: np.ndarray, p: np.ndarray) -> np.ndarray:
    return np.einsum("tij,nj->tni", m[:, :3, :3], p) + m[:, None, :3, 3]


# numpy references: Kabsch per frame (LAPACK's SVD), a bone's per-point error, the 2-means split.


def kabsch(p: np.ndarray, q: np.ndarray, w: np.ndarray) -> np.ndarray:
    w = w / w.sum()
    pm, qm = w @ p, np.einsum("n,tni->ti", w, q)
    h = np.einsum("tni,nj->tij", q - qm[:, None], (p - pm) * w[:, None])
    u, _, vt = np.linalg.svd(h)
    u[:, :, 2] *= np.sign(np.linalg.det(u @ vt))[:, None]
    out = np.tile(np.eye(4), (q.shape[0], 1, 1))
    out[:, :3, :3] = u @ vt
    out[:, :3, 3] = qm - np.einsum("tij,j->ti", u @ vt, pm)
    return out


def rigid_errors(m: np.ndarray, p: np.ndarray, q: np.ndarray) -> np.ndarray:
    return ((moved(m, p) - q) ** 2).sum(axis=(0, 2))


def split_reference(m: np.ndarray, p: np.ndarray, q: np.ndarray, rounds: int = 4):
    worst = int(np.argmax(rigid_errors(m, p, q)))
    group = np.zeros(len(p), bool)
    group[np.argsort(((p - p[worst]) ** 2).sum(axis=1), kind="stable")[: max(4, len(p) // 4)]] = True
    keep, new, fitted = m, kabsch(p, q, group.astype(float)), None
    for _ in range(rounds):
        group = rigid_errors(new, p, q) < rigid_errors(keep, p, q)
        if group.sum() < 3 or (~group).sum() < 3 or (fitted is not None and np.array_equal(group, fitted)):
            break
        new, keep, fitted = kabsch(p, q, group.astype(float)), kabsch(p, q, (~group).astype(float)), group
    return keep, new


def two_part_cluster(seed: int, n: int):
    """One bone's cluster of ``n`` points whose halves (x > 0, x <= 0) move rigidly in two ways,
    bone 1 idle: (rest, frames as float32 values, indices, weights, transforms)."""
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3))
    a, b = random_motion(rng, 6), random_motion(rng, 6)
    q = np.where((p[:, 0] > 0)[None, :, None], moved(a, p), moved(b, p)).astype(np.float32).astype(np.float64)
    indices = np.zeros((n, 2), np.int32)
    indices[:, 1] = 1
    weights = np.zeros((n, 2))
    weights[:, 0] = 1.0
    transforms = np.stack([kabsch(p, q, np.ones(n)), np.tile(np.eye(4), (6, 1, 1))], axis=1)
    return p, q, indices, weights, transforms


def on(device, q: np.ndarray) -> wp.array:
    return wp.array(q.astype(np.float32), dtype=wp.vec3, device=device)


def test_the_reference_kabsch_recovers_an_exact_rigid_motion():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(20, 3))
    m = random_motion(rng, 7)
    fit = kabsch(p, moved(m, p), rng.uniform(0.5, 2.0, size=20))
    np.testing.assert_allclose(fit, m, atol=1e-10)
    # A reflection is never returned: det +1 even for a mirrored target.
    fit = kabsch(p, moved(m, p) * np.array([1.0, 1.0, -1.0]), np.ones(20))
    np.testing.assert_allclose(np.linalg.det(fit[:, :3, :3]), 1.0, atol=1e-12)


def test_a_split_on_the_device_matches_the_numpy_split(device):
    p, q, indices, weights, transforms = two_part_cluster(5, 80)
    # One bone fitted to the whole cluster explains neither part.
    assert rigid_errors(transforms[:, 0], p, q).sum() > 1.0
    got = apply_moves(transforms, dominant_bones(indices, weights), p, on(device, q), [(1, 0)])
    keep, new = split_reference(transforms[:, 0], p, q)
    np.testing.assert_allclose(got[:, 0], keep, atol=1e-9)
    np.testing.assert_allclose(got[:, 1], new, atol=1e-9)
    errors = np.minimum(rigid_errors(got[:, 0], p, q), rigid_errors(got[:, 1], p, q))
    assert errors.max() < 1e-10  # the freed bone took the other part's motion (float32 frames)
    np.testing.assert_array_equal(np.delete(got, [0, 1], axis=1), np.delete(transforms, [0, 1], axis=1))


def test_splits_in_one_launch_give_what_each_gives_alone(device):
    # Three two-part clusters (bones 0, 2, 4), three idle bones (1, 3, 5): three splits at once.
    parts = [two_part_cluster(seed, 80) for seed in (7, 8, 9)]
    p = np.concatenate([part[0] for part in parts])
    q = np.concatenate([part[1] for part in parts], axis=1)
    indices = np.concatenate([part[2] + 2 * c for c, part in enumerate(parts)])
    weights = np.concatenate([part[3] for part in parts])
    transforms = np.concatenate([part[4] for part in parts], axis=1)
    pairs = [(1, 0), (3, 2), (5, 4)]
    frames = on(device, q)
    together = apply_moves(transforms, dominant_bones(indices, weights), p, frames, pairs)
    for c, pair in enumerate(pairs):
        alone = apply_moves(transforms, dominant_bones(indices, weights), p, frames, [pair])
        np.testing.assert_array_equal(together[:, 2 * c : 2 * c + 2], alone[:, 2 * c : 2 * c + 2])
        rows = slice(80 * c, 80 * (c + 1))  # and the cluster came apart: each point carried by one bone
        errors = np.minimum(rigid_errors(together[:, 2 * c], p[rows], q[:, rows]),
                            rigid_errors(together[:, 2 * c + 1], p[rows], q[:, rows]))  # fmt: skip
        assert errors.max() < 1e-10


def test_a_big_cluster_is_split_on_evenly_spaced_members_and_still_separates(monkeypatch):
    # 400 vertices x 6 frames against a budget of 600 (vertex, frame) pairs: 100 members are read.
    monkeypatch.setattr(rebalance, "SPLIT_POINT_FRAMES", 600)
    p, q, indices, weights, transforms = two_part_cluster(6, 400)
    members, starts = split_members(dominant_bones(indices, weights), [(1, 0)], 6)
    assert starts.tolist() == [0, 100] and members[0] == 0 and members[-1] == 399
    np.testing.assert_array_equal(members, np.linspace(0, 399, 100).astype(np.int64))
    got = apply_moves(transforms, dominant_bones(indices, weights), p, on("cpu", q), [(1, 0)])
    # Fitted on a quarter of the vertices, the two bones still carry every vertex.
    errors = np.minimum(rigid_errors(got[:, 0], p, q), rigid_errors(got[:, 1], p, q))
    assert errors.max() < 1e-10


def test_plan_moves_frees_idle_bones_for_the_worst_clusters():
    # Bones 0..3; bone 3 carries a sliver of weight, bone 1's cluster holds the error.
    indices = np.array([[0, 3], [0, 3], [1, 0], [1, 0], [1, 0], [2, 0]] * 3, dtype=np.int32)
    weights = np.array([[0.9, 0.1], [1.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 0.0]] * 3)
    errors = np.array([0.0, 0.0, 5.0, 6.0, 7.0, 0.1] * 3)
    indices, weights = np.repeat(indices, 2, axis=0), np.repeat(weights, 2, axis=0)
    errors = np.repeat(errors, 2)
    assert plan_moves(indices, weights, errors, 4, 2) == [(3, 1)]
    # Cluster 1 tried: the others hold no error a split could win.
    assert plan_moves(indices, weights, errors, 4, 2, exclude={1}) == []
    # No bone under the idle limit: nothing to move.
    assert plan_moves(indices, weights, errors, 4, 2, idle=0.005) == []


def badly_started(reseed_every: int):
    """A 4-bone rig started with true bones 2 and 3 merged on bone 2, bone 3 idle far away."""
    anim, truth, _ = synthetic.articulated(400, 16, 4, seed=3, max_influences=2)
    solver = SSDRSolver(anim, 4, max_influences=2, reseed_every=reseed_every)
    solver.initialize(seed=0)
    labels = truth.indices[np.arange(anim.vertex_count), np.argmax(truth.weights, axis=1)]
    labels = np.where(labels == 3, 2, labels)
    idx = np.zeros((anim.vertex_count, 2), np.int32)
    idx[:, 0] = labels
    w = np.zeros((anim.vertex_count, 2))
    w[:, 0] = 1.0
    solver.weights.start_from(idx, w)
    t = solver.transforms.numpy().copy()
    t[:, 3] = np.eye(4)
    t[:, 3, :3, 3] = 50.0  # nowhere near the mesh: no vertex takes it on its own
    solver.transforms.assign(t)
    solver.fitter.fit(solver.weights.indices, solver.weights.weights, 4, solver.transforms, 2)
    rounds = solver.iterate(iterations=30, tolerance=1e-4)
    return solver, solver.result(rounds=rounds, tolerance=1e-4, seed=0, seconds=1.0)


def test_a_badly_placed_bone_is_recovered_by_the_moves():
    stuck_solver, stuck = badly_started(0)
    solver, fixed = badly_started(3)
    assert stuck_solver.reseeded == 0
    assert solver.reseeded >= 1
    assert fixed.report.e_rms < 0.1 < stuck.report.e_rms
    history = np.array(fixed.report.history)
    assert fixed.report.iterations == len(history)
    assert (np.diff(history) <= 1e-9 * history[:-1]).all(), f"E_RMS rose: {history}"


def test_moves_never_leave_the_error_above_the_plain_alternation_on_a_known_rig():
    anim, _, _ = synthetic.articulated(300, 12, 5, seed=1, max_influences=4)
    plain = decompose(anim, bones=6, iterations=30, reseed_every=0)
    moved_ = decompose(anim, bones=6, iterations=30, reseed_every=3)
    assert moved_.report.e_rms <= plain.report.e_rms * (1.0 + 1e-6)


def test_same_seed_same_moves_same_arrays():
    anim, _, _ = synthetic.articulated(300, 12, 5, seed=2, max_influences=4)
    a = decompose(anim, bones=8, iterations=20, reseed_every=3, seed=4)
    b = decompose(anim, bones=8, iterations=20, reseed_every=3, seed=4)
    np.testing.assert_array_equal(a.skinning.indices, b.skinning.indices)
    np.testing.assert_array_equal(a.skinning.weights, b.skinning.weights)
    np.testing.assert_array_equal(a.skinning.transforms, b.skinning.transforms)
    assert a.report.history == b.report.history


@pytest.mark.parametrize("bone_model", ["scaled", "affine"])
def test_moves_are_for_rigid_bones_only(bone_model):
    anim, _, _ = synthetic.articulated(200, 8, 3, seed=0, max_influences=2)
    solver = SSDRSolver(anim, 3, max_influences=2, bone_model=bone_model)
    assert solver.reseed_every == 0


@pytest.mark.parametrize("outcomes, expected", [
    (["skipped", "kept"], [5, 15]),  # nothing to move: twice the interval; kept: no more scheduled events
    (["rejected"], [5]),
    (["skipped", "skipped", "kept"], [5, 15, 35]),
])  # fmt: skip
def test_scheduled_events_stop_after_the_first_that_tries_moves(monkeypatch, outcomes, expected):
    # Scripted events: when they come depends only on the outcomes before them.
    anim, _, _ = synthetic.articulated(200, 8, 4, seed=0, max_influences=2)
    solver = SSDRSolver(anim, 4, max_influences=2, reseed_every=5, fit_rest=False)
    solver.initialize(seed=0)
    seen = []

    def scripted(rounds, gain, start, callback):
        seen.append(rounds)
        return (outcomes[len(seen) - 1] if len(seen) <= len(outcomes) else "skipped"), rounds

    monkeypatch.setattr(solver, "_try_moves", scripted)
    solver.iterate(iterations=40, tolerance=0.0)
    assert seen == expected


def test_no_event_at_the_tolerance_after_one_that_kept_moves(monkeypatch):
    # A loose tolerance: the run converges within a few rounds. The first convergence brings
    # the first event (kept, scripted); the next one ends the run without another event.
    anim, _, _ = synthetic.articulated(200, 8, 4, seed=0, max_influences=2)
    solver = SSDRSolver(anim, 4, max_influences=2, reseed_every=50, reseed_trial=0, fit_rest=False)
    solver.initialize(seed=0)
    seen = []

    def scripted(rounds, gain, start, callback):
        seen.append(rounds)
        return "kept", rounds

    monkeypatch.setattr(solver, "_try_moves", scripted)
    rounds = solver.iterate(iterations=40, tolerance=0.5)
    assert len(seen) == 1 and seen[0] < rounds < 40
    assert solver.stopped_by == "tolerance"
