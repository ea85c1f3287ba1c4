"""Where one warm CPU decompose spends its kernel time, launch by launch.

    python benchmarks/cpu_kernels.py ../shared/data/horse_gallop.usdc --bones 30 --out benchmarks/results/cpu_kernels

Warp's kernel timing is CUDA's only; a CPU launch is synchronous, so this wraps warpskin's
launcher (``kernels.launch.launch``, the whole split launch over the cores) and Warp's own
``wp.launch`` from the main thread (the launches that are not split) with a clock, after one
untimed decompose (modules loaded, caches warm). Recorded per kernel: calls, wall
milliseconds, milliseconds a call; and the decompose's own seconds, wall and kernels' sum.
"""

from __future__ import annotations

import argparse
import collections
import os
import platform
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # this checkout's warpskin, not an installed copy
sys.path.insert(0, str(Path(__file__).resolve().parent))
from command_time import write_results  # noqa: E402  (the results files every benchmark writes)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("path", help="an animation file")
    ap.add_argument("--bones", type=int, default=30)
    ap.add_argument("--top", type=int, default=12, help="kernels to list")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)

    import warp as wp

    import warpskin
    import warpskin.kernels.launch as kl

    anim = warpskin.load_animation(args.path)
    warpskin.decompose(anim, bones=args.bones, seed=0)  # untimed: modules loaded, caches warm
    stats: dict = collections.defaultdict(lambda: [0, 0.0])
    local = threading.local()
    split, plain = kl.launch, wp.launch

    def timed_split(kernel, *a, **k):
        local.inside = True
        start = time.perf_counter()
        try:
            split(kernel, *a, **k)
        finally:
            local.inside = False
        entry = stats[kernel.key]
        entry[0] += 1
        entry[1] += time.perf_counter() - start

    def timed_plain(kernel, *a, **k):
        if getattr(local, "inside", False) or threading.current_thread() is not threading.main_thread():
            return plain(kernel, *a, **k)  # a chunk of a split launch: timed as the whole above
        start = time.perf_counter()
        result = plain(kernel, *a, **k)
        entry = stats[kernel.key]
        entry[0] += 1
        entry[1] += time.perf_counter() - start
        return result

    # The modules that imported the launcher by name hold their own reference to it.
    for name, module in list(sys.modules.items()):
        if name.startswith("warpskin") and getattr(module, "launch", None) is split:
            module.launch = timed_split
    wp.launch = timed_plain
    start = time.perf_counter()
    result = warpskin.decompose(anim, bones=args.bones, seed=0)
    wall = time.perf_counter() - start
    rows = sorted(({"kernel": k, "calls": n, "ms": s * 1e3, "ms_per_call": s * 1e3 / n} for k, (n, s) in stats.items()),
                  key=lambda r: -r["ms"])  # fmt: skip
    total = sum(r["ms"] for r in rows)
    command = "python benchmarks/cpu_kernels.py " + " ".join(sys.argv[1:] if argv is None else argv)
    meta = {"command": command, "cpu": platform.processor() or platform.machine(), "cpu_count": os.cpu_count(),
            "file": Path(args.path).name, "bones": args.bones, "e_rms": result.report.e_rms,
            "rounds": result.report.iterations, "wall_seconds": wall, "solve_seconds": result.report.seconds,
            "kernel_ms": total, "kernels": rows}  # fmt: skip
    title = f"Kernel time of one warm decompose, {meta['file']}, {args.bones} bones ({meta['cpu']}, {meta['cpu_count']} cores)"
    lines = [f"Wall {wall:.3f} s (the report's {result.report.seconds:.3f} s), kernels {total / 1e3:.3f} s; "
             f"E_RMS {result.report.e_rms:.4f}, {result.report.iterations} rounds.", "",
             "| kernel | calls | ms | ms a call |", "|---|---|---|---|"]  # fmt: skip
    lines += [f"| {r['kernel']} | {r['calls']} | {r['ms']:.1f} | {r['ms_per_call']:.3f} |" for r in rows[: args.top]]
    print(write_results(args.out, meta, title, lines, stem=f"{Path(args.path).stem}_{args.bones}").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
