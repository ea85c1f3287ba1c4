"""Production assets with takes, corrective shapes and given rigs (issue 14, item 1), and bad input.

The stages are built here (``warpskin.synthetic.production``); OpenUSD's own
skinning (``bake_points``, after selecting a take on the stage) and its
validators judge every output, against the input's world-space points.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdSkel, Vt

from warpskin import cli, synthetic
from warpskin.errors import InputError
from warpskin.io import bake_points, load_animation, validation_errors
from warpskin.io.clips import clip_names, select_clip
from warpskin.io.production_extras import CLIP_OP_SUFFIX
from warpskin.pipeline import DecomposeJob, decompose_file
from warpskin.synthetic.production import production_stage

BODY, CLOTHES, CRATE = "/World/Char/Geo/body", "/World/Char/Geo/clothes", "/World/Char/Geo/Props/crate"
ROOT, CHAR = "/World/Char/Geo", "/World/Char"
OPTIONS = dict(bones=10, iterations=8)


@pytest.fixture(scope="module")
def creature():
    anim, _, _ = synthetic.creature(frames=10)
    return anim


@pytest.fixture(scope="module")
def takes(creature, tmp_path_factory):
    """Two takes of one asset (frames 0-4 and 5-9, each from time 0) with different root motion."""
    folder = tmp_path_factory.mktemp("takes")
    walk = replace(creature, frames=creature.frames[:5], time_codes=np.arange(5.0))
    run = replace(creature, frames=creature.frames[5:], time_codes=np.arange(5.0))
    return (production_stage(walk, folder / "walk.usda", root_motion=0.5),
            production_stage(run, folder / "run.usda", root_motion=1.5))  # fmt: skip


@pytest.fixture(scope="module")
def shot(creature, tmp_path_factory):
    return production_stage(creature, tmp_path_factory.mktemp("shot") / "shot.usda")


def world_points(source: Path, mesh: str) -> tuple[np.ndarray, np.ndarray, float]:
    """(time codes, world points [T, N, 3], rest diagonal) of a mesh of IN, deforming or rigid."""
    stage = Usd.Stage.Open(str(source))
    prim = stage.GetPrimAtPath(mesh)
    points = UsdGeom.Mesh(prim).GetPointsAttr()
    if points.GetNumTimeSamples():
        anim = load_animation(source, mesh=mesh)
        return anim.time_codes, anim.frames.astype(np.float64), anim.bbox_diagonal()
    times = np.array(UsdGeom.Xformable(prim.GetParent()).GetTimeSamples())
    local = np.asarray(points.Get(), np.float64)
    cache, frames = UsdGeom.XformCache(), []
    for t in times:
        cache.SetTime(Usd.TimeCode(float(t)))
        m = np.array(cache.GetLocalToWorldTransform(prim))
        frames.append(local @ m[:3, :3] + m[3, :3])
    frames = np.stack(frames)
    return times, frames, float(np.linalg.norm(np.ptp(frames[0], axis=0)))


def baked_e_rms(source: Path, out: Path, mesh: str, take: str | None = None, folder: Path | None = None) -> float:
    """E_RMS of OpenUSD's skinning of OUT (take ``take`` selected) against IN's world points of ``mesh``."""
    played = out
    if take is not None:
        stage = Usd.Stage.Open(str(out))
        select_clip(stage, take)
        played = (folder or out.parent) / f"played_{take}_{out.stem}.usda"
        stage.Export(str(played))  # the composed view, the take selected
    times, reference, diagonal = world_points(source, mesh)
    _, points = bake_points(played, times, mesh=mesh)
    return 1000.0 * np.sqrt(((points - reference) ** 2).mean()) / diagonal


def combined(values: dict[str, float], source: Path) -> float:
    """The meshes' baked E_RMS combined by vertex count (what one report figure summarises)."""
    counts = {m: load_animation(source, mesh=m).vertex_count for m in values}
    total = sum(counts.values())
    return float(np.sqrt(sum(counts[m] * values[m] ** 2 for m in values) / total))


# ------------------------------------------------------------------- takes


@pytest.fixture(scope="module")
def takes_out(takes, tmp_path_factory):
    folder = tmp_path_factory.mktemp("takes_out")
    out = folder / "rig.usda"
    report = decompose_file(DecomposeJob(tuple(str(t) for t in takes), str(out), **OPTIONS))
    return out, report


