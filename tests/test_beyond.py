"""Beyond rigid bones, still plain UsdSkel (#17): corrective blend shapes, scaled and affine bones."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from pxr import Usd, UsdSkel

import warpskin
from warpskin import cli, synthetic

from warpskin.errors import InputError
from warpskin.io import bake_points, validation_errors, write_animation
from warpskin.metrics import reconstruction_error
from warpskin.model import Correctives, Decomposition, Skinning
from warpskin.ssdr.bonemodels import principal_axes
from warpskin.ssdr.correctives import fit_correctives, fit_pose_space, pose_features

FAST = ["--bones", "4", "--iterations", "6", "--quiet"]


@pytest.fixture(scope="module")
def tube():
    return synthetic.tube(seed=0)


def known_shapes(anim, skinning, skeleton, local: bool = True):
    """The tube deformed by its own rig plus two known rest-space shapes (one local) whose
    weights follow the first bone's bend: (animation, true rig, true shapes)."""
    n, t = anim.vertex_count, anim.frame_count
    rng = np.random.default_rng(1)
    offsets = np.zeros((2, n, 3))
    offsets[0] = 0.05 * np.sin(anim.rest[:, [1, 2, 0]])  # a global bulge
    near = anim.rest[:, 0] < 8.0 if local else np.ones(n, bool)
    offsets[1, near] = 0.3 * rng.standard_normal((int(near.sum()), 3))  # local to the first bone
    feature = pose_features(skinning.transforms, 0)[:, 9 + 1]  # bone 1's rotation relative to bone 0
    weights = np.stack([np.sin(np.linspace(0, 2 * np.pi, t)), feature / np.abs(feature).max()], axis=1)
    shapes = Correctives(offsets, weights, ["a", "b"])
    frames = shapes.skin(skinning).astype(np.float32)
    return replace(anim, frames=frames), Decomposition(replace(anim, frames=frames), skinning, skeleton), shapes


def test_known_shapes_are_recovered_exactly_and_play_in_usdskel(tube, tmp_path):
    anim, skinning, skeleton = tube
    deformed, rig, truth = known_shapes(anim, skinning, skeleton)
    plain = reconstruction_error(deformed.frames, skinning.skin(), anim.bbox_diagonal()).e_rms
    assert plain > 1.0  # the shapes matter
    result = fit_correctives(replace(rig, report=warpskin.Report(
        e_rms=plain, max_error=0.0, frame_e_rms=[], vertices=anim.vertex_count, frames=anim.frame_count,
        bones=skinning.bone_count, max_influences=skinning.max_influences, iterations=0, device="cpu",
        seconds=0.0)), 2)  # fmt: skip
    report = result.report
    assert report.correctives == 2 and abs(report.e_rms_lbs - plain) < 1e-6 * plain
    assert report.e_rms < 1e-3  # rank 2 spans both shapes: float32 round-off is left
    # The span is the true one (the basis itself is only defined up to mixing).
    fitted = result.correctives.deltas().reshape(anim.frame_count, -1)
    np.testing.assert_allclose(fitted, truth.deltas().reshape(anim.frame_count, -1), atol=1e-4)
    path = warpskin.write_usd(result, tmp_path / "shapes.usda")
    assert validation_errors(path) == []
    stage = Usd.Stage.Open(str(path))
    mesh = next(p for p in stage.Traverse() if p.HasAPI(UsdSkel.BindingAPI) and p.GetTypeName() == "Mesh")
    binding = UsdSkel.BindingAPI(mesh)
    assert list(binding.GetBlendShapesAttr().Get()) == result.correctives.names
    targets = binding.GetBlendShapeTargetsRel().GetTargets()
    assert len(targets) == 2 and all(stage.GetPrimAtPath(t).IsA(UsdSkel.BlendShape) for t in targets)
    animation = next(UsdSkel.Animation(p) for p in stage.Traverse() if p.IsA(UsdSkel.Animation))
    assert list(animation.GetBlendShapesAttr().Get()) == result.correctives.names
    assert len(animation.GetBlendShapeWeightsAttr().GetTimeSamples()) == anim.frame_count
    codes, points = bake_points(path)
    np.testing.assert_allclose(points, result.correctives.skin(skinning), atol=1e-4 * anim.bbox_diagonal())
    assert reconstruction_error(deformed.frames, points, anim.bbox_diagonal()).e_rms < 1e-3


