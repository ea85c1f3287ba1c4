"""USD I/O: loading animated meshes, writing them back, writing UsdSkel rigs.

No Warp here: every expected value comes from numpy or from OpenUSD itself
(``UsdSkel.BakeSkinning`` is the reference skinning, the ``UsdValidation``
registry the reference checker).
"""

from __future__ import annotations

import os
import re
from dataclasses import replace
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt
from scipy.spatial.transform import Rotation

import warpskin.io
import warpskin.io.usd_result as usd_result
import warpskin.io.usd_write as usd_write
from warpskin.animation import MeshAnimation
from warpskin.errors import InputError, OutputError
from warpskin.io import atomic_output, load_animation, write_animation, write_usd
from warpskin.io.atomic import check_output_path
from warpskin.io.usd_read import has_animated_mesh, load_usd
from warpskin.io.usd_result import author_skinned_stage
from warpskin.io.usd_write import report_figures, validation_errors
from warpskin.model import Decomposition, Skeleton, Skinning
from warpskin.report import Report

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"

# A quad and two triangles: polygons of any size must survive.
FACE_COUNTS = np.array([4, 3, 3], np.int32)
FACE_INDICES = np.array([0, 1, 2, 3, 3, 2, 4, 4, 2, 5], np.int32)


# --------------------------------------------------------------------- helpers


def make_animation(frame_count: int = 4, seed: int = 0, **kwargs) -> MeshAnimation:
    """Six points moving randomly; rest differs from every frame."""
    rng = np.random.default_rng(seed)
    rest = rng.normal(size=(6, 3))
    frames = (rest[None] + 0.1 * rng.normal(size=(frame_count, 6, 3))).astype(np.float32)
    options = dict(time_codes=np.arange(frame_count) + 1.0, name="blob")
    options.update(kwargs)
    return MeshAnimation(rest, frames, FACE_COUNTS, FACE_INDICES, **options)


def author_mesh(
    stage: Usd.Stage,
    path: str,
    samples: dict[float, np.ndarray],
    default: np.ndarray | None = None,
    indices: np.ndarray = FACE_INDICES,
) -> UsdGeom.Mesh:
    """A Mesh prim with the given points time samples (and default points)."""
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreateFaceVertexCountsAttr(FACE_COUNTS.tolist())
    mesh.CreateFaceVertexIndicesAttr(np.asarray(indices).tolist())
    attr = mesh.CreatePointsAttr()
    if default is not None:
        attr.Set(np.asarray(default, np.float32).tolist())
    for time, points in samples.items():
        attr.Set(np.asarray(points, np.float32).tolist(), Usd.TimeCode(time))
    return mesh


def save(stage: Usd.Stage, path: Path) -> Path:
    stage.GetRootLayer().Export(str(path))
    return path


def random_points(count: int = 6, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(count, 3)).astype(np.float32)


def random_skinning(rest: np.ndarray, frame_count: int, bone_count: int, k: int, seed: int) -> Skinning:
    """Random rigid bone transforms and random K-sparse affine weights."""
    rng = np.random.default_rng(seed)
    count = rest.shape[0]
    transforms = np.tile(np.eye(4), (frame_count, bone_count, 1, 1))
    rotations = Rotation.random(frame_count * bone_count, random_state=seed).as_matrix()
    transforms[..., :3, :3] = rotations.reshape(frame_count, bone_count, 3, 3)
    transforms[..., :3, 3] = rng.normal(size=(frame_count, bone_count, 3))
    indices = np.stack([rng.permutation(bone_count)[:k] for _ in range(count)]).astype(np.int32)
    weights = rng.random((count, k))
    weights[:, -1][rng.random(count) < 0.3] = 0.0  # some vertices use fewer than K bones
    weights /= weights.sum(axis=1, keepdims=True)
    return Skinning(rest, indices, weights, transforms)


