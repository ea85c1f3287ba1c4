"""Existing rigs (issue 15): weights for a given skeleton, motion for given weights,
locked joints plus helper bones; on arrays and through ``decompose``."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, UsdSkel

from warpskin import synthetic
from warpskin.cli import main
from warpskin.evaluate import evaluate
from warpskin.io import validation_errors, write_animation, write_usd
from warpskin.model import Decomposition, Skeleton, Skinning
from warpskin.ssdr.given import fit_rig, fit_transforms, fit_weights


@pytest.fixture(scope="module")
def creature():
    return synthetic.creature(frames=24)


@pytest.fixture(scope="module")
def files(creature, tmp_path_factory):
    anim, truth, skeleton = creature
    root = tmp_path_factory.mktemp("rigs")
    anim_path = write_animation(anim, root / "anim.usda")
    rig_path = write_usd(Decomposition(anim, truth, skeleton), root / "rig.usda")
    return anim_path, rig_path


def run(*args) -> int:
    return main(["decompose", *map(str, args), "--quiet"])


def skeleton_values(path):
    """Joint tokens, bind, rest and every time code's animation values of a file's Skeleton."""
    stage = Usd.Stage.Open(str(path))
    skel = next(UsdSkel.Skeleton(p) for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton))
    anim = UsdSkel.Animation(UsdSkel.BindingAPI(skel.GetPrim()).GetAnimationSourceRel().GetTargets() and
                             stage.GetPrimAtPath(UsdSkel.BindingAPI(skel.GetPrim()).GetAnimationSourceRel().GetTargets()[0]))  # fmt: skip
    joints = [str(t) for t in skel.GetJointsAttr().Get()]
    values = {}
    for t in anim.GetTranslationsAttr().GetTimeSamples():
        tr = np.asarray(anim.GetTranslationsAttr().Get(t))
        ro = np.asarray(anim.GetRotationsAttr().Get(t))
        sc = np.asarray(anim.GetScalesAttr().Get(t))
        order = [str(j) for j in anim.GetJointsAttr().Get()]
        values[t] = {j: (tr[i], ro[i], sc[i]) for i, j in enumerate(order)}
    bind = np.asarray(skel.GetBindTransformsAttr().Get())
    rest = np.asarray(skel.GetRestTransformsAttr().Get())
    return joints, bind, rest, values


def assert_joints_kept(rig_path, out_path, joints=None):
    r_joints, r_bind, r_rest, r_values = skeleton_values(rig_path)
    o_joints, o_bind, o_rest, o_values = skeleton_values(out_path)
    assert o_joints[: len(r_joints)] == r_joints
    np.testing.assert_array_equal(o_bind[: len(r_joints)], r_bind)
    np.testing.assert_array_equal(o_rest[: len(r_joints)], r_rest)
    assert set(o_values) == set(r_values)
    for t, per_joint in r_values.items():
        for j in joints or r_joints:
            for a, b in zip(per_joint[j], o_values[t][j]):
                np.testing.assert_array_equal(a, b)


# ------------------------------------------------------------------- arrays


def test_weights_for_given_transforms_recover_the_truth(creature):
    anim, truth, _ = creature
    skinning, report = fit_weights(anim, truth.transforms, max_influences=4, smoothness=0.0)
    assert report.e_rms < 0.05 and report.mode == "weights"
    np.testing.assert_array_equal(skinning.transforms, truth.transforms)  # kept exactly
    assert (skinning.weights >= 0).all()
    np.testing.assert_allclose(skinning.weights.sum(axis=1), 1.0, atol=1e-9)
    # Weights are unique wherever the bones move apart (a vertex on a joint may split either way).
    close = np.abs(skinning.dense_weights() - truth.dense_weights()).max(axis=1) < 0.05
    assert close.mean() > 0.95


def test_transforms_for_given_weights_recover_the_truth(creature):
    anim, truth, skeleton = creature
    solved, report = fit_transforms(anim, truth.indices, truth.weights, parents=skeleton.parents,
                                    joint_positions=skeleton.bind_transforms[:, :3, 3])  # fmt: skip
    assert report.e_rms < 0.05 and report.mode == "transforms"
    diag = anim.bbox_diagonal()
    moved = (solved - truth.transforms)[..., :3, :] @ np.append(anim.rest.mean(axis=0), 1.0)
    assert np.abs(moved).max() < 1e-3 * diag


def test_locked_bones_stay_and_free_ones_are_found(creature):
    anim, truth, _ = creature
    start = truth.transforms.copy()
    free = np.arange(truth.bone_count) >= 8
    start[:, free] = np.eye(4)  # the free bones start from nothing
    solved, report = fit_transforms(anim, truth.indices, truth.weights, transforms=start, locked=~free)
    np.testing.assert_array_equal(solved[:, ~free], truth.transforms[:, ~free])
    assert report.locked_bones == int((~free).sum()) and report.e_rms < 0.1


def test_helpers_take_what_the_locked_rig_cannot(creature):
    anim, truth, _ = creature
    keep = 6  # spine, chest, neck, head, tail: the legs are missing
    alone = fit_rig(anim, truth.transforms[:, :keep])
    fit = fit_rig(anim, truth.transforms[:, :keep], add_bones=6)
    assert fit.skinning.bone_count == keep + 6
    np.testing.assert_array_equal(fit.skinning.transforms[:, :keep], truth.transforms[:, :keep])
    assert fit.report.e_rms < 0.5 * alone.report.e_rms
    assert ((fit.helper_parents >= 0) & (fit.helper_parents < keep)).all()


# ------------------------------------------------------------------- files


def test_skeleton_from_keeps_the_rig_and_solves_weights(files, tmp_path):
    anim_path, rig_path = files
    out = tmp_path / "weights.usda"
    assert run(anim_path, "-o", out, "--skeleton-from", rig_path, "--report", tmp_path / "r.json") == 0
    assert validation_errors(out) == []
    assert_joints_kept(rig_path, out)
    ev = evaluate(anim_path, out)  # UsdSkel.BakeSkinning of the file written
    assert ev.e_rms < 0.05
    w = ev.rig.skinning.weights
    assert (w >= 0).all() and np.allclose(w.sum(axis=1), 1.0, atol=1e-6)


def test_weights_from_keeps_the_weights_and_solves_motion(files, creature, tmp_path):
    anim_path, rig_path = files
    out = tmp_path / "motion.usda"
    assert run(anim_path, "-o", out, "--weights-from", rig_path) == 0
    assert validation_errors(out) == []
    ev = evaluate(anim_path, out)
    assert ev.e_rms < 0.05
    rig_stage, out_stage = Usd.Stage.Open(str(rig_path)), Usd.Stage.Open(str(out))
    rig_mesh, out_mesh = rig_stage.GetPrimAtPath("/creature/mesh"), out_stage.GetPrimAtPath("/creature/mesh")
    for name in ("primvars:skel:jointIndices", "primvars:skel:jointWeights", "points"):
        assert out_mesh.GetAttribute(name).Get() == rig_mesh.GetAttribute(name).Get()
    joints, bind, rest, values = skeleton_values(out)
    r_joints, r_bind, r_rest, _ = skeleton_values(rig_path)
    assert joints == r_joints  # the same hierarchy, joint-local motion
    np.testing.assert_array_equal(bind, r_bind)
    # Joint constraints: a child's joint-local translation (its bone) hardly changes.
    _, _, skeleton = creature
    child = [j for j in range(len(joints)) if skeleton.parents[j] >= 0]
    tr = np.stack([[values[t][joints[j]][0] for j in child] for t in sorted(values)])
    assert np.abs(tr - tr[0]).max() < 0.02 * creature[0].bbox_diagonal()


def test_add_bones_writes_helpers_under_rig_joints(files, tmp_path):
    anim_path, rig_path = files
    base = tmp_path / "base.usda"
    out = tmp_path / "helpers.usda"
    # A rig without its legs' motion: lock only the body, add helpers.
    small = tmp_path / "small_rig.usda"
    anim, truth, skeleton = synthetic.creature(frames=24)
    keep = 6
    sk = Skinning(truth.rest, np.zeros((truth.vertex_count, 1), np.int32), np.ones((truth.vertex_count, 1)),
                  truth.transforms[:, :keep])  # fmt: skip
    write_usd(Decomposition(anim, sk, Skeleton(skeleton.joint_names[:keep], skeleton.parents[:keep],
                                               skeleton.bind_transforms[:keep])), small)  # fmt: skip
    assert run(anim_path, "-o", base, "--skeleton-from", small) == 0
    assert run(anim_path, "-o", out, "--skeleton-from", small, "--add-bones", 6) == 0
    assert validation_errors(out) == []
    assert_joints_kept(small, out)
    joints, *_ = skeleton_values(out)
    helpers = joints[keep:]
    assert len(helpers) == 6 and all(j.rsplit("/", 1)[-1] == f"helper_{h:02d}" for h, j in enumerate(helpers))
    assert all(j.rsplit("/", 1)[0] in joints[:keep] for j in helpers)
    assert evaluate(anim_path, out).e_rms < 0.8 * evaluate(anim_path, base).e_rms


def test_lock_joints_fixes_only_the_matching_ones(files, tmp_path):
    anim_path, rig_path = files
    out = tmp_path / "locked.usda"
    assert run(anim_path, "-o", out, "--skeleton-from", rig_path, "--lock-joints", "spine", "chest") == 0
    joints, *_ = skeleton_values(rig_path)
    assert_joints_kept(rig_path, out, joints=[j for j in joints if j.rsplit("/", 1)[-1] in ("spine", "chest")])
    assert evaluate(anim_path, out).e_rms < 0.2


@pytest.mark.parametrize("where", ["moved", "units"])
def test_spaces_of_rig_and_mesh_are_reconciled(creature, tmp_path, where):
    anim, truth, skeleton = creature
    rig_path = write_usd(Decomposition(anim, truth, skeleton), tmp_path / "rig.usda")
    if where == "moved":  # the rig's SkelRoot is placed in the world; ANIM is there too
        x = np.eye(4)
        x[:3, :3] = Gf.Matrix3d(Gf.Rotation(Gf.Vec3d(0, 1, 0), 30.0)).GetTranspose()
        x[:3, 3] = (10.0, -5.0, 3.0)
        stage = Usd.Stage.Open(str(rig_path))
        UsdGeom.Xformable(stage.GetDefaultPrim()).AddTransformOp().Set(Gf.Matrix4d(x.T.tolist()))
        stage.Save()
        moved = replace(anim, rest=anim.rest @ x[:3, :3].T + x[:3, 3],
                        frames=(anim.frames @ x[:3, :3].T + x[:3, 3]).astype(np.float32))  # fmt: skip
    else:  # ANIM in metres, the rig in centimetres
        moved = replace(anim, rest=anim.rest * 0.01, frames=(anim.frames * 0.01).astype(np.float32),
                        meters_per_unit=1.0)  # fmt: skip
    anim_path = write_animation(replace(moved, source=""), tmp_path / "anim.usda")
    out = tmp_path / "out.usda"
    assert run(anim_path, "-o", out, "--skeleton-from", rig_path) == 0
    assert_joints_kept(rig_path, out)
    assert evaluate(anim_path, out).e_rms < 0.05
    out2 = tmp_path / "out2.usda"
    assert run(anim_path, "-o", out2, "--weights-from", rig_path) == 0
    assert evaluate(anim_path, out2).e_rms < 0.05


# ------------------------------------------------------------------- errors


def test_bad_rigs_give_one_line_and_write_nothing(files, creature, tmp_path, capsys):
    anim_path, rig_path = files
    anim, truth, skeleton = creature
    out = tmp_path / "out.usda"
    short = write_usd(Decomposition(replace(anim, frames=anim.frames[:10], time_codes=anim.time_codes[:10]),
                                    replace(truth, transforms=truth.transforms[:10]), skeleton),
                      tmp_path / "short.usda")  # fmt: skip
    tube_anim, tube_truth, tube_skel = synthetic.tube(frames=24)
    other = write_usd(Decomposition(tube_anim, tube_truth, tube_skel), tmp_path / "tube_rig.usda")
    cases = [
        (["--skeleton-from", anim_path], "--skeleton-from has no Skeleton"),
        (["--skeleton-from", short], "--skeleton-from: the SkelAnimation covers time codes"),
        (["--weights-from", other], "--weights-from has"),
        (["--skeleton-from", rig_path, "--lock-joints", "nope*"], "--lock-joints pattern 'nope*' matches no joint"),
        (["--weights-from", rig_path, "--add-bones", "2"], "--add-bones needs --skeleton-from"),
        (["--skeleton-from", rig_path, "--weights-from", rig_path], "cannot be used together"),
        (["--skeleton-from", rig_path, "--bones", "5"], "--bones cannot be used with --skeleton-from"),
    ]
    for extra, message in cases:
        capsys.readouterr()
        assert run(anim_path, "-o", out, *extra) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and message in err, err
        assert not out.exists()
