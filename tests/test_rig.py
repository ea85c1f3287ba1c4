"""Skeleton extraction: known hierarchies recovered, redundant bones pruned, the rig plays in UsdSkel."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdSkel

from warpskin import synthetic
from warpskin.io import write_usd
from warpskin.ssdr.kernels_smoothness import rigidness_weights
from warpskin.device import init_warp
from warpskin.problem import upload
from warpskin.skeleton import bone_length_change, extract_skeleton, joint_solve, spanning_tree, tree_order


def dominant(skinning) -> np.ndarray:
    rows = np.arange(skinning.vertex_count)
    return skinning.indices[rows, np.argmax(skinning.weights, axis=1)]


def matched_tree(result, truth, skeleton):
    """Found joints -> true bones by vertex majority; the undirected edges; per-edge child joint errors."""
    found, true = dominant(result.skinning), dominant(truth)
    to_true = np.array([np.bincount(true[found == j], minlength=skeleton.joint_count).argmax()
                        for j in range(result.skeleton.joint_count)])
    edges, errors = set(), []
    found_pos = result.skeleton.bind_transforms[:, :3, 3]
    true_pos = skeleton.bind_transforms[:, :3, 3]
    for j, p in enumerate(result.skeleton.parents):
        if p < 0:
            continue
        a, b = int(to_true[j]), int(to_true[p])
        edges.add(frozenset((a, b)))
        child = a if skeleton.parents[a] == b else b
        errors.append(np.linalg.norm(found_pos[j] - true_pos[child]))
    truth_edges = {frozenset((j, int(p))) for j, p in enumerate(skeleton.parents) if p >= 0}
    return to_true, edges, truth_edges, np.array(errors)


def test_chain_recovered_and_redundant_bones_pruned(device):
    # A rigid 4-segment chain, started from twice the bones: the halves move as one.
    anim, truth, skeleton = synthetic.tube(segments=4, frames=40, max_influences=1)
    result = extract_skeleton(anim, bones=8, iterations=40, smoothness=0.0, device=str(device))
    assert result.report.joints == 4
    to_true, edges, truth_edges, errors = matched_tree(result, truth, skeleton)
    assert sorted(to_true) == [0, 1, 2, 3]
    assert edges == truth_edges
    diag = anim.bbox_diagonal()
    assert errors.max() < 0.02 * diag
    assert result.report.e_rms < 0.1
    assert result.report.bone_length_change < 0.005


def test_tree_recovered_from_an_over_complete_start():
    # 14 bones in a tree (spine, neck, head, four two-segment legs, a tail), from 20.
    anim, truth, skeleton = synthetic.creature(frames=40)
    result = extract_skeleton(anim, bones=20, iterations=40, smoothness=0.0)
    assert result.report.joints == skeleton.joint_count
    to_true, edges, truth_edges, errors = matched_tree(result, truth, skeleton)
    assert sorted(to_true) == list(range(skeleton.joint_count))
    assert edges == truth_edges
    assert errors.max() < 0.02 * anim.bbox_diagonal()
    assert result.report.e_rms < 0.1


def test_rig_contract_and_usd_round_trip(tmp_path, device):
    anim, truth, skeleton = synthetic.tube(segments=3, frames=24, max_influences=2)
    result = extract_skeleton(anim, bones=6, iterations=20, device=str(device))
    sk = result.skeleton
    assert (sk.parents < np.arange(sk.joint_count)).all()  # parents first
    assert (sk.parents < 0).sum() == 1  # one root
    w = result.skinning.weights
    assert (w >= 0).all() and np.allclose(w.sum(axis=1), 1.0)
    for key in ("joints", "start_bones", "bone_length_change", "root", "e_rms", "history"):
        assert hasattr(result.report, key)
    path = write_usd(result, tmp_path / "rig.usda")
    layer = Sdf.Layer.CreateAnonymous(".usda")
    layer.TransferContent(Sdf.Layer.FindOrOpen(str(path)))
    stage = Usd.Stage.Open(layer)
    joints = list(UsdSkel.Skeleton(stage.GetPrimAtPath(f"/{anim.name}/Skeleton")).GetJointsAttr().Get())
    assert joints == sk.joint_paths() and any("/" in j for j in joints)
    assert UsdSkel.BakeSkinning(stage.Traverse())
    points = UsdGeom.Mesh(stage.GetPrimAtPath(f"/{anim.name}/mesh")).GetPointsAttr()
    expected = result.skinning.skin()
    baked = np.stack([np.asarray(points.Get(float(t))) for t in anim.time_codes])
    assert np.abs(baked - expected).max() < 1e-4 * anim.bbox_diagonal()


def test_smoothness_smooths_the_weights():
    anim, _, _ = synthetic.tube(segments=3, frames=24, max_influences=2)
    dev = init_warp("cpu")
    data = upload(anim, dev)
    offsets, adj = data.adj_offsets.numpy(), data.adj.numpy()
    rows = np.repeat(np.arange(anim.vertex_count), np.diff(offsets))

    def roughness(result) -> float:
        w = result.skinning.dense_weights()
        return float(((w[rows] - w[adj]) ** 2).sum())

    # Same bones (no pruning, no merging): only omega differs.
    fixed = dict(bones=5, iterations=15, merge_angle=0.0, merge_tolerance=0.0, prune=0.0)
    weak = extract_skeleton(anim, smoothness=0.01, **fixed)
    strong = extract_skeleton(anim, smoothness=1.0, **fixed)
    assert weak.report.joints == strong.report.joints == 5
    assert roughness(strong) < 0.9 * roughness(weak)


def test_rigidness_weights_favour_rigid_edges():
    anim, _, _ = synthetic.tube(segments=2, frames=12, max_influences=1)
    dev = init_warp("cpu")
    data = upload(anim, dev)
    a = rigidness_weights(data.frames, data.rest, data.adj_offsets, data.adj, 2.0, 1e-3).numpy()
    offsets = data.adj_offsets.numpy()
    np.testing.assert_allclose(np.add.reduceat(a, offsets[:-1])[np.diff(offsets) > 0], 2.0, rtol=1e-9)
    # Edges that keep their length (inside a segment) outweigh those across the joint.
    frames, rest = data.frames.numpy().astype(np.float64), data.rest.numpy()
    rows = np.repeat(np.arange(anim.vertex_count), np.diff(offsets))
    change = np.abs(np.linalg.norm(frames[:, rows] - frames[:, data.adj.numpy()], axis=2)
                    - np.linalg.norm(rest[rows] - rest[data.adj.numpy()], axis=1)).max(axis=0)
    assert a[change < 1e-6].min() > a[change > 1e-2].max()


def test_joint_solve_finds_the_pivot():
    # Two bones rotating about a common point: the joint is that point.
    rng = np.random.default_rng(0)
    pivot = np.array([0.3, -0.2, 0.5])
    t = 20
    m = np.tile(np.eye(4), (t, 2, 1, 1))
    for f in range(t):
        for b in range(2):
            angle = rng.normal(scale=0.5, size=3)
            theta = np.linalg.norm(angle)
            k = np.array([[0, -angle[2], angle[1]], [angle[2], 0, -angle[0]], [-angle[1], angle[0], 0]]) / theta
            r = np.eye(3) + np.sin(theta) * k + (1 - np.cos(theta)) * k @ k
            m[f, b, :3, :3] = r
            m[f, b, :3, 3] = pivot - r @ pivot
    q = np.einsum("tjab,tkac->jkbc", m[:, :, :3, :], m[:, :, :3, :])
    positions, motion = joint_solve(q, np.zeros((2, 2, 3)), 1e-9)
    np.testing.assert_allclose(positions[0, 1], pivot, atol=1e-6)
    assert motion[0, 1] < 1e-9


def test_spanning_tree_and_order():
    # A path 0-1-2-3-4 (cheap edges) plus expensive shortcuts: the tree is the path, rooted at 2.
    cost = np.full((5, 5), 100.0)
    for a in range(4):
        cost[a, a + 1] = cost[a + 1, a] = 1.0
    np.fill_diagonal(cost, np.inf)
    parents, root = spanning_tree(cost, np.ones(5))
    assert root == 2
    assert sorted({frozenset((j, int(p))) for j, p in enumerate(parents) if p >= 0}, key=sorted) == sorted(
        {frozenset((a, a + 1)) for a in range(4)}, key=sorted)
    order = tree_order(parents, np.ones(5, np.int32))
    position = {int(j): i for i, j in enumerate(order)}
    assert all(position[int(p)] < position[j] for j, p in enumerate(parents) if p >= 0)


def test_bone_length_change_of_a_stretching_bone():
    from warpskin.model import Skeleton, Skinning

    bind = np.tile(np.eye(4), (2, 1, 1))
    bind[1, :3, 3] = [1.0, 0.0, 0.0]
    transforms = np.tile(np.eye(4), (3, 2, 1, 1))
    transforms[2, 1, :3, 3] = [0.5, 0.0, 0.0]  # the child's joint drifts by 0.5 in the last frame
    skinning = Skinning(np.zeros((1, 3)), np.zeros((1, 1), np.int32), np.ones((1, 1)), transforms)
    skeleton = Skeleton(["a", "b"], np.array([-1, 0], np.int32), bind)
    assert bone_length_change(skinning, skeleton, 2.0) == pytest.approx(0.25)
