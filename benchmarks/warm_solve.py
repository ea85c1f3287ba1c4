"""Warm solves of one file in one process: their median and fastest seconds, by phase.

    python benchmarks/warm_solve.py ../shared/data/horse_gallop.usdc --bones 30 --device cuda:0 --repeats 9

One untimed solve first (modules loaded, memory pool warm), then ``--repeats`` solves as the
decompose command runs them (``SSDRSolver(...)`` plus ``solve()``: upload, clustering, rounds
to the tolerance, the result back on the host), each timed on the host clock. For A/B runs of
two trees or settings, run this alternately in separate processes (``benchmarks/gpu/run_step.sh
variants``); every run must end at the same E_RMS where the change is meant to keep results.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # as the CLI does (warpskin/cli.py says why)

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # this checkout's warpskin, not an installed copy


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("path", help="an animation file")
    ap.add_argument("--bones", type=int, default=30)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--out", help="write the figures as JSON here")
    args = ap.parse_args(argv)

    import warpskin
    from warpskin.ssdr.solver import SSDRSolver

    anim = warpskin.load_animation(args.path)
    runs = []
    for attempt in range(args.repeats + 1):
        start = time.perf_counter()
        solver = SSDRSolver(anim, args.bones, device=args.device)
        result = solver.solve(seed=0)
        seconds = time.perf_counter() - start
        report = result.report
        if attempt:
            runs.append({"seconds": seconds, "e_rms": report.e_rms, "rounds": report.iterations,
                         **{k: v for k, v in solver.phases.items() if k.endswith("seconds")}})  # fmt: skip
    phases = [k for k in runs[0] if k.endswith("seconds")]
    summary = {k: statistics.median(r[k] for r in runs) for k in phases}
    fastest = min(r["seconds"] for r in runs)
    e_rms = sorted({r["e_rms"] for r in runs})
    print(f"{Path(args.path).stem} {args.bones} bones on {args.device}: median "
          + " ".join(f"{k.replace('_seconds', '') if k != 'seconds' else 'solve'} {v:.4f}" for k, v in summary.items())
          + f" s, fastest {fastest:.4f} s, E_RMS {e_rms[0]!r}" + (" (varies!)" if len(e_rms) > 1 else "")
          + f", {runs[0]['rounds']} rounds, {len(runs)} runs")  # fmt: skip
    if args.out:
        Path(args.out).write_text(json.dumps({"path": args.path, "bones": args.bones, "device": args.device,
                                              "median": summary, "fastest": fastest, "runs": runs}, indent=1))  # fmt: skip


if __name__ == "__main__":
    main()
