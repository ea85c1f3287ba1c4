"""The GPU fast paths, checked on every device: the transform update by a warp a frame
(lanes) and by Gauss-Seidel levels, and SSDR rounds replayed as captured graphs.

Both must give the eager, one-thread-a-frame results bit for bit; the graph
capture must allocate nothing and read nothing back (it would fail on CUDA).
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from warpskin import synthetic
from warpskin.kernels.segments import build_segments
from warpskin.ssdr import kernels_moments as km
from warpskin.ssdr import kernels_transforms as kt
from warpskin.ssdr.joints import JointConstraints
from warpskin.ssdr.rounds import RoundRunner, graphs_wanted
from warpskin.ssdr.solver import SSDRSolver

from test_transforms import perturbed, rigid


def coupled_problem(rng, n: int = 400, t: int = 6, b: int = 9):
    """Every vertex on 3 of b bones (random): most bones neighbour each other."""
    from warpskin.model import Skinning

    rest = rng.normal(size=(n, 3))
    indices = np.stack([rng.choice(b, 3, replace=False) for _ in range(n)]).astype(np.int32)
    weights = rng.random((n, 3)) + 0.1
    weights /= weights.sum(axis=1, keepdims=True)
    truth = rigid(t, b, rng, angle=0.8)
    frames = Skinning(rest, indices, weights, truth).skin() + 0.01 * rng.normal(size=(t, n, 3))
    return rest, frames.astype(np.float32), indices, weights, truth


class Moments:
    def __init__(self, rest, frames, indices, weights, b, device):
        self.rest = wp.array(rest, dtype=wp.vec3d, device=device)
        self.frames = wp.array(frames, dtype=wp.vec3, device=device)
        idx = wp.array(indices, dtype=wp.int32, device=device)
        w = wp.array(weights, dtype=wp.float64, device=device)
        seg = build_segments(idx, w, b)
        self.pair = km.pair_moments(self.rest, idx, w, seg, b)
        self.counts, self.neighbours = km.pair_neighbours(self.pair)
        self.frame = km.frame_moments(self.frames, self.rest, w, seg, b)

    def update(self, start, sweeps, schedule, joints=None, scratch=None):
        m = wp.array(start, dtype=wp.mat44d, device=self.rest.device)
        kt.update_transforms(self.frame, self.pair, self.counts, self.neighbours, m, sweeps=sweeps, joints=joints,
                             schedule=schedule, scratch=scratch)  # fmt: skip
        return m.numpy()


def numpy_levels(counts, neighbours, order, joint_offsets, joint_other, pivot_bone):
    """Reference wavefront: 1 + the deepest earlier bone that bone j reads."""
    pos = np.empty(order.size, np.int64)
    pos[order] = np.arange(order.size)
    level = np.zeros(order.size, np.int64)
    for j in order:
        deps = list(neighbours[j, : counts[j]]) + list(joint_other[joint_offsets[j] : joint_offsets[j + 1]])
        if pivot_bone[j] >= 0:
            deps.append(pivot_bone[j])
        earlier = [level[k] + 1 for k in deps if pos[k] < pos[j]]
        level[j] = max(earlier, default=0)
    return level


def numpy_gauss_seidel(frame, pair, counts, neighbours, start, sweeps, proximal=1e-7):
    """Textbook Gauss-Seidel of weighted absolute orientation (no joints), bone order 0..B-1."""
    m = start.copy()
    t_count, b = m.shape[:2]
    for t in range(t_count):
        for _ in range(sweeps):
            for j in range(b):
                p = pair[j, j]
                x = frame[t, j] - sum(m[t, k] @ pair[k, j] for k in neighbours[j, : counts[j]])
                s = p[3, 3]
                pb, qb = p[:3, 3] / s, x[:3, 3] / s
                h = x[:3, :3] - s * np.outer(qb, pb) + proximal * s * m[t, j, :3, :3]
                u, _, vt = np.linalg.svd(h)
                d = np.sign(np.linalg.det(u @ vt))
                r = u @ np.diag([1.0, 1.0, d]) @ vt
                m[t, j, :3, :3] = r
                m[t, j, :3, 3] = qb - r @ pb
    return m


def test_level_schedule_equals_the_frame_sweep_bit_for_bit_and_numpy(device):
    rng = np.random.default_rng(0)
    rest, frames, indices, weights, truth = coupled_problem(rng)
    mom = Moments(rest, frames, indices, weights, truth.shape[1], device)
    start = perturbed(truth, rng, 0.3, 0.2)
    frames_way = mom.update(start, 3, "frames")
    levels_way = mom.update(start, 3, "levels")
    assert np.array_equal(levels_way, frames_way)
    assert np.array_equal(mom.update(start, 3, "lanes"), frames_way)
    # Only two level launches: the deeper bones share the last, run in order there.
    few = kt.LevelScratch.make(truth.shape[1], device, buckets=2)
    assert np.array_equal(mom.update(start, 3, "levels", scratch=few), frames_way)
    reference = numpy_gauss_seidel(mom.frame.numpy(), mom.pair.numpy(), mom.counts.numpy(), mom.neighbours.numpy(),
                                   start, 3)  # fmt: skip
    np.testing.assert_allclose(frames_way, reference, atol=1e-9)
    assert np.abs(frames_way - start).max() > 1e-3  # the sweeps did move the bones


@pytest.mark.parametrize("sweeps", [1, 2])
def test_unshared_bones_update_apart_bit_for_bit_the_sweep_and_numpy(device, sweeps):
    rng = np.random.default_rng(4)
    rest, frames, _, _, truth = coupled_problem(rng, b=7)
    b = truth.shape[1]
    one = rng.integers(0, b, size=(rest.shape[0], 1)).astype(np.int32)  # every vertex on one bone
    mom = Moments(rest, frames, one, np.ones((rest.shape[0], 1)), b, device)
    assert not mom.counts.numpy().any()  # no bone neighbours another
    start = perturbed(truth, rng, 0.3, 0.2)
    swept = mom.update(start, sweeps, "frames")
    apart = wp.array(start, dtype=wp.mat44d, device=device)
    kt.update_unshared(mom.frame, mom.pair, apart, sweeps=sweeps)
    assert np.array_equal(apart.numpy(), swept)
    reference = numpy_gauss_seidel(mom.frame.numpy(), mom.pair.numpy(), mom.counts.numpy(), mom.neighbours.numpy(),
                                   start, sweeps)  # fmt: skip
    np.testing.assert_allclose(swept, reference, atol=1e-9)
    assert np.abs(swept - start).max() > 1e-3


def test_level_schedule_keeps_joints_and_held_pivots_exact(device):
    rng = np.random.default_rng(1)
    rest, frames, indices, weights, truth = coupled_problem(rng, b=7)
    b = truth.shape[1]
    mom = Moments(rest, frames, indices, weights, b, device)
    parents = np.array([-1, 0, 1, 0, 3, 2, 5])
    positions = rng.normal(size=(b, 3))
    for fixed in (False, True):
        joints = JointConstraints.from_edges(b, parents, positions, np.full(b, 0.5), device, fixed_lengths=fixed)
        start = perturbed(truth, rng, 0.2, 0.1)
        frames_way = mom.update(start, 2, "frames", joints=joints)
        assert np.array_equal(mom.update(start, 2, "levels", joints=joints), frames_way)
        assert np.array_equal(mom.update(start, 2, "lanes", joints=joints), frames_way)
        few = kt.LevelScratch.make(b, device, buckets=3)
        assert np.array_equal(mom.update(start, 2, "levels", joints=joints, scratch=few), frames_way)


def test_lanes_take_more_neighbours_than_a_warp_has_lanes(device):
    # 48 bones, every vertex on 6 of the first 40: a bone neighbours up to 39 others, more than
    # the 32 lanes of a frame's block on CUDA (two fills a bone there); the last 8 bones have no
    # mass and keep their transforms.
    rng = np.random.default_rng(5)
    rest, frames, indices, weights, truth = coupled_problem(rng, n=1500, t=3, b=48)
    rng2 = np.random.default_rng(6)
    indices = np.stack([rng2.choice(40, 6, replace=False) for _ in range(rest.shape[0])]).astype(np.int32)
    weights = rng2.random(indices.shape) + 0.1
    weights /= weights.sum(axis=1, keepdims=True)
    mom = Moments(rest, frames, indices, weights, 48, device)
    counts = mom.counts.numpy()
    assert counts.max() > kt.FRAME_LANES and counts[40:].max() == 0
    start = perturbed(truth, rng, 0.3, 0.2)
    frames_way = mom.update(start, 2, "frames")
    assert np.array_equal(mom.update(start, 2, "lanes"), frames_way)
    assert np.array_equal(frames_way[:, 40:], start[:, 40:])
    assert np.abs(frames_way - start).max() > 1e-3


def test_schedule_defaults_and_bad_names(monkeypatch):
    monkeypatch.delenv("WARPSKIN_TRANSFORM_SCHEDULE", raising=False)
    assert kt.transform_schedule("cpu") == "frames"
    if wp.is_cuda_available():
        assert kt.transform_schedule("cuda:0") == "lanes"
    monkeypatch.setenv("WARPSKIN_TRANSFORM_SCHEDULE", "levels")
    assert kt.transform_schedule("cpu") == "levels" and kt.use_levels("cpu")
    assert kt.transform_schedule("cpu", "lanes") == "lanes"
    with pytest.raises(ValueError, match="schedule must be one of"):
        kt.transform_schedule("cpu", "waves")


def test_bone_levels_match_numpy(device):
    rng = np.random.default_rng(2)
    rest, frames, indices, weights, truth = coupled_problem(rng, b=11)
    b = truth.shape[1]
    mom = Moments(rest, frames, indices, weights, b, device)
    parents = np.array([-1, 0, 0, 1, 2, 4, 4, 3, 7, 8, 5])
    joints = JointConstraints.from_edges(b, parents, rng.normal(size=(b, 3)), np.ones(b), device, fixed_lengths=True)
    buckets = 4
    sc = kt.LevelScratch.make(b, device, buckets=buckets)
    wp.launch(kt._bone_levels, dim=1, inputs=[mom.counts, mom.neighbours, joints.offsets, joints.other,
              joints.pivot_bone, joints.order, sc.position, sc.level, sc.offsets, sc.bones], device=device)  # fmt: skip
    order = joints.order.numpy()
    want = numpy_levels(mom.counts.numpy(), mom.neighbours.numpy(), order, joints.offsets.numpy(),
                        joints.other.numpy(), joints.pivot_bone.numpy())  # fmt: skip
    np.testing.assert_array_equal(sc.level.numpy(), want)
    bucket = np.minimum(want, buckets - 1)
    np.testing.assert_array_equal(sc.offsets.numpy(), np.concatenate([[0], np.cumsum(np.bincount(bucket, minlength=buckets))]))
    # Each bucket lists its bones in the sweep order.
    np.testing.assert_array_equal(sc.bones.numpy(), order[np.argsort(bucket[order], kind="stable")])


def small_solver(device, graphs):
    anim, _, _ = synthetic.articulated(500, 14, 6, seed=3, max_influences=4)
    solver = SSDRSolver(anim, 6, device=str(device), graphs=graphs)
    solver.initialize(seed=0)
    return solver


def test_graph_rounds_equal_eager_rounds_bit_for_bit(device):
    runs = {}
    for graphs in (False, True):
        solver = small_solver(device, graphs)
        solver.iterate(iterations=20, tolerance=0.0)
        runs[graphs] = (solver.history, solver.weights.indices.numpy(), solver.weights.weights.numpy(),
                        solver.transforms.numpy(), solver.accepted, solver.round_steps)  # fmt: skip
    eager, graph = runs[False], runs[True]
    assert graph[0] == eager[0]
    for a, b in zip(graph[1:4], eager[1:4]):
        assert np.array_equal(a, b)
    assert graph[4] == eager[4]
    assert 0 < eager[4] < 19  # 19 momentum trials: both accepted and rejected ones (17 and 2 on the CPU)
    assert eager[5]["replayed"] == 0 and graph[5]["replayed"] > 0 and graph[5]["captured"] > 0


def forbid_inside_captures(device, monkeypatch) -> None:
    """Make allocations and host reads fail while ``device`` captures a graph (on CUDA they would)."""

    def guard(name, real):
        def wrapped(*args, **kwargs):
            if wp.get_device(device).is_capturing:
                raise AssertionError(f"{name} inside a graph capture")
            return real(*args, **kwargs)

        return wrapped

    for name in ("empty", "zeros", "ones", "full", "empty_like", "zeros_like", "clone", "synchronize",
                 "synchronize_device"):  # fmt: skip
        monkeypatch.setattr(wp, name, guard(name, getattr(wp, name)))
    monkeypatch.setattr(wp.array, "numpy", guard("numpy()", wp.array.numpy))
    monkeypatch.setattr(wp.array, "assign", guard("assign()", wp.array.assign))


def test_a_capture_allocates_nothing_and_reads_nothing_back(device, monkeypatch):
    solver = small_solver(device, True)

    forbid_inside_captures(device, monkeypatch)
    solver.iterate(iterations=10, tolerance=0.0)
    assert solver.round_steps["captured"] >= 3


def test_graphs_switch(device, monkeypatch):
    monkeypatch.delenv("WARPSKIN_GRAPHS", raising=False)
    assert graphs_wanted(device) is False  # opt-in until checked on a GPU
    monkeypatch.setenv("WARPSKIN_GRAPHS", "1")
    assert graphs_wanted(device) == (not wp.get_device(device).is_cuda or wp.is_mempool_enabled(device))
    assert graphs_wanted(device, False) is False
    monkeypatch.setenv("WARPSKIN_GRAPHS", "0")
    assert graphs_wanted(device) is False
    assert not RoundRunner(small_solver(device, None)).graphs
    with pytest.raises(ValueError):
        kt.use_levels(device, "diagonal")


@pytest.mark.parametrize("split, merges", [("far", 0), ("rest", 1), ("patch", 0)])
def test_graph_clustering_equals_eager_bit_for_bit(device, split, merges):
    from warpskin.ssdr.clustering import cluster_states

    anim, _, _ = synthetic.articulated(600, 12, 7, seed=5, max_influences=2)
    solver = SSDRSolver(anim, 7, device=str(device))
    runs = {}
    for graphs in (False, True):
        states = cluster_states(solver.data, 7, seed=1, split=split, merges=merges, graphs=graphs, moves=False,
                                fitter=solver.fitter, subspace=solver.subspace)  # fmt: skip
        runs[graphs] = [(labels.numpy(), transforms.numpy()) for labels, transforms in states]
    assert len(runs[True]) == len(runs[False])
    for (la, ta), (lb, tb) in zip(runs[False], runs[True]):
        assert np.array_equal(la, lb) and np.array_equal(ta, tb)
    assert np.unique(runs[True][0][0]).size == 7


def test_clustering_capture_allocates_nothing_and_reads_nothing_back(device, monkeypatch):
    from warpskin.ssdr.clustering import cluster_states

    anim, _, _ = synthetic.articulated(500, 10, 6, seed=2, max_influences=2)
    solver = SSDRSolver(anim, 6, device=str(device))
    captures = []
    real_capture = wp.ScopedCapture

    def counting(*args, **kwargs):
        captures.append(1)
        return real_capture(*args, **kwargs)

    forbid_inside_captures(device, monkeypatch)
    monkeypatch.setattr(wp, "ScopedCapture", counting)
    cluster_states(solver.data, 6, graphs=True, fitter=solver.fitter, subspace=solver.subspace)
    assert len(captures) >= 3  # a level 1 -> 2 -> 4 -> 6: one capture each after the first fit