def random_decomposition(skeleton_kind: str, seed: int = 0) -> Decomposition:
    """A small mesh, skinned with random transforms, on free bones or a 3-joint chain."""
    rng = np.random.default_rng(seed)
    grid = np.stack(np.meshgrid(np.arange(4.0), np.arange(3.0), [0.0], indexing="ij"), -1).reshape(-1, 3)
    rest = grid + 0.05 * rng.normal(size=grid.shape)
    quads = [[i * 3 + j, (i + 1) * 3 + j, (i + 1) * 3 + j + 1, i * 3 + j + 1] for i in range(3) for j in range(2)]
    frame_count, bone_count = 5, 3
    skinning = random_skinning(rest, frame_count, bone_count, k=2, seed=seed)
    if skeleton_kind == "free":
        skeleton = Skeleton.free_bones(rng.normal(size=(bone_count, 3)))
    else:
        bind = np.tile(np.eye(4), (bone_count, 1, 1))
        bind[:, :3, :3] = Rotation.random(bone_count, random_state=seed + 7).as_matrix()
        bind[:, :3, 3] = rng.normal(size=(bone_count, 3))
        skeleton = Skeleton(["hip", "knee", "ankle"], np.array([-1, 0, 1], np.int32), bind)
    anim = MeshAnimation(
        rest=rest,
        frames=skinning.skin(),
        face_counts=np.full(len(quads), 4),
        face_indices=np.ravel(quads),
        time_codes=np.array([10.0, 11.0, 12.5, 14.0, 20.0]),
        time_codes_per_second=30.0,
        up_axis="Z",
        meters_per_unit=1.0,
        name="synthetic",
    )
    report = {"e_rms": 0.25, "max_error": np.float64(1.5), "bones": 3, "max_influences": 2,
              "iterations": 7, "device": "cpu", "frame_e_rms": [0.1, 0.2]}
    return Decomposition(anim, skinning, skeleton, report)


def baked_points(path: Path, times: np.ndarray) -> np.ndarray:
    """Points UsdSkel computes for /<name>/mesh at the given time codes, via BakeSkinning on a copy.

    BakeSkinning samples every whole time code from start to end plus the
    authored animation samples, so the input's time codes are all among them.
    """
    copy = Sdf.Layer.CreateAnonymous(".usda")
    copy.TransferContent(Sdf.Layer.FindOrOpen(str(path)))
    stage = Usd.Stage.Open(copy)
    assert UsdSkel.BakeSkinning(stage.Traverse())
    points = UsdGeom.Mesh(stage.GetDefaultPrim().GetChild("mesh")).GetPointsAttr()
    assert set(times.tolist()) <= set(points.GetTimeSamples())
    return np.stack([np.asarray(points.Get(float(t))) for t in times])


def query_points(path: Path, times: np.ndarray) -> np.ndarray:
    """The same through UsdSkel.Cache and a skinning query (what a viewer does)."""
    stage = Usd.Stage.Open(str(path))
    root = UsdSkel.Root(stage.GetDefaultPrim())
    cache = UsdSkel.Cache()
    cache.Populate(root, Usd.PrimDefaultPredicate)
    (binding,) = cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate)
    query = cache.GetSkelQuery(binding.GetSkeleton())
    (skinning,) = binding.GetSkinningTargets()
    rest = UsdGeom.Mesh(skinning.GetPrim()).GetPointsAttr().Get()
    out = []
    for t in times:
        transforms = query.ComputeSkinningTransforms(Usd.TimeCode(float(t)))
        points = Vt.Vec3fArray(rest)
        assert skinning.ComputeSkinnedPoints(transforms, points, Usd.TimeCode(float(t)))
        out.append(np.asarray(points))
    return np.stack(out)


# ------------------------------------------------------------- real data files


@pytest.mark.parametrize(
    "name, vertex_count, frame_count, first_time",
    [("horse_gallop", 8431, 48, 0.0), ("samba", 9971, 175, 0.0), ("dembones_bone", 754, 400, 1.0)],
)
def test_load_shared_data(name, vertex_count, frame_count, first_time):
    path = DATA / f"{name}.usdc"
    if not path.exists():
        pytest.skip(f"shared data not found at {DATA} (expected beside the repository)")
    anim = load_animation(path)
    assert (anim.vertex_count, anim.frame_count) == (vertex_count, frame_count)
    assert anim.time_codes[0] == first_time
    assert anim.mesh_path == f"/{name}/mesh"
    assert anim.name == name
    assert anim.up_axis == "Y" and anim.meters_per_unit == 0.01
    assert (anim.face_counts == 3).all()
    if name == "horse_gallop":
        # Horse's default points are a separate standing pose, not frame 0.
        assert np.abs(anim.rest - anim.frames[0]).max() > 0.1 * anim.bbox_diagonal()


# ------------------------------------------------------------------- round trip


