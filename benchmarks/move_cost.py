"""Split/merge events' cost: this tree's ``SSDRSolver.iterate`` against a baseline tree's, in one process.

    python benchmarks/move_cost.py --baseline /tmp/base --out benchmarks/results/cpu_move_cost

``--baseline`` is a checkout (e.g. ``git archive 0f99674 warpskin | tar -x -C /tmp/base``) whose
``warpskin/ssdr/solver.py`` and ``rebalance.py`` are loaded beside this tree's (the kernels are
shared). Per (file, bones): both solvers are initialised with the same seed (the same clustering:
checked), then each repeat restores that start and runs ``iterate`` with the baseline, this tree,
and this tree with moves off (``reseed_every=0``), interleaved. Recorded: the min seconds of
``iterate`` over the repeats, its rounds and its final E_RMS (the solver's history), and the
min over the repeats of the seconds spent in split/merge events (``_try_moves``, the part that
differs; less noisy on a shared machine than the whole ``iterate``).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import warpskin  # noqa: E402
from warpskin.ssdr.solver import SSDRSolver  # noqa: E402


def load_baseline(tree: Path):
    """The baseline's SSDRSolver: its solver.py and rebalance.py as modules of this tree's package."""
    ssdr = tree / "warpskin" / "ssdr"
    spec = importlib.util.spec_from_file_location("warpskin.ssdr.baseline_rebalance", ssdr / "rebalance.py")
    reb = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = reb
    spec.loader.exec_module(reb)
    code = (ssdr / "solver.py").read_text().replace("from .rebalance import", "from .baseline_rebalance import")
    mod = type(sys)("warpskin.ssdr.baseline_solver")
    mod.__package__ = "warpskin.ssdr"
    sys.modules[mod.__name__] = mod
    exec(compile(code, str(ssdr / "solver.py"), "exec"), mod.__dict__)
    return mod.SSDRSolver


def timed_events(cls) -> list[float]:
    """Wrap ``cls._try_moves`` to record each split/merge event's seconds (the part that differs)."""
    spent: list[float] = []
    inner = cls._try_moves

    def wrapped(self, *a, **k):
        t = time.perf_counter()
        try:
            return inner(self, *a, **k)
        finally:
            spent.append(time.perf_counter() - t)

    cls._try_moves = wrapped
    return spent


def snapshot(s) -> list[np.ndarray]:
    st = s.weights
    return [a.numpy().copy() for a in (st.indices, st.weights, st.errors, st.extra, s.transforms)]


def restore(s, snap) -> None:
    st = s.weights
    for a, v in zip((st.indices, st.weights, st.errors, st.extra, s.transforms), snap):
        a.assign(v)
    s.history, s.history_seconds = [], []
    if hasattr(s, "_host"):
        del s._host  # the baseline's cached host copy: each run pays for its own


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", required=True)
    ap.add_argument("--files", nargs="+", default=["horse_gallop", "samba", "dembones_bone"])
    ap.add_argument("--bones", nargs="+", type=int, default=[30, 50, 100])
    ap.add_argument("--data", default=os.environ.get("WARPSKIN_DATA", str(ROOT.parent / "shared" / "data")))
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    Base = load_baseline(Path(args.baseline).resolve())
    spent = {"baseline": timed_events(Base), "this": timed_events(SSDRSolver)}
    rows = []
    for name in args.files:
        anim = warpskin.load_animation(str(Path(args.data) / f"{name}.usdc"))
        for bones in args.bones:
            solvers = {"baseline": Base(anim, bones), "this": SSDRSolver(anim, bones)}
            for s in solvers.values():
                s.initialize(seed=0)
            snaps = {k: snapshot(s) for k, s in solvers.items()}
            same = all(np.array_equal(a, b) for a, b in zip(snaps["baseline"], snaps["this"]))
            runs = {k: [] for k in ("baseline", "this", "this_no_moves")}
            for _ in range(args.repeats):
                for key in runs:
                    s = solvers["baseline" if key == "baseline" else "this"]
                    restore(s, snaps["baseline" if key == "baseline" else "this"])
                    s.reseed_every = 0 if key == "this_no_moves" else 5
                    events = spent["baseline" if key == "baseline" else "this"]
                    events.clear()
                    t = time.perf_counter()
                    r = s.iterate()
                    t = time.perf_counter() - t
                    runs[key].append((t, r, s.history[-1], getattr(s, "reseeded", 0), sum(events), len(events)))
            row = {"file": name, "bones": bones, "same_start": same}
            for key, v in runs.items():
                row[key] = {"seconds": min(x[0] for x in v), "all_seconds": [round(x[0], 3) for x in v],
                            "rounds": v[0][1], "e_rms": v[0][2], "reseeded": v[0][3],
                            "event_seconds": min(x[4] for x in v), "events": v[0][5]}
            rows.append(row)
            print(json.dumps(row), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cpu = platform.processor() or platform.machine()
    machine = f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"
    (out / "results.json").write_text(json.dumps({"machine": machine, "argv": sys.argv, "rows": rows}, indent=1))
    head = ["file", "bones", "E_RMS baseline", "E_RMS this", "E_RMS no moves", "s baseline", "s this", "s no moves",
            "this / baseline", "events s baseline", "events s this", "events"]  # fmt: skip
    lines = [f"### iterate seconds (min of {args.repeats}), baseline {args.baseline} vs this tree, cpu; {machine}", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]  # fmt: skip
    for r in rows:
        b, t, n = r["baseline"], r["this"], r["this_no_moves"]
        cells = [r["file"], r["bones"], *(f"{x['e_rms']:.4f}" for x in (b, t, n)),
                 *(f"{x['seconds']:.2f}" for x in (b, t, n)), f"{t['seconds'] / b['seconds']:.3f}",
                 f"{b['event_seconds']:.2f}", f"{t['event_seconds']:.2f}", f"{b['events']} / {t['events']}"]  # fmt: skip
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    (out / "results.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
