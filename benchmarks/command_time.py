"""Whole ``warpskin decompose`` commands, fresh processes, checkouts A/B back to back.

    python benchmarks/command_time.py --trees /work/main . --out benchmarks/results/cpu_command

Each repeat runs every (file, tree) once, the trees in turn and in the other order
every other repeat (ABBA), so that the machine's load hits both alike: ``PYTHONPATH=TREE python -m warpskin decompose FILE -o TMP
--bones B --quiet --report TMP.json``. Recorded: the command's wall seconds, the
solve's own (report ``solve_seconds``) and its phases, and E_RMS (which must not
differ between trees beyond the 4th digit).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def data_arguments(ap: argparse.ArgumentParser, files: list[str]) -> None:
    """The options every benchmark on the shared sequences takes: data folder, files, bones."""
    ap.add_argument("--data", default=os.environ.get("WARPSKIN_DATA", str(ROOT.parent / "shared" / "data")))
    ap.add_argument("--files", nargs="+", default=files)
    ap.add_argument("--bones", type=int, default=30)


def tree_arguments(ap: argparse.ArgumentParser) -> None:
    """The options every A/B over checkouts takes: trees, files, data folder, bones, repeats."""
    ap.add_argument("--trees", nargs="+", default=[str(ROOT)], help="checkouts to put on PYTHONPATH, in turn")
    data_arguments(ap, ["horse_gallop", "samba"])
    ap.add_argument("--repeats", type=int, default=3, help="processes a tree and file, alternated")


def write_results(out: str | Path, meta: dict, title: str, lines: list[str], stem: str = "results") -> Path:
    """``meta`` as ``STEM.json``, and as ``STEM.md`` the ``title``, ``meta["command"]`` and
    ``lines``, in the folder ``out`` (made if missing); returns the Markdown file's path."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{stem}.json").write_text(json.dumps(meta, indent=1))
    (out / f"{stem}.md").write_text("\n".join([f"# {title}", "", f"`{meta['command']}`", "", *lines]) + "\n")
    return out / f"{stem}.md"


def compile_bytecode(tree: str | Path) -> None:
    """Write the bytecode of ``tree``'s warpskin package, as installing it does (pip compiles it).

    A checkout keeps none where ``PYTHONDONTWRITEBYTECODE`` is set (this sandbox sets it), and
    its every command then compiled warpskin's modules from source: 0.06-0.09 s a command on
    the 2-core machine, which no installed copy pays.
    """
    import compileall

    compileall.compile_dir(str(Path(tree) / "warpskin"), quiet=1)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    tree_arguments(ap)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    trees = [str(Path(t).resolve()) for t in args.trees]
    for tree in trees:
        compile_bytecode(tree)
    runs: dict = {f: {t: [] for t in trees} for f in args.files}
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    # The tree first; what the environment had after it (where a machine keeps its site packages).
    paths = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p and Path(p).resolve() != ROOT]
    with tempfile.TemporaryDirectory() as tmp:
        for repeat in range(args.repeats):
            for name in args.files:
                # ABBA: the process that runs first after another file's runs was 5-10% faster
                # on the 2-core machine (session 28: the same tree first in every repeat looked
                # 10% faster than itself second), so the trees swap places every repeat.
                for tree in trees if repeat % 2 == 0 else trees[::-1]:
                    report = Path(tmp) / "report.json"
                    cmd = [sys.executable, "-m", "warpskin", "decompose", str(Path(args.data) / f"{name}.usdc"), "-o",
                           str(Path(tmp) / "out.usdc"), "--bones", str(args.bones), "--quiet", "--report", str(report),
                           "--device", args.device]  # fmt: skip
                    mark = time.perf_counter()
                    subprocess.run(cmd, check=True, env={**env, "PYTHONPATH": os.pathsep.join([tree, *paths])}, cwd=tmp)
                    wall = time.perf_counter() - mark
                    r = json.loads(report.read_text())
                    row = {"command_seconds": wall, "e_rms": r["e_rms"], "iterations": r["iterations"]}
                    row.update({k: r[k] for k in ("solve_seconds", "upload_seconds", "init_seconds", "iterate_seconds")})
                    runs[name][tree].append(row)
                    print(f"{name} {tree}: command {wall:.2f} s, solve {row['solve_seconds']:.2f} s, "
                          f"upload {row['upload_seconds']:.2f}, init {row['init_seconds']:.2f}, "
                          f"iterate {row['iterate_seconds']:.2f}, E_RMS {row['e_rms']:.6f}", flush=True)
    out = {"command": "python benchmarks/command_time.py " + " ".join(argv if argv is not None else sys.argv[1:]),
           "cpu": platform.processor() or platform.machine(), "cpu_count": os.cpu_count(), "bones": args.bones,
           "runs": runs}  # fmt: skip
    lines = [f"# `warpskin decompose`, {args.bones} bones, {args.device}, {out['cpu_count']} cores "
             f"({out['cpu']}), fresh processes, trees alternated", "", f"`{out['command']}`", "",
             "Median (min) seconds over the repeats; paired: the median over repeats of the command's and the "
             "solve's seconds over the first tree's in the same repeat.", "",
             "| file | tree | command s | solve s | upload s | init s | iterate s | paired command / solve | E_RMS |",
             "|---" * 9 + "|"]  # fmt: skip
    for name, by_tree in runs.items():
        for tree, rows in by_tree.items():
            def cell(key):
                values = [r[key] for r in rows]
                return f"{statistics.median(values):.2f} ({min(values):.2f})"

            def paired(key):
                base = by_tree[trees[0]]
                return statistics.median(r[key] / b[key] for r, b in zip(rows, base))

            lines.append(f"| {name} | {tree} | {cell('command_seconds')} | {cell('solve_seconds')} | "
                         f"{cell('upload_seconds')} | {cell('init_seconds')} | {cell('iterate_seconds')} | "
                         f"{paired('command_seconds'):.3f} / {paired('solve_seconds'):.3f} | {rows[0]['e_rms']:.4f} |")  # fmt: skip
    target = Path(args.out)
    target.mkdir(parents=True, exist_ok=True)
    (target / "results.json").write_text(json.dumps(out, indent=1))
    (target / "results.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {target / 'results.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