def test_takes_keep_the_asset_and_play_each_take_with_its_own_root_motion(takes, takes_out, tmp_path):
    out, report = takes_out
    assert report.clips == ["walk", "run"] and report.meshes == [BODY, CLOTHES] and report.rigid_meshes == [CRATE]
    stage = Usd.Stage.Open(str(out))
    assert clip_names(stage) == ["walk", "run"]
    assert stage.GetPrimAtPath(ROOT).IsA(UsdSkel.Root)
    assert [c.GetName() for c in stage.GetPrimAtPath(ROOT + "/Skeleton").GetChildren()] == ["walk", "run"]
    # The takes move Char differently (root motion): its transform is the take's, chosen with it.
    char = stage.GetPrimAtPath(CHAR)
    assert char.GetVariantSets().HasVariantSet("clip")
    assert list(UsdGeom.Xformable(char).GetXformOpOrderAttr().Get()) == [f"xformOp:transform:{CLIP_OP_SUFFIX}"]
    assert validation_errors(out) == []
    for take, source in zip(("walk", "run"), takes):
        errors = {m: baked_e_rms(source, out, m, take, tmp_path) for m in (BODY, CLOTHES)}
        assert max(errors.values()) < 3 * report.e_rms
        assert baked_e_rms(source, out, CRATE, take, tmp_path) < 1e-2  # one joint plays it exactly
        # Each take on its own, within the report's figure over both (about the same size here).
        assert combined(errors, source) < 1.25 * report.e_rms, (take, errors, report.e_rms)
    both = [combined({m: baked_e_rms(s, out, m, t, tmp_path) for m in (BODY, CLOTHES)}, s)
            for t, s in zip(("walk", "run"), takes)]  # fmt: skip
    assert np.sqrt(np.mean(np.square(both))) == pytest.approx(report.e_rms, rel=0.05)


def test_takes_as_a_layer_play_the_same_and_leave_the_inputs_alone(takes, takes_out, tmp_path):
    out_full, full = takes_out
    before = [t.read_bytes() for t in takes]
    out = takes[0].parent / "takes_layer.usda"
    report = decompose_file(DecomposeJob(tuple(str(t) for t in takes), str(out), layer=True, **OPTIONS))
    assert [t.read_bytes() for t in takes] == before
    assert report.e_rms == pytest.approx(full.e_rms, rel=1e-9)
    layer = Sdf.Layer.OpenAsAnonymous(str(out))
    assert list(layer.subLayerPaths) == ["./walk.usda"]
    assert layer.GetPrimAtPath(CHAR).specifier == Sdf.SpecifierOver
    assert validation_errors(out) == []
    for take, source in zip(("walk", "run"), takes):
        for mesh in (BODY, CLOTHES, CRATE):
            a = baked_e_rms(source, out, mesh, take, tmp_path)
            assert a == pytest.approx(baked_e_rms(source, out_full, mesh, take, tmp_path), rel=1e-4, abs=1e-4)


def test_takes_from_different_assets_cannot_be_one_layer(creature, takes, tmp_path, capfd):
    other = tmp_path / "other.usda"
    stage = Usd.Stage.CreateNew(str(other))
    mesh = UsdGeom.Mesh.Define(stage, "/Other/body")
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(creature.face_counts))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(creature.face_indices))
    for t, frame in zip(range(5), creature.frames):
        mesh.CreatePointsAttr().Set(Vt.Vec3fArray.FromNumpy(frame), float(t))
    stage.GetRootLayer().Save()
    out = tmp_path / "layer.usda"
    rc = cli.main(["decompose", str(takes[0]), str(other), "-o", str(out), "--layer", "--bones", "4"])
    err = capfd.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "different prim paths" in err[0]
    assert not out.exists()


# ------------------------------------------------------------- correctives


