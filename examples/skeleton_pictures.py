"""Extract skeletons and draw them over the rest mesh (the README's skeleton pictures).

    python examples/skeleton_pictures.py [--out docs/images] [--data ../shared/data]

For the creature sample, and for horse_gallop and samba when ``../shared/data``
is there: ``warpskin.extract_skeleton`` from the animation alone, then the same
animation decomposed with free bones at the joint count found (``warpskin.decompose``),
so that the price of a real hierarchy is visible. Prints one line per
sequence (joints, E_RMS with the skeleton and with free bones, the largest
change of a bone's length as a fraction of the rest bounding-box diagonal,
seconds) and writes ``skeleton_<name>.png``: per-vertex error beside the
dominant joints, with the joints and bones drawn.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import warpskin
from warpskin.animation import triangulate
from warpskin.evaluate import compare
from warpskin.render import render_error_and_bones

ROOT = Path(__file__).resolve().parents[1]


def skeleton_picture(path: Path, out: Path, size=(1200, 600)) -> dict:
    anim = warpskin.load_animation(path)
    start = time.perf_counter()
    rig = warpskin.extract_skeleton(anim)
    seconds = time.perf_counter() - start
    free = warpskin.decompose(anim, rig.report.joints, max_influences=rig.report.max_influences)
    recon = rig.skinning.skin()
    judged = compare(anim, recon, rig=rig)
    rows = np.arange(anim.vertex_count)
    dominant = rig.skinning.indices[rows, np.argmax(rig.skinning.weights, axis=1)]
    figures = {
        "sequence": path.stem,
        "vertices": anim.vertex_count,
        "frames": anim.frame_count,
        "start_bones": rig.report.start_bones,
        "joints": rig.report.joints,
        "e_rms_skeleton": rig.report.e_rms,
        "e_rms_free_bones": free.report.e_rms,
        "bone_length_change": rig.report.bone_length_change,
        "seconds": seconds,
        "free_bones_seconds": free.report.seconds,
    }
    render_error_and_bones(
        out / f"skeleton_{path.stem}.png",
        anim.rest,
        triangulate(anim.face_counts, anim.face_indices),
        judged.vertex_error,
        dominant,
        bone_count=rig.skeleton.joint_count,
        joints=rig.skeleton.bind_transforms[:, :3, 3],
        parents=rig.skeleton.parents,
        up_axis=anim.up_axis,
        size=size,
        title=(
            f"{path.stem}: {figures['joints']} joints from {figures['start_bones']}, "
            f"E_RMS {figures['e_rms_skeleton']:.3f} (free bones: {figures['e_rms_free_bones']:.3f})"
        ),
    )
    return figures


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "images")
    p.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    args = p.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    inputs = [ROOT / "usd_samples" / "creature.usdc"]
    inputs += [args.data / f"{n}.usdc" for n in ("horse_gallop", "samba") if (args.data / f"{n}.usdc").exists()]
    results = []
    for path in inputs:
        f = skeleton_picture(path, args.out)
        results.append(f)
        print(
            f"{f['sequence']}: {f['joints']} joints (from {f['start_bones']}), E_RMS {f['e_rms_skeleton']:.3f} "
            f"with the skeleton vs {f['e_rms_free_bones']:.3f} with {f['joints']} free bones, bone length change "
            f"{100 * f['bone_length_change']:.2f}% of the diagonal, {f['seconds']:.1f} s",
            flush=True,
        )
    (args.out / "skeleton_figures.json").write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