def test_a_local_shape_is_written_with_point_indices(tube, tmp_path):
    anim, skinning, skeleton = tube
    n = anim.vertex_count
    offsets = np.zeros((1, n, 3))
    offsets[0, :20] = 0.5
    shapes = Correctives(offsets, np.linspace(0, 1, anim.frame_count)[:, None], ["local"])
    result = Decomposition(anim, skinning, skeleton, correctives=shapes)
    path = warpskin.write_usd(result, tmp_path / "local.usda")
    stage = Usd.Stage.Open(str(path))
    shape = next(UsdSkel.BlendShape(p) for p in stage.Traverse() if p.IsA(UsdSkel.BlendShape))
    assert shape.GetPrim().GetName() == "local" and shape.GetPrim().GetParent().GetTypeName() == "Mesh"
    np.testing.assert_array_equal(np.asarray(shape.GetPointIndicesAttr().Get()), np.arange(20))
    assert len(shape.GetOffsetsAttr().Get()) == 20 and shapes.floats() == 60 + anim.frame_count
    codes, points = bake_points(path)
    np.testing.assert_allclose(points, shapes.skin(skinning), atol=1e-4 * anim.bbox_diagonal())


def test_every_take_gets_its_shape_weights(tube, tmp_path):
    anim, skinning, skeleton = tube
    deformed, _, _ = known_shapes(anim, skinning, skeleton)
    walk = replace(deformed, frames=deformed.frames[:15], time_codes=np.arange(15.0), name="walk")
    run = replace(deformed, frames=deformed.frames[15:], time_codes=np.arange(deformed.frame_count - 15.0),
                  name="run")  # fmt: skip
    result = fit_correctives(warpskin.decompose([walk, run], 4, iterations=8), 3)
    assert result.report.e_rms < result.report.e_rms_lbs
    path = warpskin.write_usd(result, tmp_path / "takes.usdc")
    assert validation_errors(path) == []
    reconstruction = result.correctives.skin(result.skinning)
    for clip in result.animation.clips:
        codes, points = bake_points(path, clip=clip.name)
        np.testing.assert_allclose(points, reconstruction[clip.start:clip.stop], atol=1e-4 * anim.bbox_diagonal())


def test_pose_space_weights_predict_held_out_frames(tube):
    anim, skinning, skeleton = tube
    deformed, rig, _ = known_shapes(anim, skinning, skeleton)
    fit = fit_pose_space(replace(rig, report=None), 2, ridge=1e-3, holdout=0.25, reference=0)
    assert fit.test_frames.size == 10 and fit.train_frames.size == 30
    # The shapes' weights are smooth functions of the pose here: held-out frames gain most of the correction.
    assert fit.e_rms_test_fitted < 0.05 * fit.e_rms_test_lbs
    assert fit.e_rms_test_predicted < 0.5 * fit.e_rms_test_lbs
    assert fit.predict(skinning.transforms).shape == (anim.frame_count, 2)
    assert set(fit.summary()) >= {"e_rms_test_lbs", "e_rms_test_predicted", "e_rms_test_fitted"}
    with pytest.raises(InputError, match="`holdout`"):
        fit_pose_space(rig, 2, holdout=0.0)


def scaled_tube():
    """The tube whose bones also stretch along their own long axis (x) and swell across it, per frame."""
    anim, skinning, skeleton = synthetic.tube(seed=0)
    t_count, bones = skinning.transforms.shape[:2]
    phase = np.linspace(0, 2 * np.pi, t_count)[:, None] + np.arange(bones)[None]
    stretch = np.stack([1.0 + 0.15 * np.sin(phase), 1.0 - 0.1 * np.cos(phase), 1.0 - 0.1 * np.cos(phase)], axis=-1)
    centers = skeleton.bind_transforms[:, :3, 3]
    scale = np.zeros((t_count, bones, 4, 4))
    scale[..., 3, 3] = 1.0
    scale[..., [0, 1, 2], [0, 1, 2]] = stretch
    scale[..., :3, 3] = centers - stretch * centers
    transforms = skinning.transforms @ scale
    sk = Skinning(skinning.rest, skinning.indices, skinning.weights, transforms)
    return replace(anim, frames=sk.skin().astype(np.float32))