@pytest.mark.parametrize("suffix", [".usda", ".usdc", ".usd"])
def test_write_animation_round_trip_is_exact(tmp_path, suffix):
    anim = make_animation(time_codes_per_second=30.0, up_axis="Z", meters_per_unit=1.0)
    out = write_animation(anim, tmp_path / f"blob{suffix}")
    back = load_usd(out)
    np.testing.assert_array_equal(back.frames, anim.frames)
    np.testing.assert_array_equal(back.rest, anim.rest.astype(np.float32))
    np.testing.assert_array_equal(back.face_counts, FACE_COUNTS)
    np.testing.assert_array_equal(back.face_indices, FACE_INDICES)
    np.testing.assert_array_equal(back.time_codes, anim.time_codes)
    assert (back.time_codes_per_second, back.up_axis, back.meters_per_unit) == (30.0, "Z", 1.0)
    assert (back.name, back.mesh_path, back.source) == ("blob", "/blob/mesh", str(out))
    stage = Usd.Stage.Open(str(out))
    assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/blob")
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1.0, 4.0)
    extent = UsdGeom.Mesh(stage.GetPrimAtPath("/blob/mesh")).GetExtentAttr()
    assert extent.GetTimeSamples() == [1.0, 2.0, 3.0, 4.0]
    np.testing.assert_allclose(np.asarray(extent.Get(2.0)), [anim.frames[1].min(0), anim.frames[1].max(0)])
    assert validation_errors(stage) == []


def test_unsampled_metadata_gets_defaults(tmp_path):
    stage = Usd.Stage.CreateInMemory()
    author_mesh(stage, "/m", {0: random_points(), 1: random_points(seed=1)})
    anim = load_usd(save(stage, tmp_path / "bare.usda"))
    assert (anim.up_axis, anim.meters_per_unit, anim.time_codes_per_second) == ("Y", 0.01, 24.0)
    assert anim.name == "m"  # at the root, no default prim: the mesh's own name


# ---------------------------------------------------------------- world space


def test_mesh_under_transformed_xform_loads_in_world_space(tmp_path):
    stage = Usd.Stage.CreateInMemory()
    outer = UsdGeom.Xform.Define(stage, "/char")
    outer.AddTranslateOp().Set(Gf.Vec3d(1.0, 2.0, 3.0))
    outer.AddRotateZOp().Set(90.0)
    inner = UsdGeom.Xform.Define(stage, "/char/body")
    inner.AddScaleOp().Set(Gf.Vec3f(2.0, 2.0, 2.0))
    a, b = random_points(seed=1), random_points(seed=2)
    author_mesh(stage, "/char/body/mesh", {0: a, 1: b})
    anim = load_usd(save(stage, tmp_path / "xf.usda"))
    # xformOpOrder [translate, rotateZ]: the rotation acts first.
    rot = Rotation.from_euler("z", 90, degrees=True)
    expected = np.stack([rot.apply(2.0 * p) + [1.0, 2.0, 3.0] for p in (a, b)])
    np.testing.assert_allclose(anim.frames, expected, atol=1e-5)
    assert anim.name == "body"


def test_time_sampled_xform_is_applied_per_frame(tmp_path):
    stage = Usd.Stage.CreateInMemory()
    xf = UsdGeom.Xform.Define(stage, "/walker")
    op = xf.AddTranslateOp()
    for t in range(3):
        op.Set(Gf.Vec3d(10.0 * t, 0.0, 0.0), Usd.TimeCode(t))
    points = random_points()
    author_mesh(stage, "/walker/mesh", {t: points for t in range(3)})
    anim = load_usd(save(stage, tmp_path / "walk.usda"))
    for t in range(3):
        np.testing.assert_allclose(anim.frames[t], points + [10.0 * t, 0, 0], atol=1e-5)


# ------------------------------------------------------------------ rest pose


def test_rest_is_default_points_when_authored(tmp_path):
    stage = Usd.Stage.CreateInMemory()
    xf = UsdGeom.Xform.Define(stage, "/r")
    xf.AddTranslateOp().Set(Gf.Vec3d(0.0, 5.0, 0.0))
    rest = random_points(seed=9)
    author_mesh(stage, "/r/mesh", {0: random_points(seed=1), 1: random_points(seed=2)}, default=rest)
    anim = load_usd(save(stage, tmp_path / "rest.usda"))
    np.testing.assert_allclose(anim.rest, rest + [0, 5.0, 0], atol=1e-6)  # default-time world transform


def test_rest_is_first_frame_without_default_points(tmp_path):
    stage = Usd.Stage.CreateInMemory()
    author_mesh(stage, "/r/mesh", {3: random_points(seed=1), 4: random_points(seed=2), 5: random_points(seed=3)})
    path = save(stage, tmp_path / "nodefault.usda")
    anim = load_usd(path)
    np.testing.assert_array_equal(anim.rest, anim.frames[0])
    np.testing.assert_array_equal(load_usd(path, rest_frame=2).rest, anim.frames[2])
    with pytest.raises(InputError, match="rest frame 3 is out of range"):
        load_usd(path, rest_frame=3)


