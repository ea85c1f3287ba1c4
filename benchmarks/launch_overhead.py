"""What a CPU launch costs on one thread and split over the cores, by the work in it.

    python benchmarks/launch_overhead.py --out benchmarks/results/cpu_launch_overhead

A kernel over the horse's 8431 vertices whose every thread takes ``work`` sines, launched
``--calls`` times each way, interleaved: ``wp.launch`` on one thread, and warpskin's
launcher split over the cores (``kernels.launch.launch``: the calling thread runs one chunk,
a pool the others). Where the split is slower, the pool's hand-off (a wake-up and the
arguments packed again) costs more than the work it shares: those are the launches
that callers keep whole (``min_chunk``).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # this checkout's warpskin, not an installed copy
sys.path.insert(0, str(Path(__file__).resolve().parent))

import warp as wp  # noqa: E402
from command_time import write_results  # noqa: E402  (the results files every benchmark writes)

from warpskin.kernels.launch import cpu_threads, launch  # noqa: E402


@wp.kernel
def _sines(offset: int, a: wp.array(dtype=float), b: wp.array(dtype=float), work: int):
    i = wp.tid() + offset
    s = float(0.0)
    for r in range(work):
        s = s + wp.sin(b[i] + float(r))
    a[i] = s


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--vertices", type=int, default=8431)
    ap.add_argument("--work", type=int, nargs="+", default=[0, 1, 4, 16, 64])
    ap.add_argument("--calls", type=int, default=1000)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)

    wp.config.quiet = True
    wp.init()
    n = args.vertices
    a, b = wp.zeros(n, dtype=float, device="cpu"), wp.zeros(n, dtype=float, device="cpu")
    wp.load_module(_sines.module, device="cpu")
    rows = []
    for work in args.work:
        best = {"one thread": float("inf"), "split": float("inf")}
        for _ in range(3):  # interleaved rounds, the best of each way
            for way in best:
                start = time.perf_counter()
                for _ in range(args.calls):
                    if way == "split":
                        launch(_sines, n, [a, b, work], "cpu")
                    else:
                        wp.launch(_sines, dim=n, inputs=[0, a, b, work], device="cpu")
                best[way] = min(best[way], (time.perf_counter() - start) / args.calls)
        rows.append({"work": work, "one_thread_us": best["one thread"] * 1e6, "split_us": best["split"] * 1e6})
        print(f"work {work}: one thread {rows[-1]['one_thread_us']:.1f} us, split {rows[-1]['split_us']:.1f} us")

    command = "python benchmarks/launch_overhead.py " + " ".join(sys.argv[1:] if argv is None else argv)
    machine = f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, {cpu_threads()} threads"
    meta = {"command": command, "machine": machine, "vertices": n, "calls": args.calls, "rows": rows}
    title = f"One CPU launch over {n} threads, one thread against split ({machine})"
    table = ["Best of 3 interleaved rounds of the calls, microseconds a launch; `work`: sines a thread.", "",
             "| work | one thread us | split us |", "|---|---|---|"]  # fmt: skip
    table += [f"| {r['work']} | {r['one_thread_us']:.1f} | {r['split_us']:.1f} |" for r in rows]
    print(f"wrote {write_results(args.out, meta, title, table)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
