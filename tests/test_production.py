"""Production USD in, production assets out (issue 14): spaces, what the mesh carries,
layers, several meshes, rigid motion, mesh-sequence UVs, real clients, bad input.

Every stage is built here, procedurally (``warpskin.synthetic.production``
around the synthetic creature); OpenUSD's own skinning (``bake_points``) and
validators judge the output.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, UsdSkel, Vt

import warpskin.io.usd_production as production_io
from warpskin import cli, synthetic
from warpskin.errors import InputError
from warpskin.io import bake_points, load_animation, validation_errors, write_animation
from warpskin.io.usd_scene import load_scene
from warpskin.pipeline import DecomposeJob, decompose_file
from warpskin.synthetic.production import production_stage, vertex_normals

BODY, CLOTHES, CRATE = "/World/Char/Geo/body", "/World/Char/Geo/clothes", "/World/Char/Geo/Props/crate"
OPTIONS = dict(bones=10, iterations=8)


@pytest.fixture(scope="module")
def creature():
    anim, _, _ = synthetic.creature(frames=10)
    return anim


@pytest.fixture(scope="module")
def plain(creature, tmp_path_factory):
    """The plain sequence (the body's local points, no transforms) decomposed: the reference E_RMS."""
    folder = tmp_path_factory.mktemp("plain")
    path = write_animation(creature, folder / "plain.usda")
    return decompose_file(DecomposeJob(str(path), str(folder / "plain_rig.usda"), **OPTIONS))


@pytest.fixture(scope="module")
def asset(creature, tmp_path_factory):
    """The full production stage (body, clothes, rigid crate) and its whole-asset output."""
    folder = tmp_path_factory.mktemp("asset")
    source = production_stage(creature, folder / "shot.usda")
    out = folder / "out" / "rig.usda"
    out.parent.mkdir()
    report = decompose_file(DecomposeJob(str(source), str(out), **OPTIONS))
    return source, out, report


def baked_e_rms(source: Path, out: Path, mesh: str) -> float:
    """E_RMS of OpenUSD's skinning of OUT against IN's world-space points of one mesh."""
    reference = load_animation(source, mesh=mesh)
    _, points = bake_points(out, reference.time_codes, mesh=mesh)
    return 1000.0 * np.sqrt(((points - reference.frames) ** 2).mean()) / reference.bbox_diagonal()


def rigid_world(stage_path: Path, mesh: str, times) -> np.ndarray:
    stage = Usd.Stage.Open(str(stage_path))
    prim = stage.GetPrimAtPath(mesh)
    local = np.asarray(UsdGeom.Mesh(prim).GetPointsAttr().Get(), np.float64)
    cache, out = UsdGeom.XformCache(), []
    for t in times:
        cache.SetTime(Usd.TimeCode(float(t)))
        m = np.array(cache.GetLocalToWorldTransform(prim))
        out.append(local @ m[:3, :3] + m[3, :3])
    return np.stack(out)


# ------------------------------------------------------------------ 1. spaces


def space_stage(anim, path: Path, case: str) -> Path:
    """The creature as /World/Char/Geo/body with the ancestors (or the mesh) carrying ``case``."""
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(anim.frame_count - 1)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    char = UsdGeom.Xform.Define(stage, "/World/Char")
    geo = UsdGeom.Xform.Define(stage, "/World/Char/Geo")
    body = UsdGeom.Mesh.Define(stage, BODY)
    times = [Usd.TimeCode(float(t)) for t in anim.time_codes]
    if case == "defaults":
        geo.AddTranslateOp().Set(Gf.Vec3d(5, 1, 0))
        geo.AddScaleOp().Set(Gf.Vec3f(2, 2, 2))
    elif case == "time samples only":
        move, grow = geo.AddTranslateOp(), geo.AddScaleOp()
        for code in times:
            move.Set(Gf.Vec3d(5, 1, 0), code)
            grow.Set(Gf.Vec3f(1.5, 1.0, 1.25), code)
    elif case == "animated ancestors":
        move, turn = char.AddTranslateOp(), char.AddRotateYOp()
        for f, code in enumerate(times):
            move.Set(Gf.Vec3d(3.0 * f, 0, 0), code)
            turn.Set(10.0 * f, code)
    elif case == "non-uniform scale":
        grow = geo.AddScaleOp()
        grow.Set(Gf.Vec3f(1, 1, 1))  # a default that is not the time samples'
        for f, code in enumerate(times):
            grow.Set(Gf.Vec3f(2.0 + 0.1 * f, 1.0, 0.5), code)
    elif case == "the mesh's own animated transform":
        move = body.AddTranslateOp()
        for f, code in enumerate(times):
            move.Set(Gf.Vec3d(0, 2.0 * f, 0), code)
    elif case == "!resetXformStack!":
        geo.AddScaleOp().Set(Gf.Vec3f(3, 3, 3))
        body.SetResetXformStack(True)
        move = body.AddTranslateOp()
        for f, code in enumerate(times):
            move.Set(Gf.Vec3d(1.0 * f, 0, 0), code)
    body.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(anim.face_counts))
    body.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(anim.face_indices))
    points = body.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(anim.rest.astype(np.float32)))
    for frame, code in zip(anim.frames, times):
        points.Set(Vt.Vec3fArray.FromNumpy(frame), code)
    stage.GetRootLayer().Save()
    return path