def test_rest_frame_overrides_default_points(tmp_path):
    out = write_animation(make_animation(), tmp_path / "a.usdc")
    anim = load_usd(out, rest_frame=1)
    np.testing.assert_array_equal(anim.rest, anim.frames[1])


# -------------------------------------------------------------- mesh selection


def two_mesh_stage(tmp_path) -> Path:
    stage = Usd.Stage.CreateInMemory()
    author_mesh(stage, "/a/mesh", {0: random_points(seed=1), 1: random_points(seed=2)})
    author_mesh(stage, "/b/mesh", {0: random_points(seed=3), 1: random_points(seed=4), 2: random_points(seed=5)})
    author_mesh(stage, "/static/mesh", {}, default=random_points())
    UsdGeom.Xform.Define(stage, "/group")
    return save(stage, tmp_path / "two.usda")


def test_several_animated_meshes_need_mesh_option(tmp_path):
    path = two_mesh_stage(tmp_path)
    with pytest.raises(InputError, match="2 animated meshes") as info:
        load_usd(path)
    assert "/a/mesh" in info.value.message and "/b/mesh" in info.value.message
    assert "choose one with `mesh`" in info.value.message  # the CLI shows it as --mesh
    assert info.value.where == str(path)


def test_mesh_option_selects_a_mesh(tmp_path):
    path = two_mesh_stage(tmp_path)
    anim = load_animation(path, mesh="/b/mesh")
    assert (anim.frame_count, anim.mesh_path, anim.name) == (3, "/b/mesh", "b")
    with pytest.raises(InputError, match="no prim at /nope"):
        load_usd(path, mesh="/nope")
    with pytest.raises(InputError, match="not a Mesh"):
        load_usd(path, mesh="/group")
    with pytest.raises(InputError, match="not an absolute prim path"):
        load_usd(path, mesh="b/mesh")
    with pytest.raises(InputError, match="0 time samples"):
        load_usd(path, mesh="/static/mesh")


def test_only_animated_mesh_is_picked_among_static_ones(tmp_path):
    stage = Usd.Stage.CreateInMemory()
    author_mesh(stage, "/still", {}, default=random_points())
    author_mesh(stage, "/moving", {0: random_points(seed=1), 1: random_points(seed=2)})
    assert load_usd(save(stage, tmp_path / "mix.usda")).mesh_path == "/moving"


def test_no_animated_mesh(tmp_path):
    stage = Usd.Stage.CreateInMemory()
    author_mesh(stage, "/still", {}, default=random_points())
    with pytest.raises(InputError, match="no animated mesh"):
        load_usd(save(stage, tmp_path / "still.usda"))


def test_has_animated_mesh_asks_before_reading(tmp_path):
    path = two_mesh_stage(tmp_path)
    assert has_animated_mesh(path) and has_animated_mesh(path, "/a/mesh")
    assert not has_animated_mesh(path, "/static/mesh") and not has_animated_mesh(path, "/group")
    assert not has_animated_mesh(path, "/nothing/here")
    rig = write_usd(random_decomposition("free"), tmp_path / "rig.usda")
    assert not has_animated_mesh(rig)  # a UsdSkel rig: rest points, moved by the skeleton
    with pytest.raises(InputError, match="not an absolute prim path"):
        has_animated_mesh(path, "a/mesh")
    with pytest.raises(InputError, match="file not found"):
        has_animated_mesh(tmp_path / "nope.usda")


# ----------------------------------------------------------------- bad input


def test_changing_point_count_names_the_time_code(tmp_path):
    stage = Usd.Stage.CreateInMemory()
    author_mesh(stage, "/m", {0: random_points(), 1: random_points(), 7: random_points(count=7)})
    with pytest.raises(InputError, match="point count changes at time code 7") as info:
        load_usd(save(stage, tmp_path / "grow.usda"))
    assert info.value.where.endswith(":/m")


def test_fewer_than_two_samples(tmp_path):
    stage = Usd.Stage.CreateInMemory()
    author_mesh(stage, "/m", {0: random_points()})
    with pytest.raises(InputError, match="1 time sample; an animation needs at least 2"):
        load_usd(save(stage, tmp_path / "one.usda"))