@pytest.mark.parametrize("layer", [False, True])
def test_corrective_shapes_go_on_every_mesh_in_its_own_space(shot, tmp_path, layer):
    out = (shot.parent if layer else tmp_path) / f"correctives_{layer}.usda"
    report = decompose_file(DecomposeJob(str(shot), str(out), correctives=3, layer=layer, **OPTIONS))
    assert report.correctives == 3 and report.e_rms < report.e_rms_lbs
    stage = Usd.Stage.Open(str(out))
    for mesh in (BODY, CLOTHES):
        binding = UsdSkel.BindingAPI(stage.GetPrimAtPath(mesh))
        targets = binding.GetBlendShapeTargetsRel().GetTargets()
        assert list(binding.GetBlendShapesAttr().Get()) == ["corrective_00", "corrective_01", "corrective_02"]
        assert all(stage.GetPrimAtPath(t).IsA(UsdSkel.BlendShape) and t.GetParentPath() == Sdf.Path(mesh)
                   for t in targets)  # fmt: skip
    assert not UsdSkel.BindingAPI(stage.GetPrimAtPath(CRATE)).GetBlendShapesAttr().HasAuthoredValue()
    assert validation_errors(out) == []
    errors = {m: baked_e_rms(shot, out, m) for m in (BODY, CLOTHES)}
    # UsdSkel plays the corrected model: the meshes' figure is the report's, not the plain LBS one.
    assert combined(errors, shot) == pytest.approx(report.e_rms, rel=0.05)
    assert baked_e_rms(shot, out, CRATE) < 1e-2


def test_takes_with_correctives_weight_the_shapes_per_take(takes, tmp_path):
    out = tmp_path / "both.usda"
    report = decompose_file(DecomposeJob(tuple(str(t) for t in takes), str(out), correctives=2, **OPTIONS))
    stage = Usd.Stage.Open(str(out))
    for take in ("walk", "run"):
        animation = UsdSkel.Animation(stage.GetPrimAtPath(f"{ROOT}/Skeleton/{take}"))
        assert list(animation.GetBlendShapesAttr().Get()) == ["corrective_00", "corrective_01"]
        assert animation.GetBlendShapeWeightsAttr().GetTimeSamples() == [0.0, 1.0, 2.0, 3.0, 4.0]
    both = [combined({m: baked_e_rms(s, out, m, t, tmp_path) for m in (BODY, CLOTHES)}, s)
            for t, s in zip(("walk", "run"), takes)]  # fmt: skip
    assert np.sqrt(np.mean(np.square(both))) == pytest.approx(report.e_rms, rel=0.05)
    assert report.e_rms < report.e_rms_lbs


# -------------------------------------------------------------- given rigs


@pytest.fixture(scope="module")
def skeleton_rig(shot, tmp_path_factory):
    out = tmp_path_factory.mktemp("rig") / "skeleton.usda"
    decompose_file(DecomposeJob(str(shot), str(out), skeleton=True, bones=8, iterations=6, mesh=(BODY, CLOTHES)))
    return out


@pytest.mark.parametrize("layer", [False, True])
def test_skeleton_from_writes_the_production_asset_with_the_rig_joints(shot, skeleton_rig, tmp_path, layer):
    out = (shot.parent if layer else tmp_path) / f"given_{layer}.usda"
    report = decompose_file(DecomposeJob(str(shot), str(out), skeleton_from=str(skeleton_rig), iterations=6,
                                         layer=layer))  # fmt: skip
    assert report.joints_unchanged and report.meshes == [BODY, CLOTHES] and report.rigid_meshes == [CRATE]
    stage, rig = Usd.Stage.Open(str(out)), Usd.Stage.Open(str(skeleton_rig))
    assert stage.GetPrimAtPath(ROOT).IsA(UsdSkel.Root)
    ours, theirs = (UsdSkel.Skeleton(s.GetPrimAtPath(ROOT + "/Skeleton")) for s in (stage, rig))
    # RIG's joints as authored, then the rigid crate's own joint.
    joints, rig_joints = list(ours.GetJointsAttr().Get()), list(theirs.GetJointsAttr().Get())
    assert joints == rig_joints + ["rigid_crate"]
    assert list(ours.GetBindTransformsAttr().Get())[:-1] == list(theirs.GetBindTransformsAttr().Get())
    # The joints' motion is the rig's own, value for value.
    a, b = (UsdSkel.Animation(s.GetPrimAtPath(ROOT + "/Skeleton/Animation")) for s in (stage, rig))
    for t in (0.0, 4.0, 9.0):
        assert list(a.GetRotationsAttr().Get(t))[:-1] == list(b.GetRotationsAttr().Get(t))
        assert list(a.GetTranslationsAttr().Get(t))[:-1] == list(b.GetTranslationsAttr().Get(t))
    assert UsdGeom.Mesh(stage.GetPrimAtPath(BODY)).GetSubdivisionSchemeAttr().Get() == "catmullClark"
    assert validation_errors(out) == []
    errors = {m: baked_e_rms(shot, out, m) for m in (BODY, CLOTHES)}
    assert combined(errors, shot) == pytest.approx(report.e_rms, rel=0.05)
    assert baked_e_rms(shot, out, CRATE) < 1e-2