SPACE_CASES = ["defaults", "time samples only", "animated ancestors", "non-uniform scale",
               "the mesh's own animated transform", "!resetXformStack!"]  # fmt: skip


@pytest.mark.parametrize("case", SPACE_CASES)
def test_rest_pose_and_frames_share_one_space(creature, plain, tmp_path, case):
    source = space_stage(creature, tmp_path / "in.usda", case)
    # The world-space reader: the rest pose goes through the transform frame 0 has.
    world = load_animation(source)
    local0 = np.concatenate([creature.frames[0], np.ones((creature.vertex_count, 1))], axis=1)
    affine, *_ = np.linalg.lstsq(local0, world.frames[0].astype(np.float64), rcond=None)
    rest_h = np.concatenate([creature.rest, np.ones((creature.vertex_count, 1))], axis=1)
    np.testing.assert_allclose(world.rest, rest_h @ affine, atol=1e-4 * world.bbox_diagonal())
    report = decompose_file(DecomposeJob(str(source), str(tmp_path / "out.usda"), **OPTIONS))
    assert report.meshes == [BODY]
    assert report.e_rms <= 1.1 * plain.e_rms + 1e-3, (report.e_rms, plain.e_rms)
    assert baked_e_rms(source, tmp_path / "out.usda", BODY) <= report.e_rms * 1.01 + 1e-3
    assert validation_errors(tmp_path / "out.usda") == []


def test_the_old_default_time_rest_pose_is_gone(creature, tmp_path):
    # The case: ops only as time samples; the default-time transform is the identity.
    source = space_stage(creature, tmp_path / "in.usda", "time samples only")
    anim = load_scene(source)
    assert anim.space_path == "/World/Char/Geo"
    np.testing.assert_allclose(anim.rest, creature.rest, atol=1e-4)  # body space = the plain space
    np.testing.assert_allclose(anim.world_rest(), load_animation(source).rest, atol=1e-4)


# -------------------------------------------------------- 2. keep everything