def test_nan_points(tmp_path):
    anim = make_animation()
    anim.frames[2, 3, 1] = np.nan
    out = write_animation(anim, tmp_path / "nan.usdc")
    with pytest.raises(InputError, match=r"frame 2 \(time code 3\) has NaN"):
        load_usd(out)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_a_bad_point_is_found_in_whichever_block_of_frames_it_falls(monkeypatch, value):
    import warpskin.animation as animation

    monkeypatch.setattr(animation, "CHECK_BLOCK", 8)  # many small blocks, one a thread
    monkeypatch.setenv("WARPSKIN_THREADS", "3")
    for frame in (0, 4, 9):
        anim = make_animation(frame_count=10)
        anim.frames[frame, 1, 2] = value
        with pytest.raises(InputError, match=rf"frame {frame} \(time code"):
            anim.validate()
    make_animation(frame_count=10).validate()  # and a clean one passes


def test_face_indices_out_of_range(tmp_path):
    stage = Usd.Stage.CreateInMemory()
    bad = FACE_INDICES.copy()
    bad[-1] = 42
    author_mesh(stage, "/m", {0: random_points(), 1: random_points(seed=1)}, indices=bad)
    with pytest.raises(InputError, match="face indices out of range"):
        load_usd(save(stage, tmp_path / "faces.usda"))


def test_missing_empty_and_garbage_files(tmp_path):
    with pytest.raises(InputError, match="file not found") as info:
        load_animation(tmp_path / "missing.usdc")
    assert info.value.where == str(tmp_path / "missing.usdc")
    (tmp_path / "empty.usda").write_bytes(b"")
    with pytest.raises(InputError, match="empty"):
        load_animation(tmp_path / "empty.usda")
    (tmp_path / "junk.usdc").write_bytes(os.urandom(256))
    with pytest.raises(InputError, match="not a readable USD file"):
        load_animation(tmp_path / "junk.usdc")
    (tmp_path / "junk.usda").write_text("this is not usda\n")
    with pytest.raises(InputError, match="not a readable USD file") as info:
        load_animation(tmp_path / "junk.usda")
    assert "\n" not in str(info.value)  # pxr's multi-line report is cut to one line


