"""Beyond rigid bones (issue 17): rigid, scaled and affine bones, rigid + R correctives, two-layer.

    python benchmarks/beyond.py [--data ../shared/data] [--out benchmarks/results/cpu_beyond] [--images docs/images]

On each sequence (horse_gallop, samba, dembones_bone), at the same bone count
(30 bones, K = 4, 30 iterations, seed 0):

* rigid: ``warpskin.decompose`` (what ``warpskin decompose`` runs);
* rigid + R correctives (R = 1, 5, 10): the same rigid fit plus
  ``fit_correctives`` (what ``--correctives R`` runs after it);
* scaled: ``decompose(..., bone_model="scaled")`` (``--scaled-bones``);
* affine (flex) bones: ``bone_model="affine"``: not writable to UsdSkel, so its
  E_RMS is warpskin's own reconstruction (numpy), marked as such;
* two-layer: ``warpskin.compress`` of the rigid rig, V = 50 virtual bones.

Every writable model is written to a temporary folder and its E_RMS is that
of ``UsdSkel.BakeSkinning`` of the file (:func:`warpskin.evaluate.evaluate`).
Storage is counted in floats as UsdSkel holds them: per frame and bone 7
(translation 3 + quaternion 4) for rigid bones, 10 with half scales (counted
as floats), 12 for an affine 3x4; weights K values + K indices per vertex
(two-layer: card(D) + card(A)); shapes 3 per stored offset plus one weight per
shape and frame (indices of sparse shapes counted too). Playback cost per
vertex and frame, counted: LBS blends K 3x4 matrices (24 K flops) and applies
one (18 flops); each corrective adds 6 flops (3 multiply-adds) and reads 3
floats; two-layer is LBS with 2 (virtual) bones plus a per-frame blend of V
transforms. Also measured: the seconds of OpenUSD's BakeSkinning of the file.
Pictures: error heat maps, rigid against rigid + 5 correctives, in ``--images``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from compare import machine  # noqa: E402

DATA = HERE.parents[1] / "shared" / "data"
SETS = ("horse_gallop", "samba", "dembones_bone")
BONES, K, ITERATIONS, VIRTUAL = 30, 4, 30, 50
RANKS = (1, 5, 10)


def baked(anim, path: Path) -> tuple[dict, "object"]:
    """E_RMS and max error of OpenUSD's skinning of ``path``, and the BakeSkinning seconds."""
    from warpskin.evaluate import evaluate

    start = time.perf_counter()
    ev = evaluate(anim, str(path))
    return {"e_rms": ev.e_rms, "max_error": ev.max_error, "bake_seconds": time.perf_counter() - start}, ev


def lbs_cost(k: int, ranks: int = 0) -> dict:
    return {"flops_per_vertex_frame": 24 * k + 18 + 6 * ranks, "floats_read_per_vertex_frame": 2 * k + 3 + 3 * ranks}


def run_sequence(name: str, data: Path, tmp: Path, images: Path | None) -> list[dict]:
    import warpskin
    from warpskin.io import validation_errors, write_two_layer, write_usd
    from warpskin.metrics import e_rms
    from warpskin.model import Decomposition
    from warpskin.ssdr.correctives import fit_correctives

    anim = warpskin.load_animation(data / f"{name}.usdc")
    n, t = anim.vertex_count, anim.frame_count
    weights_floats = 2 * K * n
    rows = []

    def row(model, result, seconds, path=None, bone_floats=7, extra=None):
        entry = {"sequence": name, "model": model, "vertices": n, "frames": t, "bones": BONES, "max_influences": K,
                 "solve_seconds": seconds, "animation_floats": bone_floats * BONES * t,
                 "weight_floats": weights_floats, "shape_floats": 0}  # fmt: skip
        entry.update(extra or {})
        if path is not None:
            figures, ev = baked(anim, path)
            entry.update(figures, written=True, validation_errors=len(validation_errors(path)),
                         report_e_rms=result.report.e_rms)  # fmt: skip
        else:
            entry.update(e_rms=result.report.e_rms, max_error=result.report.max_error, written=False)
            ev = None
        entry["total_floats"] = entry["animation_floats"] + entry["weight_floats"] + entry["shape_floats"]
        rows.append(entry)
        print(f"{name:14s} {model:18s} E_RMS {entry['e_rms']:.4f}  floats {entry['total_floats']:>9d}  "
              f"{seconds:.1f} s", flush=True)  # fmt: skip
        return ev

    start = time.perf_counter()
    rigid = warpskin.decompose(anim, BONES, max_influences=K, iterations=ITERATIONS)
    seconds = time.perf_counter() - start
    ev_rigid = row("rigid", rigid, seconds, write_usd(rigid, tmp / f"{name}_rigid.usdc"), extra=lbs_cost(K))
    ev_five = None
    for rank in RANKS:
        start = time.perf_counter()
        corrected = fit_correctives(rigid, rank)
        extra = lbs_cost(K, rank) | {"correctives": rank, "e_rms_lbs": corrected.report.e_rms_lbs}
        shapes = corrected.correctives
        sparse = sum(int(shapes.point_indices(s).size) for s in range(rank)
                     if shapes.point_indices(s).size < 0.75 * n)  # fmt: skip
        extra["shape_floats"] = shapes.floats() + sparse
        ev = row(f"rigid + {rank} correctives", corrected, time.perf_counter() - start,
                 write_usd(corrected, tmp / f"{name}_c{rank}.usdc"), extra=extra)  # fmt: skip
        if rank == 5:
            ev_five = ev
    start = time.perf_counter()
    scaled = warpskin.decompose(anim, BONES, max_influences=K, iterations=ITERATIONS, bone_model="scaled")
    row("scaled", scaled, time.perf_counter() - start, write_usd(scaled, tmp / f"{name}_scaled.usdc"),
        bone_floats=10, extra=lbs_cost(K))  # fmt: skip
    start = time.perf_counter()
    affine = warpskin.decompose(anim, BONES, max_influences=K, iterations=ITERATIONS, bone_model="affine")
    check = e_rms(anim.frames, affine.skinning.skin(), anim.bbox_diagonal())
    row("affine (not USD)", affine, time.perf_counter() - start, bone_floats=12,
        extra=lbs_cost(K) | {"numpy_e_rms": check})  # fmt: skip
    start = time.perf_counter()
    two_layer, tl_report = warpskin.compress(rigid.skinning, VIRTUAL, faces=(anim.face_counts, anim.face_indices))
    tl = Decomposition(anim, two_layer.skinning(), rigid.skeleton, tl_report, two_layer=two_layer)
    path = write_two_layer(tl, tmp / f"{name}_twolayer.usdc")
    row(f"two-layer V={VIRTUAL}", tl, time.perf_counter() - start, path,
        extra={"weight_floats": two_layer.card(), "virtual_bones": VIRTUAL,
               "flops_per_vertex_frame": 2 * 24 + 18 + (24 * int(np.count_nonzero(two_layer.dictionary))) / n,
               "floats_read_per_vertex_frame": 2 * 2 + 3})  # fmt: skip
    from warpskin.ssdr.correctives import fit_pose_space

    pose = fit_pose_space(rigid, 5, holdout=0.25).summary()
    rows.append({"sequence": name, "model": "pose-space 5 correctives (held-out last 25%)", "pose_space": pose})
    print(f"{name:14s} pose space: {json.dumps(pose)}", flush=True)
    if images is not None and ev_five is not None:
        picture(anim, ev_rigid, ev_five, images / f"beyond_{name}_correctives.png")
    return rows