def test_the_whole_asset_comes_back_with_the_meshes_skinned_in_place(asset, creature):
    source, out, report = asset
    src, dst = Usd.Stage.Open(str(source)), Usd.Stage.Open(str(out))
    src_paths = {str(p.GetPath()) for p in src.Traverse()}
    dst_paths = {str(p.GetPath()) for p in dst.Traverse()}
    assert dst_paths - src_paths == {"/World/Char/Geo/Skeleton", "/World/Char/Geo/Skeleton/Animation"}
    assert src_paths <= dst_paths  # props, camera, light, materials, subsets
    assert dst.GetPrimAtPath("/World/Char/Geo").IsA(UsdSkel.Root)
    assert dst.GetDefaultPrim().GetPath() == Sdf.Path("/World")
    # Ancestor transforms kept as authored (time samples), not baked.
    for prim in ("/World/Char", "/World/Char/Geo", "/World/Char/Geo/Props"):
        a, b = UsdGeom.Xformable(src.GetPrimAtPath(prim)), UsdGeom.Xformable(dst.GetPrimAtPath(prim))
        assert a.GetXformOpOrderAttr().Get() == b.GetXformOpOrderAttr().Get()
        assert a.GetTimeSamples() == b.GetTimeSamples()
        for t in (0.0, 3.0):
            assert a.GetLocalTransformation(t) == b.GetLocalTransformation(t)
    body_src, body = src.GetPrimAtPath(BODY), dst.GetPrimAtPath(BODY)
    skipped = {"points", "extent", "normals"}
    for name in body_src.GetPropertyNames():
        if name in skipped:
            continue
        a, b = body_src.GetProperty(name), body.GetProperty(name)
        assert b, name
        if isinstance(a, Usd.Attribute):
            assert a.Get() == b.Get(), name
            assert a.GetMetadata("interpolation") == b.GetMetadata("interpolation"), name
            assert a.GetMetadata("elementSize") == b.GetMetadata("elementSize"), name
        else:
            assert a.GetTargets() == b.GetTargets(), name
    st = UsdGeom.PrimvarsAPI(body).GetPrimvar("st")
    assert st.GetInterpolation() == "faceVarying" and st.IsIndexed()
    mesh = UsdGeom.Mesh(body)
    assert mesh.GetSubdivisionSchemeAttr().Get() == "catmullClark"
    assert len(mesh.GetCreaseIndicesAttr().Get()) == 2 and len(mesh.GetHoleIndicesAttr().Get()) == 1
    assert mesh.GetPurposeAttr().Get() == "render" and body.GetAttribute("userProperties:tag").Get() == "hero"
    assert body.GetMetadata("documentation") == "the hero's body"
    char = dst.GetPrimAtPath("/World/Char")
    assert Usd.ModelAPI(char).GetKind() == "component" and char.GetAssetInfo()["version"] == "1.0"
    # Rest points, rest normals, no time samples left on them.
    assert mesh.GetPointsAttr().GetNumTimeSamples() == 0 and mesh.GetNormalsAttr().GetNumTimeSamples() == 0
    # The rest points are fitted with the bones: close to the input's, not equal to them.
    shift = np.linalg.norm(np.asarray(mesh.GetPointsAttr().Get()) - creature.rest, axis=1) / creature.bbox_diagonal()
    assert report.rest_shift > 0.0 and shift.mean() < 0.003 and shift.max() < 0.03
    np.testing.assert_allclose(np.asarray(mesh.GetNormalsAttr().Get()),
                               vertex_normals(creature.rest, creature.face_counts, creature.face_indices), atol=1e-6)
    # Materials copied, bindings (with strength) kept, the subset's too.
    binding = UsdShade.MaterialBindingAPI(body).GetDirectBindingRel()
    assert binding.GetTargets() == [Sdf.Path("/World/Looks/BodyMaterial")]
    assert UsdShade.MaterialBindingAPI.GetMaterialBindingStrength(binding) == "strongerThanDescendants"
    front = dst.GetPrimAtPath(BODY + "/front")
    assert UsdShade.MaterialBindingAPI(front).GetDirectBindingRel().GetTargets() == [Sdf.Path("/World/Looks/FrontMaterial")]
    assert UsdGeom.Subset.GetFamilyType(mesh, "materialBind") == "nonOverlapping"
    texture = dst.GetPrimAtPath("/World/Looks/BodyMaterial/Texture").GetAttribute("inputs:file").Get()
    assert texture.path == "../textures/body.png"  # relative to OUT again, the same file
    assert os.path.normpath(out.parent / texture.path) == os.path.normpath(source.parent / "textures/body.png")
    # Skinned: SkelBindingAPI, own weights, geomBindTransform.
    skinning = UsdSkel.BindingAPI(body)
    assert skinning.GetSkeletonRel().GetTargets() == [Sdf.Path("/World/Char/Geo/Skeleton")]
    assert len(skinning.GetJointWeightsPrimvar().Get()) == creature.vertex_count * 4
    assert validation_errors(out) == []