def test_unsupported_input_and_output_extensions(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(InputError, match="unsupported input"):
        load_animation(tmp_path / "notes.txt")
    with pytest.raises(OutputError, match="unsupported output format '.obj'"):
        write_animation(make_animation(), tmp_path / "out.obj")
    with pytest.raises(OutputError, match="unsupported output format"):
        write_usd(random_decomposition("free"), tmp_path / "out.usdz")
    assert list(tmp_path.iterdir()) == [tmp_path / "notes.txt"]


def test_replaced_file_is_reread(tmp_path):
    # Sdf caches layers by path; a file replaced under a live stage must still be read anew.
    path = tmp_path / "a.usdc"
    write_animation(make_animation(seed=1), path)
    held = Usd.Stage.Open(str(path))  # keeps the old layer alive
    write_animation(make_animation(seed=2), path)
    np.testing.assert_array_equal(load_usd(path).frames, make_animation(seed=2).frames)
    del held


# ------------------------------------------------------------ output paths


def test_check_output_path_refusals(tmp_path):
    source = write_animation(make_animation(), tmp_path / "in.usdc")
    (tmp_path / "sub").mkdir()
    with pytest.raises(OutputError, match="overwrite the input"):
        check_output_path(tmp_path / "sub" / ".." / "in.usdc", inputs=[source])
    (tmp_path / "link.usdc").symlink_to(source)
    with pytest.raises(OutputError, match="overwrite the input"):
        check_output_path(tmp_path / "link.usdc", inputs=[source])
    with pytest.raises(OutputError, match="does not exist"):
        check_output_path(tmp_path / "nowhere" / "out.usdc")
    with pytest.raises(OutputError, match="is a folder"):
        (tmp_path / "dir.usda").mkdir()
        check_output_path(tmp_path / "dir.usda")
    assert check_output_path(tmp_path / "ok.USDA") == tmp_path / "ok.USDA"
    with pytest.raises(OutputError, match="overwrite the input"):
        write_animation(load_usd(source), source)  # anim.source is the input


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="needs POSIX permissions and a non-root user")
def test_unwritable_folder(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        with pytest.raises(OutputError, match="not writable"):
            check_output_path(locked / "out.usdc")
    finally:
        locked.chmod(0o700)


def test_unwritable_folder_as_root_too(tmp_path, monkeypatch):
    # root can write anywhere, so simulate the refusal the OS would give a user.
    import warpskin.io.atomic as atomic

    monkeypatch.setattr(atomic.os, "access", lambda path, mode: False)
    with pytest.raises(OutputError, match="is not writable"):
        write_usd(random_decomposition("free"), tmp_path / "out.usdc")


@pytest.mark.parametrize("error", [RuntimeError, KeyboardInterrupt])
def test_atomic_output_leaves_nothing_on_failure(tmp_path, error):
    target = tmp_path / "out.usda"
    target.write_text("old")
    with pytest.raises(error):
        with atomic_output(target) as tmp:
            assert tmp.parent == tmp_path and tmp.suffix == ".usda" and tmp.name.startswith(".out.tmp-")
            tmp.write_text("half")
            raise error("stop")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.usda"]


def test_atomic_output_replaces_on_success(tmp_path):
    target = tmp_path / "out.usda"
    target.write_text("old")
    with atomic_output(target) as tmp:
        tmp.write_text("new")
    assert target.read_text() == "new"
    assert [p.name for p in tmp_path.iterdir()] == ["out.usda"]
    with pytest.raises(OutputError, match="nothing was written"):
        with atomic_output(tmp_path / "other.usda"):
            pass


# ------------------------------------------------------------------ UsdSkel


@pytest.mark.parametrize("skeleton_kind", ["free", "chain"])
@pytest.mark.parametrize("suffix", [".usda", ".usdc"])
def test_write_usd_bakes_to_the_model(tmp_path, skeleton_kind, suffix):
    result = random_decomposition(skeleton_kind)
    out = write_usd(result, tmp_path / f"rig{suffix}")
    assert [p.name for p in tmp_path.iterdir()] == [out.name]
    times = result.animation.time_codes  # 12.5: not a whole frame on purpose
    expected = result.skinning.skin()
    tolerance = 1e-4 * result.animation.bbox_diagonal()
    assert np.abs(baked_points(out, times) - expected).max() < tolerance
    assert np.abs(query_points(out, times) - expected).max() < tolerance
    assert validation_errors(out) == []


def test_write_usd_layout(tmp_path):
    result = random_decomposition("chain")
    stage = Usd.Stage.Open(str(write_usd(result, tmp_path / "rig.usda")))
    root = stage.GetDefaultPrim()
    assert root.GetPath() == Sdf.Path("/synthetic") and root.IsA(UsdSkel.Root)
    assert (UsdGeom.GetStageUpAxis(stage), UsdGeom.GetStageMetersPerUnit(stage)) == ("Z", 1.0)
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode(), stage.GetTimeCodesPerSecond()) == (10.0, 20.0, 30.0)
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/synthetic/Skeleton"))
    assert list(skel.GetJointsAttr().Get()) == ["hip", "hip/knee", "hip/knee/ankle"]
    bind = np.swapaxes(np.asarray(skel.GetBindTransformsAttr().Get()), 1, 2)
    np.testing.assert_allclose(bind, result.skeleton.bind_transforms)
    rest = np.swapaxes(np.asarray(skel.GetRestTransformsAttr().Get()), 1, 2)
    np.testing.assert_allclose(rest[2], np.linalg.inv(bind[1]) @ bind[2], atol=1e-12)
    anim_path = Sdf.Path("/synthetic/Skeleton/Animation")
    assert UsdSkel.BindingAPI(skel.GetPrim()).GetAnimationSourceRel().GetTargets() == [anim_path]
    animation = UsdSkel.Animation(stage.GetPrimAtPath(anim_path))
    assert animation.GetRotationsAttr().GetTimeSamples() == result.animation.time_codes.tolist()
    mesh = stage.GetPrimAtPath("/synthetic/mesh")
    binding = UsdSkel.BindingAPI(mesh)
    assert mesh.HasAPI(UsdSkel.BindingAPI)
    assert binding.GetSkeletonRel().GetTargets() == [skel.GetPath()]
    indices = binding.GetJointIndicesPrimvar()
    assert (indices.GetInterpolation(), indices.GetElementSize()) == ("vertex", 2)
    assert binding.GetGeomBindTransformAttr().Get() == Gf.Matrix4d(1.0)
    # Through UsdSkel's own query: the same skeleton and animation are bound.
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(root), Usd.PrimDefaultPredicate)
    query = cache.GetSkelQuery(skel)
    assert query.GetAnimQuery().GetPrim().GetPath() == anim_path
    assert root.GetAttribute("warpskin:e_rms").Get() == 0.25
    assert root.GetAttribute("warpskin:max_error").Get() == 1.5
    assert root.GetAttribute("warpskin:device").Get() == "cpu"
    assert root.GetAttribute("warpskin:iterations").Get() == 7
    assert not root.GetAttribute("warpskin:frame_e_rms")  # not a scalar