def test_scaled_bones_fit_stretching_bones_and_write_exactly(tmp_path):
    anim = scaled_tube()
    rigid = warpskin.decompose(anim, 4, iterations=15)
    scaled = warpskin.decompose(anim, 4, iterations=15, bone_model="scaled")
    assert scaled.report.bone_model == "scaled"
    assert scaled.report.e_rms < 0.5 * rigid.report.e_rms
    bind = scaled.skeleton.bind_transforms[:, :3, :3]
    np.testing.assert_allclose(bind @ np.swapaxes(bind, 1, 2), np.broadcast_to(np.eye(3), bind.shape), atol=1e-12)
    path = warpskin.write_usd(scaled, tmp_path / "scaled.usda")
    assert validation_errors(path) == []
    stage = Usd.Stage.Open(str(path))
    animation = next(UsdSkel.Animation(p) for p in stage.Traverse() if p.IsA(UsdSkel.Animation))
    scales = np.stack([np.asarray(animation.GetScalesAttr().Get(t)) for t in anim.time_codes])
    assert np.abs(scales - 1).max() > 0.05  # the bones really scale
    codes, points = bake_points(path)
    np.testing.assert_allclose(points, scaled.skinning.skin(), atol=1e-4 * anim.bbox_diagonal())


def test_affine_bones_fit_but_cannot_be_written(tmp_path):
    anim = scaled_tube()
    scaled = warpskin.decompose(anim, 4, iterations=15, bone_model="scaled")
    affine = warpskin.decompose(anim, 4, iterations=15, bone_model="affine")
    assert affine.report.bone_model == "affine" and affine.report.e_rms < 1.05 * scaled.report.e_rms
    assert not np.allclose(np.linalg.svd(affine.skinning.transforms[..., :3, :3])[1], 1.0)
    with pytest.raises(ValueError, match="cannot be written as UsdSkel"):
        warpskin.write_usd(affine, tmp_path / "affine.usda")
    assert not (tmp_path / "affine.usda").exists()
    with pytest.raises(InputError, match="`bone_model`"):
        warpskin.decompose(anim, 4, bone_model="bendy")


def test_one_affine_bone_recovers_an_affine_motion():
    anim, _, _ = synthetic.tube(seed=0)
    rng = np.random.default_rng(0)
    linear = np.eye(3) + 0.2 * rng.standard_normal((anim.frame_count, 3, 3))
    shift = rng.standard_normal((anim.frame_count, 1, 3))
    frames = (np.einsum("tij,nj->tni", linear, anim.rest) + shift).astype(np.float32)
    result = warpskin.decompose(replace(anim, frames=frames), 1, iterations=3, bone_model="affine")
    assert result.report.e_rms < 1e-3


def test_principal_axes_are_rotations_sorted_by_spread():
    pts = np.random.default_rng(0).standard_normal((500, 3)) * [1.0, 5.0, 0.2]
    vh = np.concatenate([pts, np.ones((500, 1))], axis=1)
    pair = np.einsum("ni,nj->ij", vh, vh)[None, None]
    axes = principal_axes(pair)[0]
    assert abs(np.linalg.det(axes) - 1) < 1e-12 and abs(abs(axes[1, 0]) - 1) < 1e-2 and abs(abs(axes[2, 2]) - 1) < 1e-2


def test_the_command_writes_correctives_and_scaled_bones(tube, tmp_path, capfd):
    anim, skinning, skeleton = tube
    deformed, _, _ = known_shapes(anim, skinning, skeleton)
    src = write_animation(deformed, tmp_path / "tube.usda")
    out, report = tmp_path / "rig.usdc", tmp_path / "rig.json"
    assert cli.main(["decompose", str(src), "-o", str(out), "--correctives", "3", "--scaled-bones",
                     "--report", str(report), *FAST]) == 0  # fmt: skip
    data = json.loads(report.read_text())
    assert data["correctives"] == 3 and data["bone_model"] == "scaled" and data["e_rms"] < data["e_rms_lbs"]
    assert data["corrective_floats"] > 0
    codes, points = bake_points(out)
    baked = reconstruction_error(deformed.frames, points, anim.bbox_diagonal()).e_rms
    assert abs(baked - data["e_rms"]) < 1e-3 * data["e_rms"] + 1e-4
    capfd.readouterr()


@pytest.mark.parametrize("flags, message", [
    (["--affine-bones"], "--affine-bones cannot be written to USD"),
    (["--correctives", "-1"], "--correctives must be 0 or more"),
    (["--correctives", "999"], "--correctives must be in [1, 40]"),
    (["--scaled-bones", "--skeleton"], "--scaled-bones cannot be used with --skeleton"),
])  # fmt: skip
def test_the_command_refuses_what_usdskel_cannot_hold(tube, tmp_path, capfd, flags, message):
    anim, _, _ = tube
    src = write_animation(anim, tmp_path / "tube.usda")
    out = tmp_path / "o.usda"
    assert cli.main(["decompose", str(src), "-o", str(out), *flags, *FAST]) == 2
    assert message in capfd.readouterr().err and not out.exists()
