"""Does Blender's USD importer play warpskin's production output as OpenUSD does? Writes the answer to a file.

    pip install --target /tmp/bpy-site bpy
    PYTHONPATH=/tmp/bpy-site:. python examples/blender_production.py --out benchmarks/results/blender_production

Builds the production stage of ``warpskin.synthetic.production`` around the
synthetic creature (body and clothes deforming, a crate with static points
under an animated ``Props`` Xform), decomposes it in three layouts:

* ``shared joint`` (default): the crate is one joint of the shared skeleton;
* ``shared joint, --layer``: the same as a layer over IN;
* ``shared joint, compensating op`` (an experiment): the default output with an op on the
  crate that cancels its parent's motion (Blender drops it: see :func:`compensate`);
* ``--rigid-skeletons``: the crate bound to its own one-joint Skeleton under ``Props``;
* ``two takes``: two stages of the asset (frames 0-4 and 5-9, other root motion) as takes,
  compared on the default take (walk; its root motion in the ``clip`` variant);

and, for every mesh of every output, measures (E_RMS, per mille of the rest
diagonal) OpenUSD's skinning of OUT against IN's world points, and Blender's
playback (``bpy.ops.wm.usd_import``, Armature modifier evaluated per frame)
against OpenUSD's skinning, after the one similarity transform Blender's
axis and unit conversion introduces (see ``examples/blender_check.py``).
Writes ``results.json`` and ``results.md`` under ``--out``; exits 1 when a
layout the README says plays right in Blender does not.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from blender_check import blender_frames, similarity  # noqa: E402

MESHES = ("/World/Char/Geo/body", "/World/Char/Geo/clothes", "/World/Char/Geo/Props/crate")
LAYOUTS = {"shared joint": {}, "shared joint, --layer": {"layer": True},
           "shared joint, compensating op": {"compensate": True}, "--rigid-skeletons": {"rigid_skeletons": True},
           "two takes (walk, the default variant)": {"takes": True}}
#: Blender plays a mesh right when its E_RMS against OpenUSD's skinning is below this.
TOLERANCE = 0.01


def input_world(source: Path, mesh: str, times) -> np.ndarray:
    """IN's world points of ``mesh`` at ``times`` (deforming or rigid), [T, N, 3]."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(source))
    prim = stage.GetPrimAtPath(mesh)
    points = UsdGeom.Mesh(prim).GetPointsAttr()
    cache, out = UsdGeom.XformCache(), []
    for t in times:
        code = Usd.TimeCode(float(t))
        cache.SetTime(code)
        m = np.array(cache.GetLocalToWorldTransform(prim))
        local = np.asarray(points.Get(code), np.float64)
        out.append(local @ m[:3, :3] + m[3, :3])
    return np.stack(out)


def compensate(path: Path, mesh: str) -> None:
    """An experiment, not a layout warpskin writes: give the rigid mesh its own time-sampled op that
    cancels its parent's motion, ``local(t) = G R(t) inverse(P(t))`` (row convention: G its
    geomBindTransform, R the SkelRoot's world, P its parent's), so that its world transform sits
    still in the SkelRoot's space. UsdSkel ignores a skinned mesh's own transform (nothing
    changes there); the question is whether Blender then stops applying the parent's motion."""
    from pxr import Usd, UsdGeom, UsdSkel

    stage = Usd.Stage.Open(str(path))
    prim = stage.GetPrimAtPath(mesh)
    root = UsdSkel.Root.Find(prim).GetPrim()
    bind = UsdSkel.BindingAPI(prim).GetGeomBindTransformAttr().Get()
    cache, values = UsdGeom.XformCache(), []
    for t in range(int(stage.GetStartTimeCode()), int(stage.GetEndTimeCode()) + 1):
        cache.SetTime(Usd.TimeCode(t))
        values.append((t, bind * cache.GetLocalToWorldTransform(root) * cache.GetParentToWorldTransform(prim).GetInverse()))
    xformable = UsdGeom.Xformable(prim)
    xformable.ClearXformOpOrder()
    op = xformable.AddTransformOp(opSuffix="compensate")
    for t, value in values:
        op.Set(value, Usd.TimeCode(t))
    stage.GetRootLayer().Save()