def test_the_skel_roots_extent_bounds_the_baked_points(tmp_path):
    result = random_decomposition("chain")
    out = write_usd(result, tmp_path / "rig.usda")
    times = result.animation.time_codes
    baked = baked_points(out, times)
    stage = Usd.Stage.Open(str(out))
    extent = UsdGeom.Boundable(stage.GetDefaultPrim()).GetExtentAttr()
    assert extent.GetTimeSamples() == times.tolist()
    bounds = np.stack([np.asarray(extent.Get(float(t))) for t in times])
    tolerance = 1e-5 * result.animation.bbox_diagonal()  # BakeSkinning skins in float32
    np.testing.assert_allclose(bounds[:, 0], baked.min(axis=1), rtol=0, atol=tolerance)
    np.testing.assert_allclose(bounds[:, 1], baked.max(axis=1), rtol=0, atol=tolerance)


def test_the_jobs_extents_from_warp_bound_the_baked_points(tmp_path):
    # The jobs hand the writer bounds from a Warp pass (reduce here; a USD input's decompose keeps
    # the input's layout and authors no SkelRoot extent); a result without them (above) gets the
    # writer's own. Both bound what BakeSkinning plays.
    from warpskin.pipeline import ReduceJob, reduce_file

    rig = write_usd(random_decomposition("chain"), tmp_path / "rig.usda")
    out = tmp_path / "reduced.usda"
    reduce_file(ReduceJob(input=str(rig), output=str(out), max_influences=1))
    times = random_decomposition("chain").animation.time_codes
    baked = baked_points(out, times)
    stage = Usd.Stage.Open(str(out))
    extent = UsdGeom.Boundable(stage.GetDefaultPrim()).GetExtentAttr()
    assert extent.GetTimeSamples() == times.tolist()
    bounds = np.stack([np.asarray(extent.Get(float(t))) for t in times])
    tolerance = 1e-5 * random_decomposition("chain").animation.bbox_diagonal()
    np.testing.assert_allclose(bounds[:, 0], baked.min(axis=1), rtol=0, atol=tolerance)
    np.testing.assert_allclose(bounds[:, 1], baked.max(axis=1), rtol=0, atol=tolerance)


def test_bounds_of_another_frame_count_are_refused():
    result = random_decomposition("free")
    with pytest.raises(ValueError, match="bounds"):
        author_skinned_stage(replace(result, bounds=np.zeros((2, 2, 3), np.float32)))


def test_skinned_bounds_match_the_reference_skinning(monkeypatch):
    # Bone by bone over chunks of frames: zero-weight slots, a bone in two slots of a vertex and
    # a chunk smaller than the frames change nothing against the frame-by-frame reference.
    rng = np.random.default_rng(3)
    skinning = random_skinning(rng.normal(size=(40, 3)), frame_count=7, bone_count=5, k=3, seed=3)
    skinning.indices[0] = [2, 2, 4]
    skinning.weights[0] = [0.25, 0.5, 0.25]
    expected = skinning.skin()
    for chunk_bytes in (usd_write.BOUNDS_CHUNK_BYTES, 24 * 40 * 3):  # all frames at once; 3 a chunk
        monkeypatch.setattr(usd_write, "BOUNDS_CHUNK_BYTES", chunk_bytes)
        bounds = usd_write.skinned_bounds(skinning)
        assert bounds.dtype == np.float32 and bounds.shape == (7, 2, 3)
        np.testing.assert_array_equal(bounds[:, 0], expected.min(axis=1).astype(np.float32))
        np.testing.assert_array_equal(bounds[:, 1], expected.max(axis=1).astype(np.float32))


