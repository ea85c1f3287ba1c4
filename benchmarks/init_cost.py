"""What the clustering initialisation costs: this tree against another revision, back to back.

For each sequence (``NAME@F``: F evenly spaced frames, as in ``quality.py``),
the whole ``warpskin decompose`` command is run ``--repeat`` times from each
tree, alternating (before, after, before, after, ...) so that both see the
same machine load; the report's ``init_seconds`` (the clustering), the
solve's and the command's seconds are kept, and the medians compared.

    python benchmarks/init_cost.py --before-rev 7af0e11 --sets horse_gallop samba horse_gallop@9 \
        --bones 30 --repeat 5 --out benchmarks/results/cpu_init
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

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import compare  # noqa: E402
from quality import sequence  # noqa: E402

ROOT = HERE.parent


def once(path: Path, bones: int, workdir: Path, tree: Path) -> dict:
    """One ``decompose`` command from ``tree``: its init, solve and command seconds, and E_RMS."""
    report = workdir / "report.json"
    cmd = [sys.executable, "-m", "warpskin", "decompose", str(path), "-o", str(workdir / "out.usdc"), "--bones",
           str(bones), "--report", str(report), "--quiet"]  # fmt: skip
    env = dict(os.environ)
    env["PYTHONPATH"] = str(tree) + os.pathsep + env.get("PYTHONPATH", "")
    start = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, cwd=workdir, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    rep = json.loads(report.read_text())
    return {"command_s": wall, "init_s": rep["init_seconds"], "solve_s": rep.get("solve_seconds", rep["seconds"]),
            "e_rms": rep["e_rms"]}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, default=compare.DATA)
    p.add_argument("--sets", nargs="+", default=["horse_gallop", "samba", "horse_gallop@9"])
    p.add_argument("--bones", nargs="+", type=int, default=[30])
    p.add_argument("--before-rev", required=True, help="git revision whose warpskin is 'before'")
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--out", type=Path, default=HERE / "results" / "cpu_init")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        before = tmp / "before"
        before.mkdir()
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.before_rev, "warpskin"],
                                 capture_output=True, check=True).stdout  # fmt: skip
        subprocess.run(["tar", "-x", "-C", str(before)], input=archive, check=True)
        trees = {"before": before, "after": ROOT}
        for bones in args.bones:
            for name in args.sets:
                path = sequence(name, args.data, tmp)
                for tree in trees.values():  # warm-up: kernel caches of both trees
                    once(path, bones, tmp, tree)
                runs = {tag: [] for tag in trees}
                for repeat in range(args.repeat):
                    pairs = list(trees.items())
                    for tag, tree in pairs if repeat % 2 == 0 else pairs[::-1]:  # ABBA, as command_time.py
                        runs[tag].append(once(path, bones, tmp, tree))
                row = {"set": name, "bones": bones, "runs": runs}
                for tag in trees:
                    for key in ("command_s", "init_s", "solve_s", "e_rms"):
                        row[f"{tag}_{key}"] = float(np.median([r[key] for r in runs[tag]]))
                rows.append(row)
                print(f"{name} B={bones}: init {row['before_init_s']:.3f} -> {row['after_init_s']:.3f} s, command "
                      f"{row['before_command_s']:.2f} -> {row['after_command_s']:.2f} s, E_RMS "
                      f"{row['before_e_rms']:.4f} -> {row['after_e_rms']:.4f}", flush=True)  # fmt: skip
    lines = [f"### Clustering cost, median of {args.repeat} alternating runs (before = {args.before_rev}); "
             f"machine: {compare.machine()}", "",
             "| sequence | bones | init s before | init s after | solve s before | solve s after "
             "| command s before | command s after | E_RMS before | E_RMS after |",
             "|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        lines.append(f"| {r['set']} | {r['bones']} | {r['before_init_s']:.3f} | {r['after_init_s']:.3f} | "
                     f"{r['before_solve_s']:.2f} | {r['after_solve_s']:.2f} | {r['before_command_s']:.2f} | "
                     f"{r['after_command_s']:.2f} | {r['before_e_rms']:.4f} | {r['after_e_rms']:.4f} |")  # fmt: skip
    (args.out / "results.md").write_text("\n".join(lines) + "\n")
    (args.out / "results.json").write_text(json.dumps({"machine": compare.machine(), "args": {
        k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}, "rows": rows}, indent=1))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
