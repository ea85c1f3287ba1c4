"""Write the small synthetic samples: plain animated UsdGeom meshes and one UsdSkel rig.

    python examples/make_samples.py [--out usd_samples]

Writes ``tube.usdc`` and ``creature.usdc`` (from :mod:`warpskin.synthetic`,
seed 0), ``creature_dense.usdc`` (the creature as a UsdSkel asset with dense,
8-influence weights: the input of ``warpskin reduce`` / ``compress``) and a
``README.md`` listing them. Each stage has ``/<name>`` (Xform,
defaultPrim) holding ``/<name>/mesh``: the rest pose as the default
``points``, one time sample per frame. The script reads every file back and
checks it against the generator's frames, so it doubles as a smoke test.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from pxr import Gf, Usd, UsdGeom, Vt

from warpskin import synthetic
from warpskin.animation import MeshAnimation

#: The samples: file stem -> generator call.
SAMPLES = {
    "tube": lambda: synthetic.tube(seed=0),
    "creature": lambda: synthetic.creature(seed=0),
}

#: Keep every sample small enough to sit in the repository.
SIZE_LIMIT = 1 << 20

#: Dense-weight rig sample: influences per vertex and the falloff width (model units).
DENSE_INFLUENCES = 8
DENSE_FALLOFF = 4.0


def dense_creature(influences: int = DENSE_INFLUENCES, falloff: float = DENSE_FALLOFF):
    """The creature's skeleton and motion with dense, artist-style weights.

    Every bone is the segment from its joint to each child joint (a leaf:
    half its parent bone's length on along the same direction); a vertex's raw
    weight for a bone is ``exp(-(d / falloff)^2)`` of its distance d to that
    segment; the ``influences`` largest are kept (those above 0.1 % of the
    total), renormalised. The frames
    are this rig's own LBS, so the sample is an exact UsdSkel rig.

    Returns:
        A :class:`warpskin.model.Decomposition` (animation, skinning, skeleton).
    """
    from warpskin.model import Decomposition, Skinning

    anim, truth, skeleton = synthetic.creature(seed=0)
    joints = skeleton.bind_transforms[:, :3, 3]
    parents = np.asarray(skeleton.parents)
    starts, ends, owner = [], [], []
    for j in range(skeleton.joint_count):
        children = np.flatnonzero(parents == j)
        if children.size:
            tips = joints[children]
        else:
            p = parents[j]
            tips = (joints[j] + 0.5 * (joints[j] - joints[p]))[None] if p >= 0 else joints[j][None]
        starts += [joints[j]] * len(tips)
        ends += list(tips)
        owner += [j] * len(tips)
    a, b, owner = np.array(starts), np.array(ends), np.array(owner)
    ab = b - a
    t = np.clip(((anim.rest[:, None] - a[None]) * ab[None]).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12)[None], 0, 1)
    dist = np.linalg.norm(anim.rest[:, None] - (a[None] + t[..., None] * ab[None]), axis=-1)
    nearest = np.full((anim.vertex_count, skeleton.joint_count), np.inf)
    for j in range(skeleton.joint_count):
        nearest[:, j] = dist[:, owner == j].min(axis=1)
    raw = np.exp(-((nearest / falloff) ** 2))
    order = np.argsort(-raw, axis=1, kind="stable")[:, :influences]
    weights = np.take_along_axis(raw, order, axis=1)
    weights /= weights.sum(axis=1, keepdims=True)
    # Negligible influences (below 0.1 %) are dropped, as a painted rig would not have them.
    weights = np.where(weights >= 1e-3, weights, 0.0)
    weights /= weights.sum(axis=1, keepdims=True)
    skinning = Skinning(anim.rest, np.where(weights > 0, order, 0).astype(np.int32), weights, truth.transforms)
    anim.frames = skinning.skin().astype(np.float32)
    anim.name = "creature_dense"
    anim.source = "warpskin.synthetic.creature (dense weights)"
    return Decomposition(anim, skinning, skeleton, {})


def _check_skinned(path: Path, rig) -> None:
    """Read a written rig back through UsdSkel and compare its points; raise AssertionError on a mismatch."""
    from warpskin.io.skinned import bake_points, load_skinned

    diag = rig.animation.bbox_diagonal()
    back = load_skinned(path)
    same = np.allclose(back.skinning.dense_weights(), rig.skinning.dense_weights(), atol=1e-6)
    assert same, f"{path}: weights differ"
    _, baked = bake_points(path, rig.animation.time_codes)
    assert np.allclose(baked, rig.animation.frames, atol=1e-5 * diag), f"{path}: UsdSkel's skinning differs"


def _write_animation_fallback(anim: MeshAnimation, path: str | Path) -> None:
    """Same layout as ``warpskin.io.write_animation``, with pxr directly (used when that is missing)."""
    stage = Usd.Stage.CreateInMemory()
    stage.SetTimeCodesPerSecond(anim.time_codes_per_second)
    stage.SetFramesPerSecond(anim.time_codes_per_second)
    stage.SetStartTimeCode(float(anim.time_codes[0]))
    stage.SetEndTimeCode(float(anim.time_codes[-1]))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if anim.up_axis == "Y" else UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, anim.meters_per_unit)
    root = UsdGeom.Xform.Define(stage, f"/{anim.name}")
    stage.SetDefaultPrim(root.GetPrim())
    mesh = UsdGeom.Mesh.Define(stage, root.GetPath().AppendChild("mesh"))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(anim.face_counts))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(anim.face_indices))

    def extent(points: np.ndarray) -> Vt.Vec3fArray:
        return Vt.Vec3fArray([Gf.Vec3f(*map(float, points.min(0))), Gf.Vec3f(*map(float, points.max(0)))])

    points = mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(anim.rest.astype(np.float32)))
    extents = mesh.CreateExtentAttr(extent(anim.rest))
    for time, frame in zip(anim.time_codes, anim.frames):
        points.Set(Vt.Vec3fArray.FromNumpy(frame), Usd.TimeCode(float(time)))
        extents.Set(extent(frame), Usd.TimeCode(float(time)))
    stage.GetRootLayer().Export(str(path))


def _writer():
    """``warpskin.io.write_animation`` if the package has it, else the fallback; and its name."""
    try:
        from warpskin.io import write_animation  # type: ignore[attr-defined]

        return write_animation, "warpskin.io.write_animation"
    except ImportError:
        pass
    try:
        from warpskin.io.usd_write import write_animation

        return write_animation, "warpskin.io.usd_write.write_animation"
    except ImportError:
        return _write_animation_fallback, "the script's own pxr fallback"


def _check(path: Path, anim: MeshAnimation) -> None:
    """Read ``path`` back and compare it with the animation; raise AssertionError on a mismatch."""
    stage = Usd.Stage.Open(str(path))
    default = stage.GetDefaultPrim()
    assert default and default.GetName() == anim.name, f"{path}: defaultPrim is not /{anim.name}"
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(f"/{anim.name}/mesh"))
    assert mesh, f"{path}: no mesh at /{anim.name}/mesh"
    attr = mesh.GetPointsAttr()
    assert attr.GetNumTimeSamples() == anim.frame_count, f"{path}: {attr.GetNumTimeSamples()} time samples"
    rest = np.asarray(attr.Get(Usd.TimeCode.Default()))
    assert np.allclose(rest, anim.rest, atol=1e-5 * anim.bbox_diagonal()), f"{path}: default points != rest pose"
    for time, frame in zip(anim.time_codes, anim.frames):
        assert np.array_equal(np.asarray(attr.Get(Usd.TimeCode(float(time)))), frame), f"{path}: frame {time:g} differs"
    assert np.array_equal(np.asarray(mesh.GetFaceVertexIndicesAttr().Get()), anim.face_indices), f"{path}: faces differ"
    assert stage.GetTimeCodesPerSecond() == anim.time_codes_per_second
    assert UsdGeom.GetStageUpAxis(stage) == anim.up_axis
    assert UsdGeom.GetStageMetersPerUnit(stage) == anim.meters_per_unit


def _readme(rows: list[dict], writer: str, dense: dict) -> str:
    lines = [
        "# usd_samples",
        "",
        "Small animated meshes for tests, demos and the CLI, generated by",
        "`python examples/make_samples.py` from the ground-truth LBS rigs in",
        "`warpskin/synthetic.py` (seed 0); rerun the script to rebuild them rather",
        "than editing the files.",
        "",
        "The animations below are plain animated UsdGeom meshes: `/<name>` (Xform, defaultPrim)",
        "holding `/<name>/mesh`, the rest pose as the default `points` and one",
        "time sample per frame (time codes 0..T-1, 24 per second, Y up,",
        "metersPerUnit 0.01). The rest pose is not one of the frames.",
        "",
        "| file | vertices | frames | bones (true rig) | influences used / slots | faces | size |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| `{r['file']}` | {r['vertices']} | {r['frames']} | {r['bones']} | {r['influences']} "
            f"| {r['faces']} {r['face_kind']} | {r['size'] / 1024:.0f} KiB |"
        )
    lines += [
        "",
        "- `tube.usdc`: `synthetic.tube()`, an open cylinder along X bent by a",
        "  4-bone chain, smooth 2-bone weights across the joints.",
        "- `creature.usdc`: `synthetic.creature()`, a four-legged creature",
        "  galloping on the spot (14-bone tree: spine, chest, neck, head, two",
        "  segments per leg, two tail bones), 8 separate capsules overlapping at",
        "  the joints, weights blended near the joints and rigid elsewhere.",
        "",
        "The true rig (weights, transforms, skeleton) is not stored: call the",
        "generator to get it.",
        "",
        f"Written with {writer}.",
        "",
        "## Skinned sample (input of `warpskin reduce` and `warpskin compress`)",
        "",
        "| file | vertices | frames | joints | influences per vertex | size |",
        "|---|---|---|---|---|---|",
        f"| `{dense['file']}` | {dense['vertices']} | {dense['frames']} | {dense['bones']} | {dense['influences']} "
        f"| {dense['size'] / 1024:.0f} KiB |",
        "",
        "- `creature_dense.usdc`: a UsdSkel asset (SkelRoot, Skeleton, SkelAnimation,",
        "  skinned mesh; written by `warpskin.io.write_usd`): the creature's",
        "  14-joint skeleton and gallop with dense artist-style weights, each",
        f"  vertex on its {DENSE_INFLUENCES} nearest bones with a Gaussian falloff of its distance to",
        f"  the bone segments (width {DENSE_FALLOFF:g} units), those below 0.1 % dropped, renormalised",
        "  (`make_samples.dense_creature()`). Its own skinned points are the",
        "  reference that `reduce` and `compress` report E_RMS against.",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="usd_samples", help="output folder (default: usd_samples)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write, writer = _writer()
    print(f"writer: {writer}")
    rows = []
    for stem, make in SAMPLES.items():
        anim, skinning, _ = make()
        path = out / f"{stem}.usdc"
        write(anim, path)
        _check(path, anim)
        size = path.stat().st_size
        uniform = anim.face_counts.min() == anim.face_counts.max()
        face_kind = {3: "triangles", 4: "quads"}.get(int(anim.face_counts.max()), "polygons") if uniform else "polygons"
        row = {
            "file": path.name,
            "vertices": anim.vertex_count,
            "frames": anim.frame_count,
            "bones": skinning.bone_count,
            "influences": f"{int((skinning.weights > 0).sum(axis=1).max())} / {skinning.max_influences}",
            "faces": anim.face_count,
            "face_kind": face_kind,
            "size": size,
        }
        rows.append(row)
        print(
            f"{path}: {row['vertices']} vertices, {row['frames']} frames, {row['bones']} bones, "
            f"{row['faces']} {row['face_kind']}, {size / 1024:.0f} KiB"
        )
        if size > SIZE_LIMIT:
            print(f"error: {path} is larger than {SIZE_LIMIT // 1024} KiB", file=sys.stderr)
            return 1
    from warpskin.io import write_usd

    rig = dense_creature()
    path = out / "creature_dense.usdc"
    write_usd(rig, path)
    _check_skinned(path, rig)
    nonzero = (rig.skinning.weights > 0).sum(axis=1)
    dense_row = {
        "file": path.name,
        "vertices": rig.animation.vertex_count,
        "frames": rig.animation.frame_count,
        "bones": rig.skinning.bone_count,
        "influences": f"{nonzero.mean():.1f} mean, {nonzero.max()} max",
        "size": path.stat().st_size,
    }
    print(f"{path}: UsdSkel rig, {dense_row['bones']} joints, {dense_row['influences']} influences, "
          f"{dense_row['size'] / 1024:.0f} KiB")
    if dense_row["size"] > SIZE_LIMIT:
        print(f"error: {path} is larger than {SIZE_LIMIT // 1024} KiB", file=sys.stderr)
        return 1
    (out / "README.md").write_text(_readme(rows, writer, dense_row))
    print(f"{out / 'README.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
