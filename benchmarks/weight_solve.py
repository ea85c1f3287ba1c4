"""One weight solve (the alternation's per-vertex step), checkouts A/B, fresh processes.

    python benchmarks/weight_solve.py --trees A . --files horse_gallop samba --out DIR

Each process puts one tree first on ``PYTHONPATH``, runs the seeded solver's
clustering and ``--rounds`` rounds of a real file, then times
``WeightStep.solve_next`` (no bone screening) ``--solves`` times from that
state, on ``--threads`` CPU threads. Processes alternate between the trees
``--repeats`` times, so that the machine's load hits both alike. Recorded: the
minimum and median milliseconds over all solves, and a digest of the new
weights and indices (equal digests: the trees computed the same weights bit
for bit).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # this checkout's warpskin, not an installed copy
sys.path.insert(0, str(ROOT / "benchmarks"))
from command_time import tree_arguments  # noqa: E402  (the A/B options shared with command_time.py)

WORKER = r"""
import hashlib, json, sys, time
import numpy as np, warp as wp, warpskin
from warpskin.ssdr.solver import SSDRSolver
path, bones, rounds, solves = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
s = SSDRSolver(warpskin.load_animation(path), bones)
s.initialize(seed=0)
s.iterate(iterations=rounds)
step, times = s.weights, []
for _ in range(solves):
    t = time.perf_counter()
    step.solve_next(s.transforms, screen=False)
    wp.synchronize()
    times.append(time.perf_counter() - t)
digest = hashlib.sha1(step.next_indices.numpy().tobytes() + step.next_weights.numpy().tobytes()).hexdigest()
print(json.dumps({"seconds": times, "digest": digest, "package": warpskin.__file__}))
"""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    tree_arguments(ap)
    ap.add_argument("--rounds", type=int, default=20, help="rounds run before the timed solves")
    ap.add_argument("--solves", type=int, default=15, help="timed solves a process")
    ap.add_argument("--threads", type=int, default=1, help="WARPSKIN_THREADS for the solves")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    trees = [str(Path(t).resolve()) for t in args.trees]
    env = dict(os.environ, WARPSKIN_THREADS=str(args.threads), OPENBLAS_NUM_THREADS="1")
    runs: dict = {f: {t: {"seconds": [], "digests": []} for t in trees} for f in args.files}
    for repeat in range(args.repeats):
        for name in args.files:
            path = str(Path(args.data) / f"{name}.usdc")
            for tree in trees if repeat % 2 == 0 else trees[::-1]:  # ABBA, as command_time.py
                cmd = [sys.executable, "-c", WORKER, path, str(args.bones), str(args.rounds), str(args.solves)]
                # cwd: the tree, so that `-c`'s first path entry (the working folder) is that tree too.
                done = subprocess.run(cmd, env=dict(env, PYTHONPATH=tree), cwd=tree, capture_output=True, text=True,
                                      check=True)  # fmt: skip
                got = json.loads(done.stdout.strip().splitlines()[-1])
                if not got["package"].startswith(tree):
                    raise SystemExit(f"{tree}: imported warpskin from {got['package']}")
                runs[name][tree]["seconds"] += got["seconds"]
                runs[name][tree]["digests"].append(got["digest"])
                print(f"{name} {tree}: min {1e3 * min(got['seconds']):.1f} ms, digest {got['digest'][:12]}", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    command = "python benchmarks/weight_solve.py " + " ".join(sys.argv[1:] if argv is None else argv)
    meta = {"command": command, "cpu": platform.processor() or platform.machine(), "cpu_count": os.cpu_count(),
            "bones": args.bones, "rounds": args.rounds, "threads": args.threads, "runs": runs}  # fmt: skip
    (out / "results.json").write_text(json.dumps(meta, indent=1))
    lines = [f"# One weight solve, {args.bones} bones, after {args.rounds} rounds, {args.threads} CPU thread(s)", "",
             f"`{command}`", "", "Minimum and median milliseconds over every timed solve of every process.", "",
             "| file | tree | min ms | median ms | solves | same weights as the first tree |", "|---|---|---|---|---|---|"]  # fmt: skip
    for name, per in runs.items():
        first = per[trees[0]]["digests"]
        for tree, r in per.items():
            same = "yes" if set(r["digests"]) == set(first) and len(set(first)) == 1 else "no"
            lines.append(f"| {name} | {tree} | {1e3 * min(r['seconds']):.1f} | {1e3 * statistics.median(r['seconds']):.1f} "
                         f"| {len(r['seconds'])} | {same} |")  # fmt: skip
    (out / "results.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'results.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