def test_baked_skinning_reproduces_every_mesh_in_world_space(asset):
    source, out, report = asset
    assert report.meshes == [BODY, CLOTHES] and report.rigid_meshes == [CRATE]
    body, clothes = baked_e_rms(source, out, BODY), baked_e_rms(source, out, CLOTHES)
    assert max(body, clothes) < 3 * report.e_rms
    scene = load_scene(source)
    weights = np.array([p.vertex_count for p in scene.parts], float)
    combined = np.sqrt((weights * np.array([body, clothes]) ** 2).sum() / weights.sum())
    assert combined == pytest.approx(report.e_rms, rel=0.05)  # diagonals differ a little per mesh


@pytest.mark.parametrize("above", ["identity", "scaled"])
def test_a_measured_report_is_kept_only_where_world_space_is_the_solve_space(creature, tmp_path, above):
    # The solve's own report measures its skinning in the SkelRoot's space: the same figures
    # as the pass over the frames where only the identity sits above it, not where a scale does.
    from warpskin.metrics import world_report
    from warpskin.ssdr import decompose

    source = production_stage(creature, tmp_path / "shot.usda")
    anim = load_animation(source, mesh=[BODY], scene=True)
    m = np.eye(4) if above == "identity" else np.diag([2.0, 2.0, 2.0, 1.0])
    anim = dataclasses.replace(anim, to_world=np.broadcast_to(m, (anim.frame_count, 4, 4)).copy(), rest_to_world=m)
    result = decompose(anim, 6, iterations=4)
    kept, measured = world_report(result, measured=True), world_report(result)
    assert kept.meshes == measured.meshes == [BODY]
    if above == "identity":
        assert kept.e_rms == result.report.e_rms
        assert measured.e_rms == pytest.approx(kept.e_rms, rel=1e-5)
        np.testing.assert_allclose(measured.frame_e_rms, kept.frame_e_rms, rtol=1e-5, atol=1e-7)
    else:
        assert kept.e_rms == measured.e_rms != result.report.e_rms


@pytest.mark.parametrize("shapes", [False, True])
def test_the_world_pass_in_warp_measures_what_the_numpy_pass_does(creature, tmp_path, shapes, device):
    # The jobs measure a production solve's world-space error with playback.world_errors; the
    # numpy pass of world_report is the reference: a different scale and turn every frame, and
    # corrective shapes (applied to the rest points before skinning) or none; blocks of 37
    # vertices leave a short last one.
    from scipy.spatial.transform import Rotation

    from warpskin.kernels import playback
    from warpskin.metrics import world_report
    from warpskin.model import Correctives
    from warpskin.ssdr import decompose

    source = production_stage(creature, tmp_path / "shot.usda")
    anim = load_animation(source, mesh=[BODY], scene=True)
    t = anim.frame_count
    m = np.tile(np.eye(4), (t, 1, 1))
    m[:, :3, :3] = Rotation.random(t, random_state=2).as_matrix() * np.linspace(0.5, 2.0, t)[:, None, None]
    m[:, :3, 3] = np.arange(t)[:, None] * [1.0, -2.0, 0.5]
    anim = dataclasses.replace(anim, to_world=m, rest_to_world=m[0])
    result = decompose(anim, 6, iterations=4)
    shape_arrays = None
    if shapes:
        rng = np.random.default_rng(3)
        offsets = 0.01 * anim.bbox_diagonal() * rng.normal(size=(2, anim.vertex_count, 3))
        offsets[:, ::3] = 0.0
        result = dataclasses.replace(result, correctives=Correctives(offsets, rng.normal(size=(t, 2)), ["a", "b"]))
        shape_arrays = (result.correctives.weights, result.correctives.offsets)
    reference = world_report(result)
    s = result.skinning
    for errors in (
        playback.world_errors_of(result, device=device),
        playback.world_errors(s.rest, s.indices, s.weights, s.transforms, anim.frames, to_world=m,
                              shapes=shape_arrays, device=device, block=37),
    ):  # fmt: skip
        warp = world_report(result, errors=errors)
        assert warp.e_rms == pytest.approx(reference.e_rms, rel=1e-9)
        assert warp.max_error == pytest.approx(reference.max_error, rel=1e-9)
        np.testing.assert_allclose(warp.frame_e_rms, reference.frame_e_rms, rtol=1e-9)
    assert reference.e_rms != result.report.e_rms  # the turns and scales count


