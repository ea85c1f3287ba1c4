"""Where the alternation stops: the round cap against the tolerance (issue 20, item 1).

    python benchmarks/stopping.py --sets horse_gallop dembones_bone horse_gallop@9 samba \
        --bones 10 20 30 50 100 --out benchmarks/results/cpu_stopping

Runs the seeded solver (clustering, then :meth:`SSDRSolver.iterate`) on each
set and bone count once per configuration, in this process, one after the
other. A configuration is ``NAME=JSON``: ``iterations`` and ``tolerance`` go to
``iterate``, everything else to :class:`SSDRSolver` (e.g. ``rest_from``). The
default compares the defaults before session 12 (a 30-round cap, tolerance
1e-3, which every shared run hit) with today's (tolerance 1e-2, cap 100). Recorded per row: rounds run, whether the run
ended by the tolerance or at the cap, the solver's own final E_RMS (not
re-skinned: compare rows with each other) and the process CPU seconds of the
rounds. ``NAME@F`` is NAME at F evenly spaced frames.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # this checkout's warpskin, not an installed copy
DEFAULT_CONFIGS = ['cap_30={"iterations": 30, "tolerance": 0.001}', "default={}"]


def load_set(name: str, data: Path):
    """The animation of ``name``; ``NAME@F`` keeps F evenly spaced frames."""
    from warpskin import load_animation

    base, _, frames = name.partition("@")
    anim = load_animation(data / f"{base}.usdc")
    if not frames:
        return anim
    pick = np.unique(np.linspace(0, anim.frame_count - 1, int(frames)).round().astype(int))
    return replace(anim, frames=anim.frames[pick], time_codes=anim.time_codes[pick])


def run(anim, bones: int, config: dict) -> dict:
    from warpskin.ssdr.solver import ROUND_CAP, TOLERANCE, SSDRSolver

    options = dict(config)
    cap, tolerance = int(options.pop("iterations", ROUND_CAP)), float(options.pop("tolerance", TOLERANCE))
    solver = SSDRSolver(anim, bones, **options)
    solver.initialize(seed=0)
    start = time.process_time()
    rounds = solver.iterate(iterations=cap, tolerance=tolerance)
    return {"rounds": rounds, "cap": cap, "tolerance": tolerance, "stopped_by": solver.stopped_by,
            "e_rms": solver.history[-1], "cpu_seconds": time.process_time() - start}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=os.environ.get("WARPSKIN_DATA", str(ROOT.parent / "shared" / "data")))
    ap.add_argument("--sets", nargs="+", default=["horse_gallop", "samba"])
    ap.add_argument("--bones", nargs="+", type=int, default=[30])
    ap.add_argument("--configs", nargs="+", default=DEFAULT_CONFIGS, help="NAME=JSON, the first is the reference")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    configs = {}
    for item in args.configs:
        name, _, text = item.partition("=")
        configs[name] = json.loads(text or "{}")
    rows = []
    for set_name in args.sets:
        anim = load_set(set_name, Path(args.data))
        for bones in args.bones:
            row = {"set": set_name, "bones": bones, "runs": {}}
            for name, config in configs.items():
                got = row["runs"][name] = run(anim, bones, config)
                print(f"{set_name} B={bones} {name}: {got['rounds']} rounds ({got['stopped_by']}), "
                      f"E_RMS {got['e_rms']:.4f}, {got['cpu_seconds']:.2f} s CPU", flush=True)  # fmt: skip
            rows.append(row)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    command = "python benchmarks/stopping.py " + " ".join(sys.argv[1:] if argv is None else argv)
    meta = {"command": command, "cpu": platform.processor() or platform.machine(), "cpu_count": os.cpu_count(),
            "threads": os.environ.get("WARPSKIN_THREADS"), "configs": configs, "rows": rows}  # fmt: skip
    (out / "results.json").write_text(json.dumps(meta, indent=1))
    names = list(configs)
    head = " | ".join(f"{n}: rounds (ended by) / E_RMS / CPU s" for n in names)
    lines = [f"# Round cap against tolerance, {meta['cpu']}, {meta['cpu_count']} cores", "", f"`{command}`", "",
             "Configurations: " + "; ".join(f"`{n}` = `{json.dumps(c)}`" for n, c in configs.items()), "",
             "The solver's own E_RMS (not re-skinned); the last column: the last configuration's E_RMS over the first's.", "",
             f"| set | bones | {head} | E_RMS ratio |", "|---|---|" + "---|" * len(names) + "---|"]  # fmt: skip
    for row in rows:
        cells = [f"{r['rounds']} ({r['stopped_by']}) / {r['e_rms']:.4f} / {r['cpu_seconds']:.2f}"
                 for r in (row["runs"][n] for n in names)]  # fmt: skip
        ratio = row["runs"][names[-1]]["e_rms"] / row["runs"][names[0]]["e_rms"]
        lines.append(f"| {row['set']} | {row['bones']} | " + " | ".join(cells) + f" | {ratio:.3f} |")
    (out / "results.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'results.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
