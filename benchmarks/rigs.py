"""Existing rigs on horse_gallop (issue 15): one command, every E_RMS from UsdSkel.BakeSkinning.

    python benchmarks/rigs.py [--data ../shared/data] [--out benchmarks/results/cpu_rigs]

RIGs (written to a temporary folder, never into the repository):

* Dem Bones' rig: ``py_dem_bones.solve_skinning`` (30 bones, K=4, 30
  iterations) on horse_gallop, written to UsdSkel by :func:`dem_bones_rig`.
* warpskin's own rig: ``warpskin decompose --skeleton``.

Each is then given to ``warpskin decompose`` (the whole command, timed) with
``--skeleton-from`` (weights only), ``--weights-from`` (motion only) and
``--skeleton-from --add-bones 10``; every file written is re-skinned by
OpenUSD (:func:`warpskin.evaluate.evaluate`) and its joints compared with the
RIG's (tokens, bind and rest transforms, every time code's animation values).
Writes ``results.json`` and ``results.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def dem_bones_rig(anim_path: Path, out: Path, bones: int = 30, k: int = 4, iterations: int = 30) -> float:
    """Dem Bones on the animation, written as a UsdSkel rig (free bones at their weighted centroids);
    returns Dem Bones' compute seconds."""
    import py_dem_bones as pdb

    from warpskin.io import load_animation, write_usd
    from warpskin.model import Decomposition, Skeleton, Skinning
    from warpskin.ssdr.solver import bone_centers

    anim = load_animation(anim_path)
    faces = np.split(anim.face_indices, np.cumsum(anim.face_counts)[:-1])
    start = time.perf_counter()
    result = pdb.solve_skinning(anim.rest.astype(np.float64), anim.frames.astype(np.float64), bones, faces=faces,
                                max_influences=k, iterations=iterations)  # fmt: skip
    seconds = time.perf_counter() - start
    dense = result.weights.T  # [N, B]
    order = np.argsort(-dense, axis=1, kind="stable")[:, :k]
    weights = np.take_along_axis(dense, order, axis=1)
    indices = np.where(weights > 0, order, 0).astype(np.int32)
    skinning = Skinning(anim.rest.copy(), indices, weights, result.transforms.copy())
    write_usd(Decomposition(anim, skinning, Skeleton.free_bones(bone_centers(skinning)), None), out)
    return seconds


def decompose(anim_path: Path, out: Path, *flags: str) -> dict:
    """``warpskin decompose`` as a subprocess: its report and wall seconds."""
    report = out.with_suffix(".json")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "warpskin", "decompose", str(anim_path), "-o", str(out), *flags,
                           "--report", str(report), "--quiet"], capture_output=True, text=True, env=env)  # fmt: skip
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"decompose {' '.join(flags)} failed: {done.stderr.strip()}")
    figures = json.loads(report.read_text())
    return {"command_seconds": wall, "solve_seconds": figures.get("solve_seconds"), "report_e_rms": figures["e_rms"],
            "bones": figures["bones"], "iterations": figures["iterations"]}  # fmt: skip