# ------------------------------------------------------------------ 3. layer


def test_layer_over_the_input_plays_the_same(asset, tmp_path):
    source, full_out, full = asset
    before = source.read_bytes()
    out = source.parent / "layer.usda"
    report = decompose_file(DecomposeJob(str(source), str(out), layer=True, **OPTIONS))
    assert source.read_bytes() == before
    assert report.e_rms == pytest.approx(full.e_rms, rel=1e-9)
    layer = Sdf.Layer.OpenAsAnonymous(str(out))
    assert list(layer.subLayerPaths) == ["./shot.usda"]
    assert out.stat().st_size < source.stat().st_size / 2
    assert layer.GetPrimAtPath("/World/Char/Geo").specifier == Sdf.SpecifierOver
    assert layer.GetPrimAtPath(BODY).specifier == Sdf.SpecifierOver
    stage = Usd.Stage.Open(str(out))
    body = UsdGeom.Mesh(stage.GetPrimAtPath(BODY))
    assert stage.GetPrimAtPath("/World/Char/Geo").IsA(UsdSkel.Root)
    np.testing.assert_allclose(np.asarray(body.GetPointsAttr().Get(5.0)), np.asarray(body.GetPointsAttr().Get()))
    assert stage.GetPrimAtPath("/World/Camera") and stage.GetPrimAtPath("/World/Looks/BodyMaterial")
    assert validation_errors(out) == []
    for mesh in (BODY, CLOTHES):
        assert baked_e_rms(source, out, mesh) == pytest.approx(baked_e_rms(source, full_out, mesh), rel=1e-4, abs=1e-6)


def test_layer_in_another_folder_climbs_back(asset, tmp_path):
    source, _, _ = asset
    out = tmp_path / "deep" / "layer.usda"
    out.parent.mkdir()
    decompose_file(DecomposeJob(str(source), str(out), layer=True, bones=6, iterations=2))
    layer = Sdf.Layer.OpenAsAnonymous(str(out))
    path = layer.subLayerPaths[0]
    assert path.startswith("../") and os.path.samefile(out.parent / path, source)


def test_layer_without_a_relative_path_is_one_error_line(asset, tmp_path, monkeypatch, capfd):
    source, _, _ = asset

    def no_way(*args, **kwargs):
        raise ValueError("path is on mount 'C:', start on mount 'D:'")

    monkeypatch.setattr(production_io.os.path, "relpath", no_way)
    out = tmp_path / "layer.usda"
    rc = cli.main(["decompose", str(source), "-o", str(out), "--layer", "--bones", "4"])
    err = capfd.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--layer needs a relative path" in err[0]
    assert not out.exists()


def test_layer_needs_a_usd_input(tmp_path):
    with pytest.raises(InputError, match="`layer` needs a USD stage"):
        DecomposeJob(str(tmp_path / "frames"), str(tmp_path / "o.usda"), layer=True).resolved()


# --------------------------------------------------- 4./5. meshes and rigid motion


def test_mesh_selects_one_or_several(asset, tmp_path):
    source, _, _ = asset
    out = tmp_path / "body.usda"
    report = decompose_file(DecomposeJob(str(source), str(out), mesh=BODY, bones=6, iterations=2))
    assert report.meshes == [BODY] and report.rigid_meshes == []
    stage = Usd.Stage.Open(str(out))
    assert stage.GetPrimAtPath("/World/Char/Geo").IsA(UsdSkel.Root)
    clothes = stage.GetPrimAtPath(CLOTHES)
    assert not clothes.HasAPI(UsdSkel.BindingAPI) and UsdGeom.Mesh(clothes).GetPointsAttr().GetNumTimeSamples() > 0
    args = cli.build_parser().parse_args(["decompose", str(source), "-o", "x.usda", "--mesh", BODY, CLOTHES])
    assert args.mesh == [BODY, CLOTHES]
    report = decompose_file(DecomposeJob(str(source), str(out), mesh=(BODY, CRATE), bones=6, iterations=2))
    assert report.meshes == [BODY] and report.rigid_meshes == [CRATE]


