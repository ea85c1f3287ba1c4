"""Small meshes on one device: the first solve of a process, then warm solves with the
SSDR rounds replayed as CUDA graphs or launched eagerly, and the transform update
a warp a frame (CUDA's default), over (frame, bone) levels, or a thread a frame; all in
one process.

    python benchmarks/graphs.py --device cuda:0 --out benchmarks/results/gpu_h100/graphs
    python benchmarks/graphs.py --device cpu --out benchmarks/results/cpu_graphs   # graphs off

Per file (horse_gallop first, so that its first solve is the process's first):
``first``: wall seconds of the first solve of that file in this process (for the
first file: with the imports, Warp's start and every module load; kernels from
the cache as it is); then ``--repeats`` warm solves of each variant, interleaved
(A B A B ...) so that drift hits all alike. A solve's seconds are the wall time of
``SSDRSolver(...)`` plus ``solve()`` (upload, clustering, rounds, result to numpy),
the phases are the solver's own. Every variant must end at the same E_RMS (graphs
and the level schedule change no result); the script says so when one does not.
Data: ``--data``, else ``$WARPSKIN_DATA``, ``shared/data``, ``../shared/data``.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # as the CLI does (warpskin/cli.py says why)

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

START = time.perf_counter()
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

FILES = ("horse_gallop", "samba", "dembones_bone")


def find_data(given: str | None) -> Path:
    for cand in (given, os.environ.get("WARPSKIN_DATA"), ROOT / "shared" / "data", ROOT.parent / "shared" / "data"):
        if cand and (Path(cand) / "horse_gallop.usdc").exists():
            return Path(cand)
    raise SystemExit("no data folder with horse_gallop.usdc: pass --data DIR")


def variants(cuda: bool, every: bool = False) -> dict[str, dict]:
    """name -> (graphs, transform schedule); on the CPU the default only (``every``: all of them)."""
    if not cuda and not every:
        return {"cpu_default": {"graphs": False, "schedule": "frames"}}
    return {
        "eager_lanes": {"graphs": False, "schedule": "lanes"},  # the CUDA default
        "graphs_lanes": {"graphs": True, "schedule": "lanes"},
        "graphs_levels": {"graphs": True, "schedule": "levels"},
        "eager_levels": {"graphs": False, "schedule": "levels"},
        "graphs_frames": {"graphs": True, "schedule": "frames"},
        "eager_frames": {"graphs": False, "schedule": "frames"},  # CUDA's default before session 29
    }


def one_solve(anim, bones: int, device: str, graphs: bool | None, schedule: str | None, iterations: int) -> dict:
    import warp as wp

    from warpskin.ssdr.solver import SSDRSolver

    if schedule is None:
        os.environ.pop("WARPSKIN_TRANSFORM_SCHEDULE", None)
    else:
        os.environ["WARPSKIN_TRANSFORM_SCHEDULE"] = schedule  # read at every transform update
    wp.synchronize()
    mark = time.perf_counter()
    solver = SSDRSolver(anim, bones, device=device, graphs=graphs)
    result = solver.solve(iterations=iterations, tolerance=1e-3, seed=0)
    wall = time.perf_counter() - mark
    r = result.report
    return {
        "seconds": wall,
        "upload_seconds": r.upload_seconds,
        "init_seconds": r.init_seconds,
        "iterate_seconds": r.iterate_seconds,
        "rounds": r.iterations,
        "e_rms": r.e_rms,
        "graph_steps": dict(getattr(solver, "round_steps", {})),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", required=True, help="folder for results.json and results.md")
    ap.add_argument("--data", help="folder of horse_gallop.usdc, samba.usdc, dembones_bone.usdc")
    ap.add_argument("--bones", type=int, default=30)
    ap.add_argument("--iterations", type=int, default=30)
    ap.add_argument("--repeats", type=int, default=5, help="warm solves per variant and file")
    ap.add_argument("--files", nargs="+", default=list(FILES))
    ap.add_argument("--all-variants", action="store_true", help="every CUDA variant on any device (checks)")
    ap.add_argument("--first-only", action="store_true", help="only the first file's first solve, JSON to stdout "
                    "(the parent runs this in a fresh process at the end, the kernel cache then warm)")
    args = ap.parse_args(argv)
    data = find_data(args.data)
    if args.first_only:
        import warpskin as ws

        anim = ws.load_animation(str(data / f"{args.files[0]}.usdc"))
        first = one_solve(anim, args.bones, args.device, None, None, args.iterations)
        first["process_seconds"] = time.perf_counter() - START
        print("FIRST " + json.dumps(first))
        return 0

    import warpskin  # noqa: F401  (timed: part of the first solve)
    import warp as wp

    from warpskin.device import init_warp

    dev = init_warp(args.device)
    cuda = dev.is_cuda
    out = {
        "command": "python benchmarks/graphs.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "device": str(dev), "device_name": dev.name, "cpu": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(), "warp": wp.__version__, "bones": args.bones, "iterations": args.iterations,
        "mempool": bool(cuda and wp.is_mempool_enabled(dev)), "files": {},
    }  # fmt: skip
    runs = variants(cuda, args.all_variants)
    for n, name in enumerate(args.files):
        anim = warpskin.load_animation(str(data / f"{name}.usdc"))
        first = one_solve(anim, args.bones, args.device, None, None, args.iterations)
        if n == 0:
            first["process_seconds"] = time.perf_counter() - START  # imports + load + first solve
        row = {"vertices": anim.vertex_count, "frames": anim.frame_count, "first": first,
               "warm": {k: [] for k in runs}}  # fmt: skip
        for _ in range(args.repeats):
            for key, v in runs.items():
                row["warm"][key].append(one_solve(anim, args.bones, args.device, v["graphs"], v["schedule"],
                                                  args.iterations))  # fmt: skip
        summary = {}
        for key, solves in row["warm"].items():
            summary[key] = {
                "median_seconds": statistics.median(s["seconds"] for s in solves),
                "min_seconds": min(s["seconds"] for s in solves),
                "median_iterate_seconds": statistics.median(s["iterate_seconds"] for s in solves),
                "e_rms": solves[0]["e_rms"],
                "rounds": solves[0]["rounds"],
                "same_e_rms": len({round(s["e_rms"], 10) for s in solves} | {round(first["e_rms"], 10)}) == 1,
            }
        row["summary"] = summary
        out["files"][name] = row
        print(f"{name}: first {first['seconds']:.3f} s, E_RMS {first['e_rms']:.4f}", flush=True)
        for key, s in summary.items():
            print(f"  {key:14s} warm median {s['median_seconds']:.4f} s (iterate {s['median_iterate_seconds']:.4f}), "
                  f"E_RMS {s['e_rms']:.6f}, rounds {s['rounds']}{'' if s['same_e_rms'] else '  E_RMS DIFFERS'}",
                  flush=True)  # fmt: skip

    # A fresh process on the now warm kernel cache: what a farm node with a built cache pays.
    child = subprocess.run([sys.executable, __file__, "--first-only", "--device", args.device, "--data", str(data),
                            "--bones", str(args.bones), "--iterations", str(args.iterations), "--out", args.out,
                            "--files", args.files[0]], capture_output=True, text=True)  # fmt: skip
    lines = [ln for ln in child.stdout.splitlines() if ln.startswith("FIRST ")]
    out["fresh_process_first"] = json.loads(lines[-1][6:]) if lines else {"error": child.stderr[-2000:]}
    fresh = out["fresh_process_first"]
    if "seconds" in fresh:
        print(f"fresh process, warm cache, {args.files[0]}: first solve {fresh['seconds']:.3f} s, "
              f"process {fresh['process_seconds']:.2f} s", flush=True)
    target = Path(args.out)
    target.mkdir(parents=True, exist_ok=True)
    (target / "results.json").write_text(json.dumps(out, indent=1))
    (target / "results.md").write_text(markdown(out))
    print(f"wrote {target / 'results.json'} and {target / 'results.md'}")
    return 0


def markdown(out: dict) -> str:
    lines = [
        f"# Small meshes, {out['bones']} bones, on {out['device']} ({out['device_name']}; host: {out['cpu']}, "
        f"{out['cpu_count']} cores; Warp {out['warp']})",
        "",
        f"`{out['command']}`",
        "",
        "Warm: median (min) seconds of repeated solves in one process, the variants interleaved. "
        "First: the first solve of that file in the process (the first file's is the process's first, kernel "
        "cache as found; `process` adds the imports and the load).",
        "",
    ]
    fresh = out.get("fresh_process_first", {})
    if "seconds" in fresh:
        lines += [f"Fresh process on the warm kernel cache, {next(iter(out['files']))}: first solve "
                  f"{fresh['seconds']:.3f} s, whole process {fresh['process_seconds']:.2f} s "
                  f"(E_RMS {fresh['e_rms']:.4f}).", ""]  # fmt: skip
    keys = list(next(iter(out["files"].values()))["summary"])
    lines.append("| file | V x T | first s | " + " | ".join(f"{k} s" for k in keys) + " | E_RMS | rounds | all equal |")
    lines.append("|---" * (6 + len(keys)) + "|")
    for name, row in out["files"].items():
        s = row["summary"]
        first = f"{row['first']['seconds']:.3f}"
        if "process_seconds" in row["first"]:
            first += f" (process {row['first']['process_seconds']:.2f})"
        cells = [f"{s[k]['median_seconds']:.4f} ({s[k]['min_seconds']:.4f})" for k in keys]
        same = all(v["same_e_rms"] for v in s.values()) and len({round(v["e_rms"], 10) for v in s.values()}) == 1
        lines.append(f"| {name} | {row['vertices']} x {row['frames']} | {first} | " + " | ".join(cells)
                     + f" | {s[keys[0]]['e_rms']:.4f} | {s[keys[0]]['rounds']} | {'yes' if same else 'NO'} |")  # fmt: skip
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
