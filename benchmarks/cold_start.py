"""A fresh machine's first solve: an empty Warp kernel cache against a warm one (issue 18, item 3).

    python benchmarks/cold_start.py --files horse_gallop --bones 30 --out benchmarks/results/cpu_cold_start
    python benchmarks/cold_start.py --device cuda:0 --out benchmarks/results/gpu_cold_start

Each step is a fresh ``python -m warpskin`` process with its own kernel cache
(``WARP_CACHE_PATH`` in a temporary folder), in this order:

1. ``decompose`` on an empty cache with the package's shipped kernels hidden
   (``WARPSKIN_KERNELS`` pointing nowhere): every module compiles, as on a
   fresh machine before kernels shipped, or with another Warp version;
2. ``decompose`` on another empty cache with the shipped kernels (what a fresh
   farm node or container pays now);
3. the same command again on the cache step 1 filled (a warm machine);
4. ``warpskin warmup --device D`` on a third, empty cache, nothing shipped
   (the set-up step);
5. ``decompose`` on that cache (a machine that ran warmup at set-up).

Recorded: each step's wall seconds, the solve's own seconds (report
``solve_seconds``), E_RMS, and the kernel modules each step compiled (Warp
writes a module's generated source only when it compiles it; seeded binaries
come without). Writes ``results.json`` and ``results.md``.

``--trees A B --repeats N`` instead times step 1 alone for each checkout in turn
(``PYTHONPATH``), N times alternated, a fresh empty cache each time:

    python benchmarks/cold_start.py --trees /tmp/old . --repeats 3 --out benchmarks/results/cpu_cold_start_ab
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

ROOT = Path(__file__).resolve().parent.parent


def modules(cache: Path) -> set[str]:
    """The kernel modules compiled into ``cache``: the folders holding a generated source."""
    return {p.parent.name for pattern in ("*.cpp", "*.cu") for p in cache.rglob(pattern)}


def step(args: list[str], cache: Path, workdir: Path, tree: str | None = None, shipped: bool = True) -> dict:
    """One fresh process on ``cache`` (``tree``: a checkout first on PYTHONPATH): wall seconds, modules it compiled."""
    env = {**os.environ, "WARP_CACHE_PATH": str(cache)}
    if not shipped:
        env["WARPSKIN_KERNELS"] = str(workdir / "nothing_shipped")
    if tree is not None:
        env["PYTHONPATH"] = str(Path(tree).resolve()) + os.pathsep + env.get("PYTHONPATH", "")
    before = modules(cache)
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "warpskin", *args], env=env, cwd=workdir, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"cold_start: `warpskin {' '.join(args)}` failed: {done.stderr.strip().splitlines()[-1:]}")
    return {"seconds": wall, "modules_added": len(modules(cache) - before)}


def decompose(path: Path, bones: int, device: str, cache: Path, workdir: Path, tag: str, tree: str | None = None,
              shipped: bool = True) -> dict:  # fmt: skip
    report = workdir / f"{tag}.json"
    got = step(["decompose", str(path), "-o", str(workdir / f"{tag}.usdc"), "--bones", str(bones), "--device", device,
                "--report", str(report), "--quiet"], cache, workdir, tree, shipped)  # fmt: skip
    rep = json.loads(report.read_text())
    return got | {"solve_seconds": rep.get("solve_seconds", rep["seconds"]), "e_rms": rep["e_rms"],
                  "iterations": rep["iterations"]}  # fmt: skip


def machine(device: str) -> str:
    """The CPU, core count and Python (compare.py's words), and the card for a CUDA device."""
    import compare

    return compare.machine() + compare.gpu_name(device)


def main(argv: list[str] | None = None) -> int:
    from command_time import data_arguments  # the options shared with the other benchmarks on the shared data

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    data_arguments(ap, ["horse_gallop"])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--trees", nargs="+", help="checkouts to compare on step 1 (empty cache) alone")
    ap.add_argument("--repeats", type=int, default=3, help="with --trees: alternated runs per tree and file")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    if args.trees:
        return compare_trees(args, argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for name in args.files:
            path = Path(args.data) / f"{name}.usdc"
            if not path.exists():
                print(f"skip {name}: {path} not found")
                continue
            cold, seeded, ready = tmp / f"{name}_cold", tmp / f"{name}_seeded", tmp / f"{name}_ready"
            row = {"file": name, "bones": args.bones}
            row["empty_cache"] = decompose(path, args.bones, args.device, cold, tmp, "cold", shipped=False)
            row["empty_cache_shipped"] = decompose(path, args.bones, args.device, seeded, tmp, "seeded")
            row["warm_cache"] = decompose(path, args.bones, args.device, cold, tmp, "warm", shipped=False)
            row["warmup"] = step(["warmup", "--device", args.device], ready, tmp, shipped=False)
            row["after_warmup"] = decompose(path, args.bones, args.device, ready, tmp, "ready", shipped=False)
            rows.append(row)
            print(f"{name}: empty cache {row['empty_cache']['seconds']:.2f} s, with shipped kernels "
                  f"{row['empty_cache_shipped']['seconds']:.2f} s ({row['empty_cache_shipped']['modules_added']} "
                  f"modules compiled), warm {row['warm_cache']['seconds']:.2f} s, warmup {row['warmup']['seconds']:.2f} s, "
                  f"after warmup {row['after_warmup']['seconds']:.2f} s "
                  f"({row['after_warmup']['modules_added']} modules compiled)", flush=True)  # fmt: skip
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    command = "python benchmarks/cold_start.py " + " ".join(sys.argv[1:] if argv is None else argv)
    meta = {"command": command, "machine": machine(args.device), "device": args.device, "rows": rows}
    (out / "results.json").write_text(json.dumps(meta, indent=1))
    lines = [f"# First solve on an empty kernel cache, {args.device}; {meta['machine']}", "", f"`{command}`", "",
             "Fresh processes, each with its own `WARP_CACHE_PATH`; seconds are whole commands (solve in brackets). "
             "'Nothing shipped': the package's shipped kernels hidden (`WARPSKIN_KERNELS` pointing nowhere).",
             "", "| file | bones | empty cache, nothing shipped s (solve) | modules compiled "
             "| empty cache, shipped kernels s (solve) | modules compiled | warm cache s (solve) | `warpskin warmup` s "
             "| after warmup s (solve) | modules compiled after warmup | E_RMS |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        c, z, w, u, a = r["empty_cache"], r["empty_cache_shipped"], r["warm_cache"], r["warmup"], r["after_warmup"]
        lines.append(f"| {r['file']} | {r['bones']} | {c['seconds']:.2f} ({c['solve_seconds']:.2f}) | {c['modules_added']} "
                     f"| {z['seconds']:.2f} ({z['solve_seconds']:.2f}) | {z['modules_added']} "
                     f"| {w['seconds']:.2f} ({w['solve_seconds']:.2f}) | {u['seconds']:.2f} "
                     f"| {a['seconds']:.2f} ({a['solve_seconds']:.2f}) | {a['modules_added']} | {a['e_rms']:.4f} |")  # fmt: skip
    (out / "results.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'results.md'}")
    return 0


def compare_trees(args, argv) -> int:
    """Step 1 (an empty cache) for each tree in turn, ``--repeats`` times alternated."""
    import statistics

    runs: dict[tuple[str, str], list[dict]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        fresh = 0
        for _ in range(args.repeats):
            for name in args.files:
                path = Path(args.data) / f"{name}.usdc"
                for tree in args.trees:
                    fresh += 1
                    cache = tmp / f"cache_{fresh}"  # never one a run before used
                    got = decompose(path, args.bones, args.device, cache, tmp, "ab", tree)
                    runs.setdefault((name, tree), []).append(got)
                    print(f"{name} {tree}: empty cache {got['seconds']:.2f} s", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    command = "python benchmarks/cold_start.py " + " ".join(sys.argv[1:] if argv is None else argv)
    meta = {"command": command, "machine": machine(args.device), "device": args.device,
            "runs": [{"file": f, "tree": t, "runs": v} for (f, t), v in runs.items()]}  # fmt: skip
    (out / "results.json").write_text(json.dumps(meta, indent=1))
    lines = [f"# First solve on an empty kernel cache, checkouts alternated, {args.device}; {meta['machine']}", "",
             f"`{command}`", "", "Median (min) whole-command seconds over the repeats, a fresh empty cache each run.", "",
             "| file | tree | empty cache s | runs |", "|---|---|---|---|"]  # fmt: skip
    for (f, t), v in runs.items():
        secs = [x["seconds"] for x in v]
        lines.append(f"| {f} | {t} | {statistics.median(secs):.2f} ({min(secs):.2f}) | "
                     + ", ".join(f"{x:.2f}" for x in secs) + " |")  # fmt: skip
    (out / "results.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'results.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
