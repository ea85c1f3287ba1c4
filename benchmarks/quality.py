"""Issue 20's quality table: warpskin before and after, Dem Bones beside, one command.

For each sequence and bone count (K influences; Dem Bones runs 30 iterations,
each warpskin tree its own default stop unless ``--warpskin-iterations`` caps it):

* warpskin *after*: the whole ``warpskin decompose`` command of this tree,
  E_RMS from OpenUSD's ``UsdSkel.BakeSkinning`` of the written file (as
  ``compare.py`` measures it);
* warpskin *before*: the same command run from another git revision
  (``--before-rev``, extracted with ``git archive`` into a temporary folder and
  put first on ``PYTHONPATH``), in the same run, so that both timings come
  from the same machine state; or read from an earlier results file
  (``--before-from``);
* Dem Bones: its compute call (``compare.py``'s worker, no per-iteration
  curve), or read from an earlier results file (``--dembones-from``): its
  answer does not depend on warpskin.

A set name ``NAME@F`` is NAME subsampled to F evenly spaced frames (few-pose
inputs), written to a temporary stage first. Writes ``results.json`` and
``results.md`` into ``--out`` after every row.

    python benchmarks/quality.py --before-rev 3ec700a --no-after --bones 30 10 20 50 100 \
        --sets horse_gallop samba dembones_bone horse_gallop@9 --out benchmarks/results/cpu_quality/before
    python benchmarks/quality.py --before-rev 3ec700a --bones 30 10 20 50 100 \
        --dembones-from benchmarks/results/cpu_quality/before/results.json
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # this checkout's warpskin, not an installed copy
sys.path.insert(0, str(HERE))
import compare  # noqa: E402  (the shared measurement functions)
from peak import run_measured  # noqa: E402  (wall and peak memory of a command, see there)

ROOT = HERE.parent


def warpskin_command(path: Path, bones: int, k: int, iterations: int | None, workdir: Path, tree: Path | None,
                     tag: str) -> dict:  # fmt: skip
    """:func:`warpskin_once`, run again once if it failed (a kernel build racing another process)."""
    result = warpskin_once(path, bones, k, iterations, workdir, tree, tag)
    if "error" in result:
        result = warpskin_once(path, bones, k, iterations, workdir, tree, tag) | {"retried": result["error"]}
    return result


def warpskin_once(path: Path, bones: int, k: int, iterations: int | None, workdir: Path, tree: Path | None,
                  tag: str) -> dict:  # fmt: skip
    """The whole ``warpskin decompose`` command from ``tree`` (None: this one), re-skinned by OpenUSD."""
    out = workdir / f"{path.stem}_{bones}_{tag}.usdc"
    report = workdir / f"{path.stem}_{bones}_{tag}.json"
    cmd = [
        sys.executable, "-m", "warpskin", "decompose", str(path), "-o", str(out), "--bones", str(bones),
        "--max-influences", str(k), "--report", str(report), "--quiet",
    ] + ([] if iterations is None else ["--iterations", str(iterations)])  # fmt: skip
    env = dict(os.environ)
    env["PYTHONPATH"] = str(tree or ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    with tempfile.TemporaryFile("w+") as err:
        # cwd: the temporary folder, never a checkout (``-m`` puts the cwd before PYTHONPATH).
        wall, peak, rc = run_measured(cmd, stdout=subprocess.DEVNULL, stderr=err, env=env, cwd=workdir)
        if rc != 0:
            err.seek(0)
            return {"error": err.read().strip().splitlines()[-1:] or "failed"}
    rep = json.loads(report.read_text())
    from warpskin.io import bake_points, load_animation
    from warpskin.metrics import reconstruction_error

    anim = load_animation(path)
    _, baked = bake_points(out, anim.time_codes)
    stats = reconstruction_error(anim.frames, baked, anim.bbox_diagonal())
    return {
        "seconds": wall, "solve_seconds": rep.get("solve_seconds", rep["seconds"]), "e_rms": stats.e_rms,
        "e_rms_report": rep["e_rms"], "max_error": stats.max_error, "iterations": rep["iterations"],
        "stopped_by": rep.get("stopped_by"),
        "history": rep["history"], "history_seconds": rep["history_seconds"], "peak_mib": peak,
    }  # fmt: skip


def dembones(path: Path, bones: int, k: int, iterations: int) -> dict:
    """Dem Bones' compute alone (compare.py's worker, without its per-iteration curve)."""
    cmd = [sys.executable, str(HERE / "compare.py"), "--worker", "dembones", str(path), str(bones), str(k),
           str(iterations), "--no-curve"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        return {"error": (proc.stderr.strip().splitlines() or [f"exit {proc.returncode}"])[-1]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def sequence(name: str, data: Path, workdir: Path) -> Path:
    """The stage for ``name``; ``NAME@F`` is NAME at F evenly spaced frames, written into ``workdir``."""
    if "@" not in name:
        return data / f"{name}.usdc"
    base, frames = name.split("@")
    from dataclasses import replace

    from warpskin.io import load_animation, write_animation

    anim = load_animation(data / f"{base}.usdc")
    pick = np.unique(np.linspace(0, anim.frame_count - 1, int(frames)).round().astype(int))
    sub = replace(anim, frames=anim.frames[pick], time_codes=anim.time_codes[pick])
    path = workdir / f"{base}_{len(pick)}f.usdc"
    write_animation(sub, path)
    return path


def earlier(path: Path | None, key: str) -> dict:
    """``{(set, bones): result}`` of ``key`` from an earlier results file."""
    if path is None:
        return {}
    rows = json.loads(path.read_text())["rows"]
    return {(r["set"], r["bones"]): r[key] for r in rows if key in r}


def fmt(value, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def table(rows: list[dict], title: str) -> str:
    lines = [
        f"### {title}", "",
        "| sequence | V | T | bones | E_RMS before | E_RMS after | Dem Bones E_RMS | before / Dem Bones | after / Dem Bones "
        "| s before (command) | s after (command) | Dem Bones s (compute) | rounds before | rounds after |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]  # fmt: skip
    for r in sorted(rows, key=lambda r: (r["set"], r["bones"])):
        b, a, d = r.get("before", {}), r.get("after", {}), r.get("dembones", {})
        ratio = a["e_rms"] / d["e_rms"] if "e_rms" in a and "e_rms" in d else None
        ratio0 = b["e_rms"] / d["e_rms"] if "e_rms" in b and "e_rms" in d else None
        lines.append(
            f"| {r['set']} | {r['vertices']} | {r['frames']} | {r['bones']} | {fmt(b.get('e_rms'), '.4f')} | "
            f"{fmt(a.get('e_rms'), '.4f')} | {fmt(d.get('e_rms'), '.4f')} | {fmt(ratio0, '.2f')} | {fmt(ratio, '.2f')} | "
            f"{fmt(b.get('seconds'), '.2f')} | {fmt(a.get('seconds'), '.2f')} | {fmt(d.get('seconds'), '.2f')} | "
            f"{_rounds(b)} | {_rounds(a)} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, default=compare.DATA)
    p.add_argument("--sets", nargs="+", default=list(compare.SETS))
    p.add_argument("--bones", nargs="+", type=int, default=list(compare.BONES))
    p.add_argument("--max-influences", type=int, default=4)
    p.add_argument("--iterations", type=int, default=30, help="Dem Bones' iterations (default 30)")
    p.add_argument("--warpskin-iterations", type=int,
                   help="cap warpskin's rounds (default: each tree's own default stop)")  # fmt: skip
    p.add_argument("--before-rev", help="git revision whose warpskin is 'before', run in the same pass")
    p.add_argument("--before-from", type=Path, help="take 'before' from this results.json instead")
    p.add_argument("--no-after", action="store_true", help="measure only 'before' (and Dem Bones): the baseline")
    p.add_argument("--dembones-from", type=Path, help="take Dem Bones' rows from this results.json")
    p.add_argument("--no-dembones", action="store_true")
    p.add_argument("--out", type=Path, default=HERE / "results" / "cpu_quality")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    from warpskin.io import load_animation

    old_before = earlier(args.before_from, "before")
    old_dembones = earlier(args.dembones_from, "dembones")
    rows: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        before_tree = None
        if args.before_rev:
            before_tree = tmp / "before"
            before_tree.mkdir()
            archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.before_rev, "warpskin"],
                                     capture_output=True, check=True).stdout  # fmt: skip
            subprocess.run(["tar", "-x", "-C", str(before_tree)], input=archive, check=True)
        # One throw-away run per tree so that Warp's kernel caches are warm, as for any installed user.
        first = sequence(args.sets[0], args.data, tmp)
        for tree in ([] if args.no_after else [None]) + ([before_tree] if before_tree else []):
            warpskin_command(first, min(args.bones), args.max_influences, 2, tmp, tree, "warmup")
        paths = {name: sequence(name, args.data, tmp) for name in args.sets}
        anims = {name: load_animation(path) for name, path in paths.items()}
        # Bones outer, sets inner: ``--bones 30 10 ...`` gives every sequence at 30 bones first.
        for bones in args.bones:
            for name in args.sets:
                path, anim = paths[name], anims[name]
                row = {"set": name, "vertices": anim.vertex_count, "frames": anim.frame_count, "bones": bones}
                if before_tree is not None:
                    row["before"] = warpskin_command(path, bones, args.max_influences, args.warpskin_iterations, tmp,
                                                     before_tree, "before")  # fmt: skip
                elif (name, bones) in old_before:
                    row["before"] = old_before[(name, bones)]
                if not args.no_after:
                    row["after"] = warpskin_command(path, bones, args.max_influences, args.warpskin_iterations, tmp, None,
                                                    "after")  # fmt: skip
                if (name, bones) in old_dembones:
                    row["dembones"] = old_dembones[(name, bones)]
                elif not args.no_dembones:
                    row["dembones"] = dembones(path, bones, args.max_influences, args.iterations)
                rows.append(row)
                write(rows, args)
                b, a, d = (row.get(key, {}) for key in ("before", "after", "dembones"))
                print(f"{name} B={bones}: before {fmt(b.get('e_rms'), '.4f')} in {fmt(b.get('seconds'), '.2f')} s | "
                      f"after {fmt(a.get('e_rms'), '.4f')} in {fmt(a.get('seconds'), '.2f')} s | "
                      f"Dem Bones {fmt(d.get('e_rms'), '.4f')} in {fmt(d.get('seconds'), '.2f')} s", flush=True)  # fmt: skip
    print(write(rows, args))
    return 0


def _rounds(run: dict) -> str:
    """Rounds run, and why they ended where the report says (older trees do not)."""
    by = run.get("stopped_by")
    return f"{run.get('iterations', '-')}" + (f" ({by})" if by else "")


def write(rows: list[dict], args) -> str:
    own = ("each tree's own default stop" if args.warpskin_iterations is None
           else f"warpskin capped at {args.warpskin_iterations} rounds")  # fmt: skip
    title = (f"K={args.max_influences}, Dem Bones {args.iterations} iterations, {own}, warpskin on "
             f"cpu; machine: {compare.machine()}")  # fmt: skip
    md = table(rows, title)
    (args.out / "results.md").write_text(md)
    meta = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    (args.out / "results.json").write_text(json.dumps({"machine": compare.machine(), "args": meta, "rows": rows},
                                                      indent=1, default=str))  # fmt: skip
    return md


if __name__ == "__main__":
    sys.exit(main())
