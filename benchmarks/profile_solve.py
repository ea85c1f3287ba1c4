"""Where one decompose of a real file spends its time: first call, warm call, kernels, host.

    python benchmarks/profile_solve.py ../shared/data/horse_gallop.usdc --bones 30 --device cuda:0
    python benchmarks/profile_solve.py 1000000x100 --bones 50 --device cuda:0   # synthetic N x T

Runs the same seeded decompose three times in one process:
1. cold: includes the one-off costs of a process (module loads, CUDA context), under
   cProfile (by cumulative time: where the first solve's extra time goes);
2. warm, with Warp's CUDA kernel timing: per-kernel time of the upload +
   initialisation window and of the rounds, against the window's wall time
   (a GPU that is mostly idle means the host is the bottleneck);
3. warm, under cProfile: the host functions that take the time.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import pstats
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from scale import ProfileWindow, _kernel_table  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # this checkout's warpskin, not an installed copy


def phases(report: dict) -> dict:
    """The phase seconds of a decompose report."""
    return {k: round(v, 4) for k, v in report.items() if k.endswith("seconds") and k != "history_seconds"}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("path", help="an animation file, or NxT for a synthetic articulated sequence")
    ap.add_argument("--bones", type=int, default=30)
    ap.add_argument("--max-influences", type=int, default=4)
    ap.add_argument("--iterations", type=int, default=30)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--top", type=int, default=20, help="host functions to list")
    ap.add_argument("--out", help="write the figures as JSON here")
    args = ap.parse_args(argv)

    import warpskin
    import warp as wp

    if Path(args.path).exists() or "x" not in args.path:
        anim = warpskin.load_animation(args.path)
    else:
        from warpskin import synthetic

        n, t = (int(v) for v in args.path.split("x"))
        anim, _, _ = synthetic.articulated(n, t, args.bones, seed=0, max_influences=args.max_influences)
    opts = dict(bones=args.bones, max_influences=args.max_influences, iterations=args.iterations, seed=0,
                device=args.device)

    start = time.perf_counter()
    first = cProfile.Profile()
    first.enable()
    cold = warpskin.decompose(anim, **opts).report.to_dict()
    first.disable()
    out = {"cold": phases(cold), "cold_wall": time.perf_counter() - start, "e_rms": cold["e_rms"]}
    text = io.StringIO()
    pstats.Stats(first, stream=text).sort_stats("cumulative").print_stats(args.top + 15)
    out["cold_host_top"] = text.getvalue()

    cuda = wp.get_device(args.device).is_cuda
    if cuda:
        window = ProfileWindow(start=1, stop=args.iterations)
        window.begin()
        warm = warpskin.decompose(anim, callback=window, **opts).report.to_dict()
        init_ms = sum(r.elapsed for r in window.init_results)
        rounds_ms = sum(r.elapsed for r in window.results)
        frames_bytes = anim.vertex_count * anim.frame_count * 12
        out["warm"] = phases(warm)
        out["kernel_ms_upload_init_round1"] = init_ms
        out["kernel_ms_rounds"] = rounds_ms
        out["init_kernels"] = _kernel_table(window.init_results, 1, frames_bytes, wp.get_device(args.device))[:12]
        out["round_kernels"] = _kernel_table(window.results, args.iterations - 1, frames_bytes,
                                             wp.get_device(args.device))[:8]

    prof = cProfile.Profile()
    prof.enable()
    again = warpskin.decompose(anim, **opts).report.to_dict()
    prof.disable()
    out["profiled"] = phases(again)
    text = io.StringIO()
    pstats.Stats(prof, stream=text).sort_stats("tottime").print_stats(args.top)
    out["host_top"] = text.getvalue()

    for key in ("cold", "warm", "profiled"):
        if key in out:
            print(f"{key:9s} {out[key]}")
    if cuda:
        print(f"kernel time, upload + init + round 1: {out['kernel_ms_upload_init_round1']:.1f} ms; "
              f"rounds 2..{args.iterations}: {out['kernel_ms_rounds']:.1f} ms")
        for row in out["init_kernels"]:
            print(f"  init  {row['kernel'][:60]:60s} {row['launches_per_round']:6.0f} x  {row['ms_per_round']:8.2f} ms")
        for row in out["round_kernels"]:
            print(f"  round {row['kernel'][:60]:60s} {row['launches_per_round']:6.1f} x  {row['ms_per_round']:8.3f} ms")
    print(out["host_top"])
    print("cold (the process's first solve), by cumulative time:")
    print(out["cold_host_top"])
    if args.out:
        Path(args.out).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