def test_skeleton_from_with_helpers_in_the_production_layout(shot, skeleton_rig, tmp_path):
    out = tmp_path / "helpers.usda"
    plain = decompose_file(DecomposeJob(str(shot), str(tmp_path / "p.usda"), skeleton_from=str(skeleton_rig),
                                        iterations=6))  # fmt: skip
    report = decompose_file(DecomposeJob(str(shot), str(out), skeleton_from=str(skeleton_rig), add_bones=3,
                                         iterations=6))  # fmt: skip
    assert report.e_rms < plain.e_rms
    stage = Usd.Stage.Open(str(out))
    joints = list(UsdSkel.Skeleton(stage.GetPrimAtPath(ROOT + "/Skeleton")).GetJointsAttr().Get())
    assert sum("helper_" in j for j in joints) == 3 and joints[-1] == "rigid_crate"
    assert validation_errors(out) == []
    errors = {m: baked_e_rms(shot, out, m) for m in (BODY, CLOTHES)}
    assert combined(errors, shot) == pytest.approx(report.e_rms, rel=0.05)


def test_weights_from_keeps_the_rig_weights_verbatim_in_the_asset(shot, tmp_path):
    rig = tmp_path / "body_rig.usda"
    decompose_file(DecomposeJob(str(shot), str(rig), mesh=BODY, **OPTIONS))
    out = tmp_path / "weights.usda"
    report = decompose_file(DecomposeJob(str(shot), str(out), mesh=BODY, weights_from=str(rig), iterations=6))
    a, b = Usd.Stage.Open(str(rig)), Usd.Stage.Open(str(out))
    for name in ("primvars:skel:jointWeights", "primvars:skel:jointIndices"):
        assert a.GetPrimAtPath(BODY).GetAttribute(name).Get() == b.GetPrimAtPath(BODY).GetAttribute(name).Get()
    assert b.GetPrimAtPath(BODY + "/front") and validation_errors(out) == []
    assert baked_e_rms(shot, out, BODY) <= report.e_rms * 1.01 + 1e-3


# --------------------------------------------------------------- bad input


def _varying(creature, path: Path, what: str) -> Path:
    production_stage(creature, path, clothes=False, rigid_prop=False)
    stage = Usd.Stage.Open(str(path))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(BODY))
    if what == "topology":
        indices = np.asarray(creature.face_indices)
        mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(indices), 0.0)
        mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(np.roll(indices, 1)), 3.0)
    else:
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(creature.frames[3][:-5]), 3.0)
    stage.GetRootLayer().Save()
    return path


@pytest.mark.parametrize("what, message", [("topology", "topology (faceVertexIndices) changes at time code 3"),
                                           ("points", "point count changes at time code 3")])  # fmt: skip
@pytest.mark.parametrize("layer", [False, True])
def test_changing_topology_is_one_error_line_and_nothing_written(creature, tmp_path, capfd, what, message, layer):
    source = _varying(creature, tmp_path / "in.usda", what)
    before = source.read_bytes()
    out = tmp_path / "out.usda"
    rc = cli.main(["decompose", str(source), "-o", str(out), "--bones", "4", *(["--layer"] if layer else [])])
    err = capfd.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and message in err[0] and BODY in err[0], err
    assert not out.exists() and source.read_bytes() == before


# ------------------------------------------- rigid meshes on their own skeleton


