"""SSDR end to end: ``warpskin.decompose`` and its clustering on ground-truth rigs.

The synthetic rigs (``warpskin.synthetic``) are exact LBS, so the true bone
count must be recovered to E_RMS well below 0.1; the report must agree with
the numpy reference skinning and metrics; UsdSkel must play the result back.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import warp as wp
from pxr import Sdf, Usd, UsdGeom, UsdSkel

from warpskin import synthetic
from warpskin.errors import InputError
from warpskin.io import load_animation, write_usd
from warpskin.io import validation_errors
from warpskin.metrics import reconstruction_error
from warpskin.ssdr.clustering import best_clustering, candidate_starts, cluster_bones, cluster_states, several_parts
from warpskin.problem import upload
from warpskin.ssdr import decompose
from warpskin.ssdr.subspace import build_subspace

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"

REPORT_KEYS = {
    "e_rms", "max_error", "vertices", "frames", "bones", "max_influences", "iterations", "seconds", "device",
    "frame_e_rms", "history",
}


@pytest.fixture(scope="module")
def tube():
    return synthetic.tube(frames=12)


def check_weights(skinning, bone_count: int, k: int) -> None:
    n = skinning.vertex_count
    assert skinning.indices.shape == (n, k) and skinning.weights.shape == (n, k)
    assert skinning.transforms.shape[1] == bone_count
    w = skinning.weights
    assert np.isfinite(w).all() and (w >= 0.0).all()
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-9)
    assert ((w > 0).sum(axis=1) <= k).all()
    used = skinning.indices[w > 0]
    assert used.min() >= 0 and used.max() < bone_count
    r = skinning.transforms[..., :3, :3]
    np.testing.assert_allclose(r @ np.swapaxes(r, -1, -2), np.broadcast_to(np.eye(3), r.shape), atol=1e-6)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-6)


def check_report(result, anim, bones: int, k: int) -> None:
    report = result.report
    assert REPORT_KEYS <= set(report.to_dict())
    assert report.vertices == anim.vertex_count and report.frames == anim.frame_count
    assert report.bones == bones and report.max_influences == k
    assert report.iterations == len(report.history) >= 1
    assert len(report.frame_e_rms) == anim.frame_count
    assert report.seconds > 0.0
    stats = reconstruction_error(anim.frames, result.skinning.skin(), anim.bbox_diagonal())
    # The solver measures in float32 frames and normalised units: agreement to 1e-4 relative
    # (plus 1e-3 absolute for exact fits, where both are float32 round-off).
    assert report.e_rms == pytest.approx(stats.e_rms, rel=1e-4, abs=1e-3)
    assert report.max_error == pytest.approx(stats.max_error, rel=1e-4, abs=1e-2)
    np.testing.assert_allclose(report.frame_e_rms, stats.frame_e_rms, rtol=1e-4, atol=1e-3)
    assert report.history[-1] == pytest.approx(report.e_rms, rel=1e-4, abs=1e-3)
    history = np.array(report.history)
    assert (np.diff(history) <= 1e-9 * history[:-1]).all(), f"E_RMS rose: {history}"


# ------------------------------------------------------------- recovering rigs


def test_tube_rig_is_recovered(device, tube):
    anim, truth, _ = tube
    result = decompose(anim, bones=truth.bone_count, max_influences=2, iterations=30, device=str(device))
    assert result.report.e_rms < 0.1
    assert result.report.device == str(device)
    check_weights(result.skinning, truth.bone_count, 2)
    check_report(result, anim, truth.bone_count, 2)
    assert result.skeleton.joint_count == truth.bone_count
    # An exact rig's rest is already the best one: the fitted rest stays on it.
    assert result.report.rest_shift_max < 0.05


def test_the_weight_solve_leaves_what_the_rest_fit_reads(device):
    # sum_t A_t^T v'_t (A_t = sum_s w_s R_t,s) for the solved weights and the transforms they
    # were solved for, against numpy; setting or undoing weights drops it.
    from warpskin.ssdr.solver import SSDRSolver

    anim, _, _ = synthetic.articulated(300, 10, 4, seed=5, max_influences=3)
    solver = SSDRSolver(anim, 4, max_influences=3, device=str(device))
    solver.initialize(seed=0)
    assert solver.weights.rest_rhs is None  # the clustering's labels: set, not solved
    solver.iterate(iterations=4, tolerance=0.0)
    step = solver.weights
    sq = step.solve(solver.transforms, screen=False)
    assert np.isfinite(sq)
    idx, w = step.indices.numpy(), step.weights.numpy()
    m = solver.transforms.numpy()[:, idx]  # [T, N, K, 4, 4]
    a = np.einsum("nk,tnkij->tnij", w, m[..., :3, :3])
    frames = solver.data.frames.numpy().astype(np.float64)
    expected = np.einsum("tnji,tnj->ni", a, frames)
    np.testing.assert_allclose(step.rest_rhs.numpy(), expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())
    step.undo()
    assert step.rest_rhs is None


def test_a_wrong_rest_pose_is_fitted_back_and_kept_when_asked(device, tube):
    anim, truth, _ = tube
    diagonal = anim.bbox_diagonal()
    noise = 0.003 * diagonal * np.random.default_rng(0).normal(size=anim.rest.shape)
    wrong = dataclasses.replace(anim, rest=anim.rest + noise)
    options = dict(bones=truth.bone_count, max_influences=2, iterations=30, device=str(device))
    kept = decompose(wrong, fit_rest=False, **options)
    fitted = decompose(wrong, **options)
    np.testing.assert_array_equal(kept.skinning.rest, wrong.rest)
    assert kept.report.rest_shift is None and "rest_shift" not in kept.report.to_dict()
    # Rigid bones cannot absorb per-vertex rest noise; fitting the rest removes most of the error
    # and moves the rest points most of the way back to the true ones.
    assert fitted.report.e_rms < 0.1 * kept.report.e_rms
    distance = np.linalg.norm(fitted.skinning.rest - anim.rest, axis=1).mean()
    assert distance < 0.3 * np.linalg.norm(noise, axis=1).mean()
    shift = np.linalg.norm(fitted.skinning.rest - wrong.rest, axis=1) * 1000.0 / wrong.bbox_diagonal()
    assert fitted.report.rest_shift == pytest.approx(shift.mean(), rel=1e-6)
    assert fitted.report.rest_shift_max == pytest.approx(shift.max(), rel=1e-6)
    check_report(fitted, wrong, truth.bone_count, 2)


@pytest.mark.parametrize("seed", [0, 1])
def test_articulated_rig_is_recovered(device, seed):
    anim, truth, _ = synthetic.articulated(300, 16, 4, seed=seed, max_influences=2)
    result = decompose(anim, bones=4, max_influences=2, iterations=30, device=str(device))
    assert result.report.e_rms < 0.1
    check_weights(result.skinning, 4, 2)
    check_report(result, anim, 4, 2)


@pytest.mark.parametrize("variant", ["far and large", "no faces"])
def test_units_and_topology_do_not_matter(tube, variant):
    # The solver works in normalised units: metres 1e5 from the origin fit as well as centimetres
    # near it; without faces (a point cloud) the candidates come from the global screening alone.
    anim, truth, _ = tube
    if variant == "far and large":
        frames = (anim.frames.astype(np.float64) * 1000.0 + 1e5).astype(np.float32)
        anim = dataclasses.replace(anim, rest=anim.rest * 1000.0 + 1e5, frames=frames)
    else:
        anim = dataclasses.replace(anim, face_counts=np.zeros(0, np.int32), face_indices=np.zeros(0, np.int32))
    result = decompose(anim, bones=truth.bone_count, max_influences=2, iterations=30)
    assert result.report.e_rms < 0.1
    check_weights(result.skinning, truth.bone_count, 2)
    check_report(result, anim, truth.bone_count, 2)


def test_underfit_report_matches_numpy_metrics(device, tube):
    # Two bones for a four-bone tube: a real error, so the report is checked at full precision.
    anim, _, _ = tube
    result = decompose(anim, bones=2, max_influences=2, iterations=6, device=str(device))
    stats = reconstruction_error(anim.frames, result.skinning.skin(), anim.bbox_diagonal())
    assert stats.e_rms > 1.0
    assert result.report.e_rms == pytest.approx(stats.e_rms, rel=1e-5)
    assert result.report.max_error == pytest.approx(stats.max_error, rel=1e-5)
    check_report(result, anim, 2, 2)


def test_more_influences_than_bones_and_a_single_bone(tube):
    anim, _, _ = tube
    result = decompose(anim, bones=3, max_influences=8, iterations=3)
    assert result.report.max_influences == 3
    check_weights(result.skinning, 3, 3)
    one = decompose(anim, bones=1, max_influences=4, iterations=3)
    check_weights(one.skinning, 1, 1)
    np.testing.assert_array_equal(one.skinning.indices, 0)
    assert np.isfinite(one.report.e_rms) and one.report.e_rms > 1.0  # one rigid motion cannot bend
    check_report(one, anim, 1, 1)


def test_callback_sees_every_round(tube):
    anim, _, _ = tube
    seen = []
    result = decompose(anim, bones=4, max_influences=2, iterations=5, callback=lambda it, e: seen.append((it, e)))
    assert [it for it, _ in seen] == list(range(1, result.report.iterations + 1))
    np.testing.assert_allclose([e for _, e in seen], result.report.history)


def test_tolerance_stops_early():
    anim, _, _ = synthetic.articulated(300, 12, 5, seed=1, max_influences=4)
    loose = decompose(anim, bones=5, iterations=30, tolerance=0.5)
    tight = decompose(anim, bones=5, iterations=30, tolerance=0.0)
    assert loose.report.iterations < tight.report.iterations
    assert tight.report.e_rms <= loose.report.e_rms
    # The report says which rule ended the rounds (tolerance 0 never stops: the cap does,
    # unless the rig came out exact).
    assert loose.report.stopped_by == "tolerance"
    assert tight.report.stopped_by in ("cap", "exact")
    assert (tight.report.stopped_by == "cap") == (tight.report.iterations == 30)


def test_default_stop_is_the_tolerance_not_the_cap():
    from warpskin.ssdr.solver import ROUND_CAP, TOLERANCE

    # fewer bones than the rig has: no exact fit, so only the tolerance or the cap can stop it
    anim, _, _ = synthetic.articulated(300, 12, 5, seed=1, max_influences=4)
    result = decompose(anim, bones=3, max_influences=2)
    report = result.report
    assert (report.tolerance, report.stopped_by) == (TOLERANCE, "tolerance")
    assert 1 < report.iterations < ROUND_CAP
    sq = np.asarray(report.history) ** 2
    # the last round gained less than the tolerance of the error before it (E_RMS^2 is
    # proportional to the squared error), and the history shows every round
    assert sq[-2] - sq[-1] <= TOLERANCE * sq[-2] and len(report.history) == report.iterations


@pytest.mark.parametrize("plain_gain", [0.1, 1e-6])
def test_a_kept_momentum_step_that_gains_little_does_not_end_the_run(monkeypatch, tube, plain_gain):
    # Scripted rounds: an extrapolated (momentum) step gains next to nothing, a plain step
    # gains plain_gain. Only a plain round's gain may stop the run by the tolerance.
    from warpskin.ssdr import solver as solver_module

    kinds = []

    class Scripted:
        counts: dict = {}

        def __init__(self, solver, graphs=None):
            pass

        def run(self, *, fit, beta, previous, screen):
            if previous is None:
                kinds.append("first")
                return 1.0, None
            if beta > 0.0:
                kinds.append("momentum")
                return previous * (1.0 - 1e-6), True
            kinds.append("plain")
            return previous * (1.0 - plain_gain), None

        def close(self):
            pass

    anim, _, _ = tube
    s = solver_module.SSDRSolver(anim, 4, reseed_every=0, fit_rest=False)
    s.initialize(seed=0)
    monkeypatch.setattr(solver_module, "RoundRunner", Scripted)
    rounds = s.iterate(iterations=12, tolerance=1e-3)
    assert kinds[0] == "first" and kinds[1] == "momentum"
    # Every momentum round that gained too little is followed by a plain one.
    for a, b in zip(kinds, kinds[1:]):
        assert a != "momentum" or b == "plain"
    if plain_gain > 1e-3:
        assert rounds == 12 and kinds.count("plain") >= 5
    else:
        assert kinds == ["first", "momentum", "plain"] and rounds == 3


# ------------------------------------------------------------------ clustering


def test_many_independent_bones_over_many_frames_are_clustered_in_more_directions():
    # 80 bones moving independently over 200 frames: their trajectories need 30 directions to keep
    # all but 1e-4 of the energy, and ranking bones in the default 12 mixes the clusters up.
    anim, _, _ = synthetic.articulated(3000, 200, 80, seed=0, max_influences=4)
    sub = build_subspace(upload(anim, wp.get_device("cpu")), keep="auto")
    assert sub.screen_rank >= 24 and sub.rank == sub.screen_rank
    auto = decompose(anim, 80, iterations=6, tolerance=0.0).report.e_rms
    twelve = decompose(anim, 80, iterations=6, tolerance=0.0, screen_rank=12).report.e_rms
    assert auto < 0.6 * twelve, (auto, twelve)
    # A few bones over few frames keep the default 12 (or every direction there is, if fewer).
    few = upload(synthetic.articulated(3000, 40, 10, seed=0, max_influences=4)[0], wp.get_device("cpu"))
    assert build_subspace(few, keep="auto").screen_rank == min(12, build_subspace(few).rank)


@pytest.mark.parametrize("bones", [1, 3, 7])
def test_cluster_bones_gives_exactly_b_nonempty_clusters(device, tube, bones):
    anim, _, _ = tube
    with wp.ScopedDevice(device):
        data = upload(anim, device)
        labels, transforms = cluster_bones(data, bones, seed=0)
        labels, transforms = labels.numpy(), transforms.numpy()
    assert labels.shape == (anim.vertex_count,)
    np.testing.assert_array_equal(np.unique(labels), np.arange(bones))
    assert transforms.shape == (anim.frame_count, bones, 4, 4)
    r = transforms[..., :3, :3]
    assert np.isfinite(transforms).all()
    np.testing.assert_allclose(r @ np.swapaxes(r, -1, -2), np.broadcast_to(np.eye(3), r.shape), atol=1e-6)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-6)


@pytest.mark.parametrize("split", ["far", "rest"])
def test_every_clustering_of_a_run_has_exactly_b_nonempty_clusters(device, split):
    # The merge-split moves empty a cluster and split another: each state must still have B.
    anim, truth, _ = synthetic.creature(frames=4)
    with wp.ScopedDevice(device):
        data = upload(anim, device)
        states = cluster_states(data, truth.bone_count, seed=0, split=split, merges=2)
        first, _ = cluster_bones(data, truth.bone_count, seed=0, split=split)
        first = first.numpy()
    assert 1 <= len(states) <= 3
    np.testing.assert_array_equal(states[0][0].numpy(), first)  # the plain clustering comes first
    for labels, transforms in states:
        np.testing.assert_array_equal(np.unique(labels.numpy()), np.arange(truth.bone_count))
        assert np.isfinite(transforms.numpy()).all()


def test_moved_vertices_update_the_moments_as_a_fresh_pass_would(device):
    from warpskin.ssdr.steps import TransformFitter

    anim, _, _ = synthetic.articulated(700, 9, 5, seed=4, max_influences=2)
    rng = np.random.default_rng(0)
    with wp.ScopedDevice(device):
        data = upload(anim, device)
        n = data.vertex_count
        ones = wp.array(np.ones((n, 1)), dtype=wp.float64)
        old = rng.integers(0, 5, n).astype(np.int32)
        new = old.copy()
        moving = rng.choice(n, 60, replace=False)
        new[moving] = (old[moving] + rng.integers(1, 5, 60)) % 5
        fresh = TransformFitter(data, 5)
        fresh.moments(wp.array(new.reshape(-1, 1)), ones, 5)
        moved = TransformFitter(data, 5)
        moved.moments(wp.array(old.reshape(-1, 1)), ones, 5)
        assert not moved.move_vertices(old, rng.permutation(old), 5)  # most vertices moved: left alone
        assert moved.move_vertices(old, new, 5)
        frame_got, frame_want = moved.frame_mom.numpy(), fresh.frame_mom.numpy()
        pair_got, pair_want = moved.pair_mom.numpy(), fresh.pair_mom.numpy()
        two = TransformFitter(data, 5)
        two.moments(wp.array(np.stack([old, new], 1)), wp.array(np.full((n, 2), 0.5)), 5)
        assert not two.move_vertices(old, new, 5)  # the last tables were not one bone a vertex
    scale = np.abs(frame_want).max()
    np.testing.assert_allclose(frame_got, frame_want, rtol=0, atol=1e-13 * scale)
    np.testing.assert_allclose(pair_got, pair_want, rtol=0, atol=1e-13 * np.abs(pair_want).max())
    np.testing.assert_array_equal(pair_got[:, :, 3, 3], pair_want[:, :, 3, 3])  # masses: counts, exact
    assert np.array_equal(pair_got[~np.eye(5, dtype=bool)], np.zeros_like(pair_got[~np.eye(5, dtype=bool)]))


def test_a_clustering_that_follows_the_moved_vertices_ends_where_the_fresh_sums_do(device, monkeypatch):
    from warpskin.ssdr.steps import TransformFitter

    followed_rounds = []
    real = TransformFitter.move_vertices

    def counted(self, *args, **kwargs):
        done = real(self, *args, **kwargs)
        followed_rounds.append(done)
        return done

    monkeypatch.setattr(TransformFitter, "move_vertices", counted)
    anim, _, _ = synthetic.articulated(900, 10, 7, seed=6, max_influences=2)
    with wp.ScopedDevice(device):
        data = upload(anim, device)
        runs = {m: cluster_states(data, 7, seed=1, moves=m, graphs=False) for m in (False, True)}
        plain, followed = ([(la.numpy(), tr.numpy()) for la, tr in runs[m]] for m in (False, True))
    assert sum(followed_rounds) >= 10  # most of the k-means rounds after a level's first
    assert len(plain) == len(followed)
    for (la, ta), (lb, tb) in zip(plain, followed):
        np.testing.assert_array_equal(la, lb)
        np.testing.assert_allclose(tb, ta, rtol=0, atol=1e-9)


def test_best_clustering_keeps_the_plain_start_unless_clearly_beaten(tube):
    anim, _, _ = tube
    data = upload(anim, wp.get_device("cpu"))
    plain, _ = cluster_bones(data, 3, seed=0)
    plain = plain.numpy()
    for scores, winner in [([1.0, 0.92, 0.91], 0), ([1.0, 0.8, 0.4], 2), ([1.0, 0.85, 0.8], 1)]:  # 10% margin
        seen = []

        def score(labels, transforms, scores=scores, seen=seen):
            seen.append(labels.numpy())
            return scores[len(seen) - 1]

        labels, _, run, state = best_clustering(data, 3, score, seed=0, candidates=3, merges=0)
        # Three runs of one clustering each (far, rest, far at seed + 1), scored in that order.
        assert len(seen) == 3 and candidate_starts(0, 3) == [("far", 0), ("rest", 0), ("far", 1)]
        assert candidate_starts(0, 1, parts=True) == [("far", 0), ("patch", 0)]
        assert (run, state) == (winner, 0)
        np.testing.assert_array_equal(labels.numpy(), seen[winner])
    np.testing.assert_array_equal(seen[0], plain)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_few_poses_rig_is_recovered_for_every_seed(seed):
    # Four poses of the 14-bone creature: the plain hierarchical clustering ends in a
    # local minimum at E_RMS ~0.2 for every seed; the merge-split moves recover the rig.
    anim, truth, _ = synthetic.creature(frames=4)
    result = decompose(anim, bones=truth.bone_count, iterations=30, seed=seed)
    assert result.report.e_rms < 0.02
    check_weights(result.skinning, truth.bone_count, 4)


def test_more_init_seeds_are_deterministic_and_never_start_worse():
    anim, truth, _ = synthetic.articulated(1200, 4, 8, seed=1)
    runs = [decompose(anim, bones=8, iterations=6, seed=5, init_seeds=3) for _ in range(2)]
    a, b = (r.skinning for r in runs)
    np.testing.assert_array_equal(a.weights, b.weights)
    np.testing.assert_array_equal(a.transforms, b.transforms)
    one = decompose(anim, bones=8, iterations=1, seed=5, init_seeds=1).report.e_rms
    three = decompose(anim, bones=8, iterations=1, seed=5, init_seeds=3).report.e_rms
    assert three <= one  # the first round is the score: more candidates can only lower it
    with pytest.raises(InputError, match="`init_seeds`"):
        decompose(anim, bones=8, init_seeds=0)


def test_merge_split_moves_run_by_default_only_for_few_poses():
    # They pay where the trajectory subspace is tiny (few example poses); on long sequences they
    # were never kept or ended no better, so there the default clustering skips them.
    from warpskin.ssdr.clustering import FEW_POSES, default_merges

    assert default_merges(FEW_POSES, parts=False) == 2
    assert default_merges(FEW_POSES + 1, parts=False) == 0
    assert default_merges(FEW_POSES + 1, parts=True) == 2  # several parts: they pay there too
    many, _, _ = synthetic.tube(frames=FEW_POSES + 1)
    plain = decompose(many, bones=3, iterations=2, init_merges=0).skinning
    default = decompose(many, bones=3, iterations=2).skinning
    np.testing.assert_array_equal(plain.weights, default.weights)
    few, _, _ = synthetic.tube(frames=FEW_POSES)
    merged = decompose(few, bones=3, iterations=2, init_merges=2).skinning
    default = decompose(few, bones=3, iterations=2).skinning
    np.testing.assert_array_equal(merged.weights, default.weights)


def test_no_merges_and_one_seed_start_from_the_plain_clustering():
    from warpskin.ssdr import SSDRSolver

    anim, truth, _ = synthetic.creature(frames=4)
    solver = SSDRSolver(anim, truth.bone_count, init_seeds=1, init_merges=0)
    if several_parts(solver.data):  # a mesh of parts also tries patch splits (test_robustness)
        anim = dataclasses.replace(anim, face_counts=np.zeros(0, np.int32), face_indices=np.zeros(0, np.int32))
        solver = SSDRSolver(anim, truth.bone_count, init_seeds=1, init_merges=0)
    assert not several_parts(solver.data)
    solver.initialize(seed=2)
    labels, transforms = cluster_bones(solver.data, truth.bone_count, seed=2, subspace=solver.subspace)
    np.testing.assert_array_equal(solver.weights.indices.numpy()[:, 0], labels.numpy())
    np.testing.assert_array_equal(solver.transforms.numpy(), transforms.numpy())


def test_cluster_bones_on_the_true_count_separates_the_rigid_parts(tube):
    # Away from the joints the tube is rigid per bone: those vertices must share a cluster
    # with each other and with no vertex of another bone's rigid part.
    anim, truth, _ = tube
    data = upload(anim, wp.get_device("cpu"))
    labels, _ = cluster_bones(data, truth.bone_count, seed=0)
    labels = labels.numpy()
    rigid = truth.weights[:, 0] > 0.999
    true_bone = truth.indices[:, 0]
    for j in range(truth.bone_count):
        mine = labels[rigid & (true_bone == j)]
        assert np.unique(mine).size == 1
    owners = [labels[rigid & (true_bone == j)][0] for j in range(truth.bone_count)]
    assert sorted(owners) == list(range(truth.bone_count))


def test_as_many_bones_as_vertices():
    anim, _, _ = synthetic.tube(segments=2, rings_per_segment=2, sides=4, frames=6)
    result = decompose(anim, bones=anim.vertex_count, max_influences=2, iterations=3)
    check_weights(result.skinning, anim.vertex_count, 2)
    assert result.report.e_rms < 0.1


# ----------------------------------------------------------------- determinism


def test_same_seed_gives_identical_arrays(device, tube):
    anim, _, _ = tube
    runs = [decompose(anim, bones=5, max_influences=3, iterations=4, seed=3, device=str(device)) for _ in range(2)]
    a, b = (r.skinning for r in runs)
    np.testing.assert_array_equal(a.indices, b.indices)
    np.testing.assert_array_equal(a.weights, b.weights)
    np.testing.assert_array_equal(a.transforms, b.transforms)
    assert runs[0].report.history == runs[1].report.history
    other = decompose(anim, bones=5, max_influences=3, iterations=4, seed=4, device=str(device))
    check_weights(other.skinning, 5, 3)  # may differ from seed 3; must still be a valid rig
    check_report(other, anim, 5, 3)


def test_result_does_not_depend_on_the_cpu_thread_count(monkeypatch):
    # Big enough (588 vertices) that the per-vertex launches are split over threads.
    anim, _, _ = synthetic.tube(rings_per_segment=12, frames=10)
    results = []
    for threads in ("1", "3"):
        monkeypatch.setenv("WARPSKIN_THREADS", threads)
        results.append(decompose(anim, bones=6, max_influences=3, iterations=4, seed=1))
    a, b = (r.skinning for r in results)
    np.testing.assert_array_equal(a.indices, b.indices)
    np.testing.assert_array_equal(a.weights, b.weights)
    np.testing.assert_array_equal(a.transforms, b.transforms)
    np.testing.assert_array_equal(a.rest, b.rest)  # the fitted rest too (from round 2 of 4)


# ---------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    "options, message",
    [
        (dict(bones=301), "only 300 vertices"),
        (dict(bones=0), "`bones` must be at least 1"),
        (dict(bones=-3), "`bones` must be at least 1"),
        (dict(bones=4, max_influences=0), "`max_influences` must be at least 1"),
        (dict(bones=4, rest_pull=0.0), "`rest_pull` must be a positive number"),
        (dict(bones=4, rest_pull=float("nan")), "`rest_pull` must be a positive number"),
    ],
)
def test_bad_counts_raise_input_error(options, message):
    anim, _, _ = synthetic.tube(frames=3)
    with pytest.raises(InputError, match=message):
        decompose(anim, **options)


def test_bad_animation_raises_input_error():
    anim, _, _ = synthetic.tube(frames=3)
    anim.frames[1, 7] = np.nan
    with pytest.raises(InputError, match="NaN"):
        decompose(anim, bones=2)


@pytest.mark.skipif(wp.is_cuda_available(), reason="a CUDA GPU is present")
def test_cuda_without_gpu_raises_input_error():
    anim, _, _ = synthetic.tube(frames=3)
    with pytest.raises(InputError, match="no CUDA GPU"):
        decompose(anim, bones=2, device="cuda:0")


# -------------------------------------------------------------------- USD out


def baked_points(path: Path, prim_name: str, times: np.ndarray) -> np.ndarray:
    """Points UsdSkel.BakeSkinning computes for /<name>/mesh, on an in-memory copy of the file."""
    copy = Sdf.Layer.CreateAnonymous(".usda")
    copy.TransferContent(Sdf.Layer.FindOrOpen(str(path)))
    stage = Usd.Stage.Open(copy)
    assert UsdSkel.BakeSkinning(stage.Traverse())
    points = UsdGeom.Mesh(stage.GetPrimAtPath(f"/{prim_name}/mesh")).GetPointsAttr()
    return np.stack([np.asarray(points.Get(float(t))) for t in times])


@pytest.mark.parametrize("suffix", [".usda", ".usdc"])
def test_usd_round_trip_bakes_to_the_model(tmp_path, tube, suffix):
    anim, _, _ = tube
    result = decompose(anim, bones=4, max_influences=2, iterations=10)
    out = write_usd(result, tmp_path / f"tube_rig{suffix}")
    assert validation_errors(out) == []
    expected = result.skinning.skin()
    baked = baked_points(out, anim.name, anim.time_codes)
    tolerance = 1e-4 * anim.bbox_diagonal()
    assert np.abs(baked - expected).max() < tolerance
    # And the rig still reproduces the animation it was fitted to.
    stats = reconstruction_error(anim.frames, baked, anim.bbox_diagonal())
    assert stats.e_rms < 0.1 + result.report.e_rms


# ---------------------------------------------------------------- real data


@pytest.mark.skipif(not (DATA / "dembones_bone.usdc").exists(), reason=f"shared data not found at {DATA}")
def test_dembones_bone_sample(tmp_path):
    anim = load_animation(DATA / "dembones_bone.usdc")
    assert anim.vertex_count == 754
    result = decompose(anim, bones=10, max_influences=4, iterations=5)
    check_weights(result.skinning, 10, 4)
    check_report(result, anim, 10, 4)
    # Dem Bones itself reaches 1.07 with 27 bones and 30 iterations; 10 bones in 5 rounds land near 1.1-1.5.
    assert result.report.e_rms < 2.5
    out = write_usd(result, tmp_path / "bone_rig.usdc")
    assert validation_errors(out) == []


def test_many_bones_settle_on_real_data():
    # horse_gallop with 100 bones: k-means keeps emptying small clusters at that
    # count; dropping and re-splitting them used to cycle until the clustering gave up.
    path = DATA / "horse_gallop.usdc"
    if not path.exists():
        pytest.skip(f"shared data not found at {DATA}")
    anim = load_animation(path)
    result = decompose(anim, bones=100, iterations=1)
    used = np.unique(result.skinning.indices[result.skinning.weights > 0])
    assert result.skinning.bone_count == 100
    assert used.size >= 95
    assert np.isfinite(result.report.e_rms)