def test_author_skinned_stage_is_in_memory_and_valid(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    stage, mesh = author_skinned_stage(random_decomposition("chain"))
    assert stage.GetRootLayer().anonymous and list(tmp_path.iterdir()) == []
    assert mesh.GetPath() == Sdf.Path("/synthetic/mesh") and mesh.IsA(UsdGeom.Mesh)
    assert UsdSkel.BindingAPI(mesh).GetSkeletonRel().GetTargets() == [Sdf.Path("/synthetic/Skeleton")]
    assert validation_errors(stage) == []


def test_report_figures_from_a_report_a_dict_or_none(tmp_path):
    result = random_decomposition("free")
    figures = result.report
    report = Report(e_rms=0.5, max_error=2.0, frame_e_rms=[0.4, 0.6], vertices=12, frames=5, bones=3,
                    max_influences=2, iterations=9, device="cuda:0", seconds=0.1)
    assert report_figures(report) == report.to_dict()
    assert report_figures(figures) == figures and report_figures(figures) is not figures
    assert report_figures(None) == {}
    with pytest.raises(TypeError):
        report_figures([("e_rms", 1.0)])
    for name, value, expected in (("typed", report, (0.5, 9, "cuda:0")), ("dict", figures, (0.25, 7, "cpu"))):
        result.report = value
        stage = Usd.Stage.Open(str(write_usd(result, tmp_path / f"{name}.usda")))
        root = stage.GetPrimAtPath("/synthetic")
        keys = ("warpskin:e_rms", "warpskin:iterations", "warpskin:device")
        assert tuple(root.GetAttribute(k).Get() for k in keys) == expected
    result.report = None  # a rig read from a file: nothing to write
    stage = Usd.Stage.Open(str(write_usd(result, tmp_path / "none.usda")))
    root = stage.GetPrimAtPath("/synthetic")
    assert not [a.GetName() for a in root.GetAttributes() if a.GetName().startswith("warpskin:")]


def test_write_usd_failure_leaves_no_file(tmp_path, monkeypatch):
    target = tmp_path / "rig.usdc"

    def broken(*args, **kwargs):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(usd_write, "author_report", broken)
    with pytest.raises(RuntimeError, match="disk on fire"):
        write_usd(random_decomposition("free"), target)
    assert list(tmp_path.iterdir()) == []


def test_write_usd_export_failure_keeps_old_output(tmp_path, monkeypatch):
    target = tmp_path / "rig.usda"
    target.write_text("previous run")

    def crash_after_writing(stage, out):
        with atomic_output(out) as tmp:
            stage.GetRootLayer().Export(str(tmp))
            assert tmp.exists()
            raise KeyboardInterrupt

    monkeypatch.setattr(usd_result, "export_stage", crash_after_writing)
    with pytest.raises(KeyboardInterrupt):
        write_usd(random_decomposition("free"), target)
    assert target.read_text() == "previous run"
    assert [p.name for p in tmp_path.iterdir()] == ["rig.usda"]


def test_write_usd_refuses_shear(tmp_path):
    result = random_decomposition("free")
    result.skinning.transforms[2, 1, 0, 1] += 0.3  # not rotation + translation any more
    with pytest.raises(ValueError, match="bone 1 at frame 2"):
        write_usd(result, tmp_path / "rig.usda")
    assert list(tmp_path.iterdir()) == []


def test_write_usd_refuses_overwriting_its_input(tmp_path):
    result = random_decomposition("free")
    source = write_animation(result.animation, tmp_path / "in.usdc")
    result.animation.source = str(source)
    with pytest.raises(OutputError, match="overwrite the input"):
        write_usd(result, source)


def test_validators_do_report_errors():
    # The checks above mean something only if the validators can fail.
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.Mesh.Define(stage, "/m").GetPrim().CreateRelationship("skel:skeleton")
    errors = validation_errors(stage)
    names = {e.split(":", 2)[1].split(".")[1] for e in errors}
    assert {"MissingUpAxisMetadata", "MissingMetersPerUnitMetadata", "MissingDefaultPrim"} <= names
    assert any("SkelBindingApiAppliedValidator" in e for e in errors)


def test_import_stays_light_and_warp_free():
    # pxr and trimesh load on first use; I/O never pulls in Warp, even when used.
    code = (
        "import sys, importlib, pkgutil, warpskin.io as io; "
        "assert not {'pxr', 'trimesh', 'warp'} & set(sys.modules); "
        "io.write_usd; assert 'pxr' in sys.modules and 'warp' not in sys.modules; "
        "names = [m.name for m in pkgutil.iter_modules(io.__path__, 'warpskin.io.')]; "
        "assert {'warpskin.io.usd_read', 'warpskin.io.usd_write', 'warpskin.io.usd_info'} <= set(names), names; "
        "[importlib.import_module(n) for n in names]; "
        "[getattr(io, n) for n in io.__all__]; "
        "assert 'warp' not in sys.modules, sorted(m for m in sys.modules if m.startswith('warp'))"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
    # Nor later, inside a function: no io module names Warp at all.
    folder = Path(warpskin.io.__file__).parent
    for source in folder.glob("*.py"):
        assert not re.search(r"^\s*(import|from)\s+warp\b", source.read_text(), re.MULTILINE), source.name
