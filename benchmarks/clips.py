"""Several takes and fixed lengths on horse_gallop (issue 16), every E_RMS from OpenUSD's
skinning (``UsdSkel.BakeSkinning``) of the file warpskin wrote.

1. One decomposition of the whole sequence (48 frames) at B bones.
2. The sequence cut into two takes (frames 0-23 and 24-47, each on its own
   timeline from 0), decomposed together (``warpskin decompose A B``): each
   take's E_RMS, its variant selected, against its own frames.
3. ``--skeleton`` and ``--skeleton --fixed-lengths``: E_RMS, and from the
   written SkelAnimation the largest change over time of a non-root joint's
   offset from its parent (its local translation), as a fraction of the
   skeleton's joint extent (the bounding-box diagonal of the rest joints),
   plus the largest bone-length change (parent-child joint distance).

    python benchmarks/clips.py              # writes benchmarks/results/cpu_clips/
"""

from __future__ import annotations

import sys
import argparse
import json
import platform
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # this checkout's warpskin, not an installed copy
DATA = HERE.parents[1] / "shared" / "data"


def joint_motion(path: Path) -> dict:
    """Local translations of the written skeleton over time: how much they drift."""
    from pxr import Usd, UsdSkel

    stage = Usd.Stage.Open(str(path))
    skel = next(UsdSkel.Skeleton(p) for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton))
    query = UsdSkel.Cache().GetSkelQuery(skel)
    anim = query.GetAnimQuery()
    parents = np.asarray(query.GetTopology().GetParentIndices())
    times = anim.GetJointTransformTimeSamples()
    local = np.stack([np.asarray(anim.ComputeJointLocalTransforms(t), dtype=float) for t in times])
    world = np.stack([np.asarray(query.ComputeJointSkelTransforms(t), dtype=float) for t in times])
    rest = np.asarray(skel.GetBindTransformsAttr().Get(), dtype=float)[:, 3, :3]
    extent = float(np.linalg.norm(np.ptp(rest, axis=0)))
    child = np.flatnonzero(parents >= 0)
    offset = local[:, child, 3, :3]
    drift = float(np.abs(offset - offset[:1]).max()) if child.size else 0.0
    joints = world[:, :, 3, :3]
    length = np.linalg.norm(joints[:, child] - joints[:, parents[child]], axis=2)
    rest_length = np.linalg.norm(rest[child] - rest[parents[child]], axis=1)
    return {
        "joints": int(parents.size),
        "joint_extent": extent,
        "offset_change_per_mille": 1000.0 * drift / extent,
        "bone_length_change_percent": 100.0 * float(np.abs(length - rest_length).max()) / extent,
    }


def run(job, anim_of_clip: dict) -> dict:
    """Run one decompose job; E_RMS of each take (or of the whole) from BakeSkinning of OUT."""
    from warpskin.io import bake_points
    from warpskin.metrics import reconstruction_error
    from warpskin.pipeline import decompose_file

    start = time.perf_counter()
    report = decompose_file(job)
    seconds = time.perf_counter() - start
    row = {"seconds": seconds, "solve_seconds": report.solve_seconds, "bones": report.bones,
           "iterations": report.iterations, "reported_e_rms": report.e_rms}  # fmt: skip
    for name, anim in anim_of_clip.items():
        codes, points = bake_points(job.output, clip=name)
        assert np.array_equal(codes, anim.time_codes), (codes, anim.time_codes)
        row[f"e_rms_{name or 'all'}"] = reconstruction_error(anim.frames, points, anim.bbox_diagonal()).e_rms
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, default=DATA)
    p.add_argument("--bones", type=int, default=30)
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", type=Path, default=HERE / "results" / "cpu_clips")
    args = p.parse_args()

    from warpskin.io import load_animation, write_animation
    from warpskin.pipeline import DecomposeJob

    source = args.data / "horse_gallop.usdc"
    anim = load_animation(source)
    tmp = Path(tempfile.mkdtemp(prefix="warpskin_clips_"))
    half = anim.frame_count // 2
    takes = {
        "gallop_a": replace(anim, frames=anim.frames[:half], time_codes=np.arange(half, dtype=float)),
        "gallop_b": replace(anim, frames=anim.frames[half:], time_codes=np.arange(anim.frame_count - half, dtype=float)),
    }  # fmt: skip
    paths = [write_animation(take, tmp / f"{name}.usdc") for name, take in takes.items()]
    common = dict(bones=args.bones, device=args.device, seed=0)
    rows = {}
    rows["whole"] = run(DecomposeJob(input=str(source), output=str(tmp / "whole.usdc"), **common), {None: anim})
    rows["two_takes"] = run(DecomposeJob(input=tuple(map(str, paths)), output=str(tmp / "takes.usdc"), **common), takes)
    for name, fixed in (("skeleton", False), ("skeleton_fixed_lengths", True)):
        out = tmp / f"{name}.usdc"
        job = DecomposeJob(input=str(source), output=str(out), skeleton=True, fixed_lengths=fixed, device=args.device)
        rows[name] = run(job, {None: anim}) | joint_motion(out)
    whole = rows["whole"]["e_rms_all"]
    summary = {
        "take_ratios": {name: rows["two_takes"][f"e_rms_{name}"] / whole for name in takes},
        "fixed_over_free_skeleton": rows["skeleton_fixed_lengths"]["e_rms_all"] / rows["skeleton"]["e_rms_all"],
    }
    machine = f"{platform.processor() or platform.machine()}, {platform.system()}, device {args.device}"
    try:
        model = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
        machine = f"{model}, {len(__import__('os').sched_getaffinity(0))} cores, device {args.device}"
    except (OSError, StopIteration):
        pass
    result = {"machine": machine, "sequence": "horse_gallop", "bones": args.bones, "rows": rows, "summary": summary}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [
        f"# Several takes and fixed lengths, horse_gallop ({machine})", "",
        "Every E_RMS from UsdSkel.BakeSkinning of the written file. `python benchmarks/clips.py`.", "",
        "| run | E_RMS | seconds | joints | offset change (per mille of joint extent) | bone length change (% of extent) |",
        "|---|---|---|---|---|---|",
    ]  # fmt: skip
    w = rows["whole"]
    lines.append(f"| whole sequence, {args.bones} bones | {w['e_rms_all']:.4f} | {w['seconds']:.2f} | | | |")
    t = rows["two_takes"]
    for name in takes:
        lines.append(f"| two takes together: {name} | {t[f'e_rms_{name}']:.4f} ({t[f'e_rms_{name}'] / whole:.3f}x whole)"
                     f" | {t['seconds']:.2f} | | | |")  # fmt: skip
    for name in ("skeleton", "skeleton_fixed_lengths"):
        r = rows[name]
        lines.append(f"| `--{name.replace('_', ' --').replace('skeleton --fixed --lengths', 'skeleton --fixed-lengths')}` "
                     f"| {r['e_rms_all']:.4f} | {r['seconds']:.2f} | {r['joints']} | {r['offset_change_per_mille']:.4f} "
                     f"| {r['bone_length_change_percent']:.3f} |")  # fmt: skip
    lines += ["", f"Fixed lengths cost {summary['fixed_over_free_skeleton']:.3f}x the E_RMS of free lengths."]
    (args.out / "results.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
