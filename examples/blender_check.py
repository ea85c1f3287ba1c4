"""Does Blender's USD importer play warpskin's output? A local check (bpy is not a requirement).

    pip download bpy && pip install --no-deps --target /tmp/bpy_site bpy-*.whl
    PYTHONPATH=/tmp/bpy_site:. python examples/blender_check.py OUT.usda --mesh /World/Char/Geo/body

Imports OUT with ``bpy.ops.wm.usd_import``, reports the armatures and the
meshes carrying an Armature modifier, then evaluates the mesh (modifiers
applied) at every frame and compares it with OpenUSD's own skinning of OUT
(``warpskin.io.bake_points``). Blender converts axes and units on import,
so the frames are compared after one similarity transform (rotation,
uniform scale, translation) fitted on the first frame: what is left is how
differently Blender plays the animation. Prints one line per finding and
exits 1 when the importer gives no armature or modifier, or the error is
above ``--tolerance`` (as E_RMS: 1000 x RMS / rest diagonal).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def blender_frames(path: str, times) -> tuple[list[str], list[str], dict[str, np.ndarray]]:
    """(armature names, names of meshes with an Armature modifier, {mesh name: points [T, N, 3]})."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=path)
    scene = bpy.context.scene
    armatures = [o.name for o in scene.objects if o.type == "ARMATURE"]
    skinned = [o for o in scene.objects if o.type == "MESH" and any(m.type == "ARMATURE" for m in o.modifiers)]
    frames: dict[str, list] = {o.name: [] for o in skinned}
    for t in times:
        scene.frame_set(int(round(t)))
        depsgraph = bpy.context.evaluated_depsgraph_get()
        for o in skinned:
            evaluated = o.evaluated_get(depsgraph)
            mesh = evaluated.to_mesh()
            world = evaluated.matrix_world
            frames[o.name].append([list(world @ v.co) for v in mesh.vertices])
            evaluated.to_mesh_clear()
    return armatures, [o.name for o in skinned], {k: np.asarray(v, dtype=np.float64) for k, v in frames.items()}


def similarity(a: np.ndarray, b: np.ndarray):
    """Scale s, rotation R, translation t with ``s R a + t ≈ b`` (Umeyama)."""
    ma, mb = a.mean(0), b.mean(0)
    u, d, vt = np.linalg.svd((b - mb).T @ (a - ma))
    sign = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    rotation = u @ sign @ vt
    scale = float((d * np.diag(sign)).sum() / ((a - ma) ** 2).sum())
    return scale, rotation, mb - scale * rotation @ ma


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("result", help="a UsdSkel asset (warpskin's output)")
    parser.add_argument("--mesh", required=True, help="prim path of the skinned mesh to compare")
    parser.add_argument("--tolerance", type=float, default=1.0, help="largest E_RMS allowed (default 1.0)")
    args = parser.parse_args(argv)

    from warpskin.io import bake_points

    times, usd = bake_points(args.result, mesh=args.mesh)
    armatures, skinned, frames = blender_frames(args.result, times)
    print(f"blender: {len(armatures)} armature(s) {armatures}; meshes with an Armature modifier: {skinned}")
    name = args.mesh.rsplit("/", 1)[-1]
    match = [k for k in frames if k == name or k.startswith(name)]
    if not armatures or not match:
        print(f"blender: no armature, or no Armature modifier on {name}")
        return 1
    ours = frames[match[0]]
    if ours.shape[1] != usd.shape[1]:
        print(f"blender: {ours.shape[1]} vertices against {usd.shape[1]} in USD (the importer split or merged some)")
        return 1
    scale, rotation, shift = similarity(ours[0], usd[0])
    mapped = scale * ours @ rotation.T + shift
    diag = float(np.linalg.norm(np.ptp(usd[0], axis=0)))
    frame_e = 1000 * np.sqrt(((mapped - usd) ** 2).sum(axis=2).mean(axis=1) / 3) / diag
    e_rms = 1000 * np.sqrt(((mapped - usd) ** 2).mean()) / diag
    print(f"blender: {len(times)} frames of {usd.shape[1]} vertices; E_RMS against OpenUSD's skinning {e_rms:.4f} "
          f"(worst frame {frame_e.max():.4f}); import scale {scale:.4g}")  # fmt: skip
    return 0 if e_rms <= args.tolerance else 1


if __name__ == "__main__":
    sys.exit(main())