def joints_unchanged(rig: Path, out: Path) -> bool:
    """RIG's joint tokens, bind and rest transforms and every time code's animation values, in OUT exactly."""
    from pxr import Usd, UsdSkel

    def read(path):
        stage = Usd.Stage.Open(str(path))
        skel = next(UsdSkel.Skeleton(p) for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton))
        query = UsdSkel.Cache()
        query.Populate(UsdSkel.Root.Find(skel.GetPrim()), Usd.PrimDefaultPredicate)
        anim = UsdSkel.Animation(query.GetSkelQuery(skel).GetAnimQuery().GetPrim())
        joints = [str(t) for t in anim.GetJointsAttr().Get()]
        values = {}
        for t in anim.GetTranslationsAttr().GetTimeSamples():
            arrays = [np.asarray(a.Get(t)) for a in (anim.GetTranslationsAttr(), anim.GetRotationsAttr(),
                                                     anim.GetScalesAttr())]  # fmt: skip
            values[t] = {j: [a[i] for a in arrays] for i, j in enumerate(joints)}
        return ([str(t) for t in skel.GetJointsAttr().Get()], np.asarray(skel.GetBindTransformsAttr().Get()),
                np.asarray(skel.GetRestTransformsAttr().Get()), values)  # fmt: skip

    r_joints, r_bind, r_rest, r_values = read(rig)
    o_joints, o_bind, o_rest, o_values = read(out)
    n = len(r_joints)
    same = o_joints[:n] == r_joints and np.array_equal(o_bind[:n], r_bind) and np.array_equal(o_rest[:n], r_rest)
    same = same and set(r_values) == set(o_values)
    for t, per_joint in r_values.items():
        for j, vals in per_joint.items():
            same = same and all(np.array_equal(a, b) for a, b in zip(vals, o_values[t][j]))
    return bool(same)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "cpu_rigs")
    args = p.parse_args()
    from warpskin.evaluate import evaluate

    anim = args.data / "horse_gallop.usdc"
    rows, results = [], {"sequence": "horse_gallop", "cpu": _cpu()}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        db = tmp / "dembones_rig.usda"
        db_seconds = dem_bones_rig(anim, db)
        db_e = evaluate(anim, db).e_rms
        results["dem_bones"] = {"e_rms": db_e, "compute_seconds": db_seconds, "bones": 30, "max_influences": 4}
        print(f"Dem Bones rig: E_RMS {db_e:.4f} ({db_seconds:.1f} s)", flush=True)
        own = tmp / "warpskin_skeleton.usda"
        own_run = decompose(anim, own, "--skeleton")
        own_e = evaluate(anim, own).e_rms
        results["warpskin_skeleton"] = {"e_rms": own_e, **own_run}
        print(f"warpskin --skeleton rig: E_RMS {own_e:.4f} ({own_run['bones']} joints)", flush=True)
        for rig_name, rig, rig_e in (("Dem Bones", db, db_e), ("warpskin --skeleton", own, own_e)):
            for mode, flags in (("weights only", ["--skeleton-from", str(rig)]),
                                ("motion only", ["--weights-from", str(rig)]),
                                ("locked + 10 helpers", ["--skeleton-from", str(rig), "--add-bones", "10"])):  # fmt: skip
                out = tmp / f"{len(rows)}.usda"
                run = decompose(anim, out, *flags)
                e = evaluate(anim, out).e_rms
                kept = joints_unchanged(rig, out) if "--skeleton-from" in flags else None
                row = {"rig": rig_name, "rig_e_rms": rig_e, "mode": mode, "flags": " ".join(flags[:1] + flags[2:]),
                       "e_rms": e, "joints_unchanged": kept, **run}  # fmt: skip
                rows.append(row)
                print(f"{rig_name} | {mode}: E_RMS {e:.4f} (rig {rig_e:.4f}), joints unchanged {kept}, "
                      f"{run['command_seconds']:.1f} s", flush=True)  # fmt: skip
    results["runs"] = rows
    by = {(r["rig"], r["mode"]): r for r in rows}
    weights_db = by[("Dem Bones", "weights only")]["e_rms"]
    results["targets"] = {
        "dem_bones_weights_only <= dem_bones": weights_db <= db_e,
        "dem_bones_motion_only <= 1.02 x dem_bones": by[("Dem Bones", "motion only")]["e_rms"] <= 1.02 * db_e,
        "dem_bones_add_bones_10 <= 0.8 x weights_only": by[("Dem Bones", "locked + 10 helpers")]["e_rms"]
        <= 0.8 * weights_db,
        "warpskin_rig_weights_only <= its own": by[("warpskin --skeleton", "weights only")]["e_rms"] <= own_e,
        "warpskin_rig_joints_and_motion_unchanged": bool(by[("warpskin --skeleton", "weights only")]["joints_unchanged"]),
    }
    for name, ok in results["targets"].items():
        print(f"target {name}: {'met' if ok else 'MISSED'}")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    (args.out / "results.md").write_text(_table(results))


def _table(results: dict) -> str:
    lines = [
        "### Existing rigs on horse_gallop (8431 vertices, 48 frames; E_RMS from UsdSkel.BakeSkinning of each file)",
        "",
        f"Dem Bones rig (30 bones, K=4, 30 iterations): E_RMS {results['dem_bones']['e_rms']:.4f}; "
        f"warpskin `--skeleton` rig ({results['warpskin_skeleton']['bones']} joints): E_RMS "
        f"{results['warpskin_skeleton']['e_rms']:.4f}. CPU: {results['cpu']}.",
        "",
        "| RIG | mode | flags | bones | E_RMS | RIG's own E_RMS | ratio | RIG joints + motion unchanged | seconds (whole command) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results["runs"]:
        kept = "" if r["joints_unchanged"] is None else ("yes" if r["joints_unchanged"] else "NO")
        lines.append(f"| {r['rig']} | {r['mode']} | `{r['flags']}` | {r['bones']} | {r['e_rms']:.4f} | "
                     f"{r['rig_e_rms']:.4f} | {r['e_rms'] / r['rig_e_rms']:.3f} | {kept} | {r['command_seconds']:.1f} |")  # fmt: skip
    lines += ["", "Targets:", ""] + [f"* {k}: {'met' if v else 'missed'}" for k, v in results["targets"].items()]
    return "\n".join(lines) + "\n"


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return f"{line.split(':', 1)[1].strip()}, {os.cpu_count()} cores"
    except OSError:
        pass
    return f"{os.cpu_count()} cores"


if __name__ == "__main__":
    main()