def picture(anim, ev_rigid, ev_five, path: Path) -> None:
    from warpskin.animation import triangulate
    from warpskin.render import Panel, error_colormap, error_colors, render_mesh_panels

    vmax = max(float(np.percentile(ev_rigid.vertex_error, 99.0)), 0.01)
    panels = []
    for label, ev in (("rigid", ev_rigid), ("rigid + 5 correctives", ev_five)):
        extend = "max" if ev.vertex_error.max() > vmax else "neither"
        panels.append(Panel(colors=error_colors(ev.vertex_error, vmax), title=f"{label}: E_RMS {ev.e_rms:.3f}",
                            colorbar=(error_colormap(), 0.0, vmax, "per-vertex E_RMS", extend)))  # fmt: skip
    path.parent.mkdir(parents=True, exist_ok=True)
    render_mesh_panels(path, anim.rest, triangulate(anim.face_counts, anim.face_indices), panels,
                       up_axis=anim.up_axis, size=(1400, 600),
                       title=f"{anim.name}: {BONES} bones, K={K}, error from UsdSkel.BakeSkinning")  # fmt: skip
    print(f"wrote {path}")


def markdown(rows: list[dict]) -> str:
    lines = ["| sequence | model | E_RMS (baked) | x rigid | max error | animation floats | weight floats | "
             "shape floats | total floats | flops / vertex / frame | BakeSkinning s | solve s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    rigid = {r["sequence"]: r["e_rms"] for r in rows if r["model"] == "rigid"}
    pose = [r for r in rows if "pose_space" in r]
    rows = [r for r in rows if "pose_space" not in r]
    for r in rows:
        e = f"{r['e_rms']:.4f}" + ("" if r["written"] else " (numpy; not writable)")
        bake = f"{r['bake_seconds']:.2f}" if "bake_seconds" in r else "-"
        lines.append(f"| {r['sequence']} | {r['model']} | {e} | {r['e_rms'] / rigid[r['sequence']]:.2f} | "
                     f"{r['max_error']:.2f} | {r['animation_floats']} | {r['weight_floats']} | {r['shape_floats']} | "
                     f"{r['total_floats']} | {r['flops_per_vertex_frame']:.0f} | {bake} | {r['solve_seconds']:.1f} |")
    lines += ["", "Pose-space weights (ridge regression from the bones' rotations, 5 shapes fitted on the first 75% "
              "of the frames, judged on the last 25%; warpskin's own reconstruction):", "",
              "| sequence | held-out E_RMS, no correction | predicted weights | fitted weights (best) | "
              "training frames, predicted |", "|---|---|---|---|---|"]  # fmt: skip
    for r in pose:
        p = r["pose_space"]
        lines.append(f"| {r['sequence']} | {p['e_rms_test_lbs']:.4f} | {p['e_rms_test_predicted']:.4f} | "
                     f"{p['e_rms_test_fitted']:.4f} | {p['e_rms_train_predicted']:.4f} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DATA)
    parser.add_argument("--out", type=Path, default=HERE / "results" / "cpu_beyond")
    parser.add_argument("--images", type=Path, default=HERE.parent / "docs" / "images")
    parser.add_argument("--sets", nargs="+", default=list(SETS))
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.sets:
            rows += run_sequence(name, args.data, Path(tmp), args.images)
    args.out.mkdir(parents=True, exist_ok=True)
    settings = {"bones": BONES, "max_influences": K, "iterations": ITERATIONS, "virtual_bones": VIRTUAL}
    (args.out / "results.json").write_text(json.dumps({"machine": machine(), "settings": settings, "rows": rows},
                                                      indent=2) + "\n")  # fmt: skip
    table = markdown(rows)
    (args.out / "results.md").write_text(f"Machine: {machine()}\n\n{table}")
    print(table)


if __name__ == "__main__":
    main()
