"""E_RMS against the split/merge split's point cap (``rebalance.SPLIT_POINT_FRAMES``).

    python benchmarks/split_cap.py --files horse_gallop samba --cases 20000x200x50 --caps 20 18 17 --out DIR

A split fits its rigid 2-means on at most 2^cap (vertex, frame) pairs of the
cluster it splits (evenly spaced members); the trial rounds then judge the
move. This runs ``warpskin.decompose`` (its defaults: tolerance for the real
files, ``--iterations`` rounds for the synthetic rigs, ``--bones`` bones,
K=4, seed 0) for each cap on each input, on ``--device``, and records E_RMS
and seconds. A cap only changes a run whose clusters hold more than
2^cap / T vertices.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # this checkout's warpskin, not an installed copy
sys.path.insert(0, str(HERE))
from compare import machine  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--files", nargs="*", default=["horse_gallop", "samba"], help="sequences in --data")
    ap.add_argument("--data", type=Path, default=HERE.parent.parent / "shared" / "data")
    ap.add_argument("--cases", nargs="*", default=["20000x200x50", "50000x200x50", "60000x300x100"],
                    help="synthetic articulated rigs NxTxB")  # fmt: skip
    ap.add_argument("--caps", nargs="+", type=int, default=[20, 18, 17], help="log2 of the cap")
    ap.add_argument("--bones", type=int, default=30, help="bones for the real files")
    ap.add_argument("--iterations", type=int, default=30, help="rounds for the synthetic rigs")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)

    import warpskin
    from warpskin import synthetic
    from warpskin.ssdr import rebalance

    inputs = []
    for name in args.files:
        path = args.data / f"{name}.usdc"
        if not path.is_file():
            print(f"skipping {name}: {path} not found", file=sys.stderr)
            continue
        inputs.append((name, lambda p=path: warpskin.load_animation(p), args.bones, {}))
    for case in args.cases:
        n, t, b = map(int, case.split("x"))
        make = lambda n=n, t=t, b=b: synthetic.articulated(n, t, b, seed=0, max_influences=4)[0]  # noqa: E731
        inputs.append((case, make, b, {"iterations": args.iterations}))
    rows = []
    for name, make, bones, extra in inputs:
        anim = make()
        for cap in args.caps:
            rebalance.SPLIT_POINT_FRAMES = 1 << cap
            start = time.perf_counter()
            result = warpskin.decompose(anim, bones, max_influences=4, device=args.device, seed=0, **extra)
            row = {"input": name, "cap": cap, "bones": bones, "e_rms": result.report.e_rms,
                   "seconds": time.perf_counter() - start, **extra}  # fmt: skip
            rows.append(row)
            print(json.dumps(row), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps({"machine": machine(), "device": args.device, "rows": rows}, indent=1))
    lines = [f"### split cap, `warpskin.decompose` on {args.device}; {machine()}", "",
             "| input | bones | cap | E_RMS | seconds |", "|---|---|---|---|---|"]  # fmt: skip
    lines += [f"| {r['input']} | {r['bones']} | 2^{r['cap']} | {r['e_rms']:.6f} | {r['seconds']:.2f} |" for r in rows]
    (args.out / "results.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out / 'results.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