def test_a_rigidly_moving_mesh_gets_one_joint(asset):
    source, out, _ = asset
    stage = Usd.Stage.Open(str(out))
    crate = stage.GetPrimAtPath(CRATE)
    binding = UsdSkel.BindingAPI(crate)
    assert binding.GetJointIndicesPrimvar().GetInterpolation() == "constant"
    joints = list(UsdSkel.Skeleton(stage.GetPrimAtPath("/World/Char/Geo/Skeleton")).GetJointsAttr().Get())
    assert joints[-1] == "rigid_crate" and list(binding.GetJointIndicesPrimvar().Get()) == [len(joints) - 1]
    times = load_scene(source).time_codes
    _, baked = bake_points(out, times, mesh=CRATE)
    reference = rigid_world(source, CRATE, times)
    assert np.abs(baked - reference).max() < 1e-4 * np.linalg.norm(np.ptp(reference[0], axis=0))


# ---------------------------------------------------------- 6. mesh sequences


def test_obj_texture_coordinates_come_along(tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    anim, _, _ = synthetic.tube(frames=4)
    tris = anim.face_indices.reshape(-1, 3) if (anim.face_counts == 3).all() else None
    if tris is None:
        from warpskin.animation import triangulate

        tris = triangulate(anim.face_counts, anim.face_indices)
    uv = np.stack([np.linspace(0, 1, anim.vertex_count), np.zeros(anim.vertex_count)], axis=1)
    for f, frame in enumerate(anim.frames):
        lines = [f"v {x} {y} {z}" for x, y, z in frame] + [f"vt {u} {v}" for u, v in uv]
        lines += [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in tris]
        (folder / f"frame{f}.obj").write_text("\n".join(lines) + "\n")
    out = tmp_path / "rig.usda"
    decompose_file(DecomposeJob(str(folder), str(out), bones=3, iterations=2))
    stage = Usd.Stage.Open(str(out))
    mesh = next(p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh))
    st = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
    assert st.GetInterpolation() == "faceVarying"
    np.testing.assert_allclose(np.asarray(st.ComputeFlattened()), uv[tris.reshape(-1)], atol=1e-6)


# ------------------------------------------------------------------ bad input


def test_instanced_meshes_are_one_clear_error(creature, tmp_path, capfd):
    path = tmp_path / "in.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.Xform.Define(stage, "/World")
    UsdGeom.Xform.Define(stage, "/Proto")
    mesh = UsdGeom.Mesh.Define(stage, "/Proto/body")
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(creature.face_counts))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(creature.face_indices))
    for t, frame in zip(creature.time_codes, creature.frames):
        mesh.CreatePointsAttr().Set(Vt.Vec3fArray.FromNumpy(frame), float(t))
    instance = stage.DefinePrim("/World/Inst")
    instance.GetReferences().AddInternalReference("/Proto")
    instance.SetInstanceable(True)
    stage.GetRootLayer().Save()
    out = tmp_path / "o.usda"
    rc = cli.main(["decompose", str(path), "-o", str(out), "--mesh", "/World/Inst/body"])
    err = capfd.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "instanced mesh" in err[0] and "/World/Inst" in err[0]
    assert not out.exists()


def test_a_lone_mesh_at_the_root_still_decomposes_but_cannot_be_layered(creature, tmp_path):
    path = tmp_path / "in.usda"
    stage = Usd.Stage.CreateNew(str(path))
    mesh = UsdGeom.Mesh.Define(stage, "/body")
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(creature.face_counts))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(creature.face_indices))
    for t, frame in zip(creature.time_codes, creature.frames):
        mesh.CreatePointsAttr().Set(Vt.Vec3fArray.FromNumpy(frame), float(t))
    stage.GetRootLayer().Save()
    report = decompose_file(DecomposeJob(str(path), str(tmp_path / "o.usda"), bones=4, iterations=2))
    assert report.meshes is None
    with pytest.raises(InputError, match="no parent prim"):
        decompose_file(DecomposeJob(str(path), str(tmp_path / "l.usda"), bones=4, iterations=2, layer=True))
    assert not (tmp_path / "l.usda").exists()