@pytest.mark.parametrize("layer", [False, True])
def test_rigid_skeletons_bind_the_crate_under_its_moving_parent(shot, tmp_path, layer):
    out = (shot.parent if layer else tmp_path) / f"rigid_{layer}.usda"
    report = decompose_file(DecomposeJob(str(shot), str(out), rigid_skeletons=True, layer=layer, **OPTIONS))
    assert report.rigid_meshes == [CRATE]
    stage = Usd.Stage.Open(str(out))
    shared = UsdSkel.Skeleton(stage.GetPrimAtPath(ROOT + "/Skeleton"))
    assert not any("rigid" in j for j in shared.GetJointsAttr().Get())
    binding = UsdSkel.BindingAPI(stage.GetPrimAtPath(CRATE))
    own = binding.GetSkeletonRel().GetTargets()
    assert own == [Sdf.Path("/World/Char/Geo/Props/Skeleton")]
    assert list(UsdSkel.Skeleton(stage.GetPrimAtPath(own[0])).GetJointsAttr().Get()) == ["rigid_crate"]
    # The Props motion stays in Props (kept as authored); the crate's joint does not move.
    animation = UsdSkel.Animation(stage.GetPrimAtPath(own[0].AppendChild("Animation")))
    for t in (0.0, 5.0):
        np.testing.assert_allclose(np.asarray(animation.GetRotationsAttr().Get(t))[0], [0, 0, 0, 1], atol=1e-6)
    assert validation_errors(out) == []
    assert baked_e_rms(shot, out, CRATE) < 1e-2
    default = decompose_file(DecomposeJob(str(shot), str(tmp_path / "default.usda"), **OPTIONS))
    assert report.e_rms == pytest.approx(default.e_rms, rel=1e-9)  # the solved meshes are unchanged
    for mesh in (BODY, CLOTHES):
        assert baked_e_rms(shot, out, mesh) == pytest.approx(baked_e_rms(shot, tmp_path / "default.usda", mesh),
                                                              rel=1e-5)  # fmt: skip


def test_rigid_skeletons_refuse_several_takes(takes, tmp_path):
    with pytest.raises(InputError, match="`rigid_skeletons` cannot be used with several takes"):
        DecomposeJob(tuple(str(t) for t in takes), str(tmp_path / "o.usda"), rigid_skeletons=True).resolved()


@pytest.mark.parametrize("layer", [False, True])
def test_an_instanced_animated_mesh_found_by_default_is_one_error_line(creature, tmp_path, capfd, layer):
    path = tmp_path / "in.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.Xform.Define(stage, "/World")
    mesh = UsdGeom.Mesh.Define(stage, "/Proto/body")
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(creature.face_counts))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(creature.face_indices))
    for t, frame in zip(creature.time_codes, creature.frames):
        mesh.CreatePointsAttr().Set(Vt.Vec3fArray.FromNumpy(frame), float(t))
    stage.GetPrimAtPath("/Proto").SetSpecifier(Sdf.SpecifierClass)  # only the instance is on the stage
    instance = stage.DefinePrim("/World/Inst")
    instance.GetReferences().AddInternalReference("/Proto")
    instance.SetInstanceable(True)
    stage.GetRootLayer().Save()
    out = tmp_path / "o.usda"
    rc = cli.main(["decompose", str(path), "-o", str(out), "--bones", "4", *(["--layer"] if layer else [])])
    err = capfd.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "instanced mesh" in err[0] and "/World/Inst" in err[0], err
    assert not out.exists()


def test_weights_from_a_result_on_the_same_asset_reads_every_mesh_by_its_path(shot, tmp_path):
    rig = tmp_path / "all_rig.usda"
    decompose_file(DecomposeJob(str(shot), str(rig), mesh=(BODY, CLOTHES), **OPTIONS))
    out = tmp_path / "all_weights.usda"
    report = decompose_file(DecomposeJob(str(shot), str(out), mesh=(BODY, CLOTHES), weights_from=str(rig),
                                         iterations=6))  # fmt: skip
    a, b = Usd.Stage.Open(str(rig)), Usd.Stage.Open(str(out))
    for mesh in (BODY, CLOTHES):
        for name in ("primvars:skel:jointWeights", "primvars:skel:jointIndices"):
            assert a.GetPrimAtPath(mesh).GetAttribute(name).Get() == b.GetPrimAtPath(mesh).GetAttribute(name).Get()
    assert validation_errors(out) == []
    errors = {m: baked_e_rms(shot, out, m) for m in (BODY, CLOTHES)}
    assert combined(errors, shot) == pytest.approx(report.e_rms, rel=0.05)