def e_rms(a: np.ndarray, b: np.ndarray, diagonal: float) -> float:
    return float(1000.0 * np.sqrt(((a - b) ** 2).mean()) / diagonal)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="benchmarks/results/blender_production", help="folder for results.json/.md")
    parser.add_argument("--bones", type=int, default=10)
    args = parser.parse_args(argv)

    import bpy

    from warpskin import synthetic
    from warpskin.io import bake_points
    from warpskin.pipeline import DecomposeJob, decompose_file
    from warpskin.synthetic.production import production_stage

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        anim, _, _ = synthetic.creature(frames=10)
        shot = production_stage(anim, Path(tmp) / "shot.usda")
        walk = production_stage(replace(anim, frames=anim.frames[:5], time_codes=np.arange(5.0)),
                                Path(tmp) / "walk.usda", root_motion=0.5)  # fmt: skip
        run = production_stage(replace(anim, frames=anim.frames[5:], time_codes=np.arange(5.0)),
                               Path(tmp) / "run.usda", root_motion=1.5)  # fmt: skip
        for n, (layout, options) in enumerate(LAYOUTS.items()):
            out = Path(tmp) / f"layout_{n}.usda"
            options = dict(options)
            edit = options.pop("compensate", False)
            inputs = (str(walk), str(run)) if options.pop("takes", False) else str(shot)
            source = walk if isinstance(inputs, tuple) else shot
            report = decompose_file(DecomposeJob(inputs, str(out), bones=args.bones, iterations=8, **options))
            if edit:
                compensate(out, MESHES[2])
            for mesh in MESHES:
                times, usd = bake_points(out, mesh=mesh)
                reference = input_world(source, mesh, times)
                diagonal = float(np.linalg.norm(np.ptp(reference[0], axis=0)))
                armatures, skinned, frames = blender_frames(str(out), times)
                name = mesh.rsplit("/", 1)[-1]
                ours = frames.get(name)
                row = {"layout": layout, "mesh": mesh, "report_e_rms": report.e_rms,
                       "usd_vs_input": e_rms(usd, reference, diagonal), "armatures": armatures,
                       "armature_modifier": name in skinned}  # fmt: skip
                if ours is not None and ours.shape == usd.shape:
                    scale, rotation, shift = similarity(ours[0], usd[0])
                    mapped = scale * ours @ rotation.T + shift
                    row["blender_vs_usd"] = e_rms(mapped, usd, diagonal)
                    row["blender_vs_usd_worst_frame"] = max(e_rms(mapped[f], usd[f], diagonal) for f in range(len(times)))
                else:
                    row["blender_vs_usd"] = None
                rows.append(row)
                print(f"{layout:24s} {mesh:30s} OpenUSD vs IN {row['usd_vs_input']:.4f}  "
                      f"Blender vs OpenUSD {row['blender_vs_usd'] if row['blender_vs_usd'] is not None else 'n/a'}")

    folder = Path(args.out)
    folder.mkdir(parents=True, exist_ok=True)
    meta = {"blender": bpy.app.version_string, "bones": args.bones, "tolerance": TOLERANCE,
            "command": "PYTHONPATH=/tmp/bpy-site:. python examples/blender_production.py"}  # fmt: skip
    (folder / "results.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2) + "\n")
    lines = [f"# Blender {meta['blender']} USD import against OpenUSD's skinning (production stage, synthetic creature)",
             "", f"Command: `{meta['command']}`. E_RMS per mille of each mesh's rest diagonal; Blender's frames are",
             "compared after one similarity fitted on frame 0 (its axis/unit conversion).", "",
             "| layout | mesh | OpenUSD vs IN | Blender vs OpenUSD (worst frame) | armatures |", "|---|---|---|---|---|"]
    for r in rows:
        b = "n/a" if r["blender_vs_usd"] is None else f"{r['blender_vs_usd']:.4f} ({r['blender_vs_usd_worst_frame']:.4f})"
        lines.append(f"| {r['layout']} | `{r['mesh']}` | {r['usd_vs_input']:.4f} | {b} | {len(r['armatures'])} |")
    (folder / "results.md").write_text("\n".join(lines) + "\n")
    # The claim the README makes: --rigid-skeletons plays every mesh right in Blender.
    bad = [r for r in rows if r["layout"] == "--rigid-skeletons"
           and (r["blender_vs_usd"] is None or r["blender_vs_usd"] > TOLERANCE)]  # fmt: skip
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
