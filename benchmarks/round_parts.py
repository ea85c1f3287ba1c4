"""What the two big kernels of a round cost, and what part of each: one device, one process.

    python benchmarks/round_parts.py ../shared/data/horse_gallop.usdc --bones 30 --device cuda:0 --out DIR

A seeded solver runs its clustering and ``--rounds`` rounds of a real file; then, from that
state, each variant below runs ``--repeats`` times (timed by the host around a synchronise,
the variants interleaved so that the host's noise hits them alike) and the median is kept:

- the weight solve as the rounds run it (2 swap passes), with 1 and with 0 passes, and with
  the frames cut to a quarter (the frame pass's share; its weights are not the solve's);
- the transform update as the rounds run it (2 Gauss-Seidel sweeps), with 1 sweep, and with
  each schedule of :func:`warpskin.ssdr.kernels_transforms.transform_schedule` (first checked
  to give the same transforms bit for bit).

Only timings: no variant's result is kept. On CUDA every thread of a small mesh's weight
solve runs at once, so the kernel takes as long as its slowest warp: what the variants remove
from the median shows which part of a vertex's work sets that.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # this checkout's warpskin, not an installed copy


def arguments(doc: str, device: bool = True) -> argparse.ArgumentParser:
    """The options of a benchmark that times variants from a solver's state after some rounds."""
    ap = argparse.ArgumentParser(description=doc.split("\n")[0])
    ap.add_argument("path")
    ap.add_argument("--bones", type=int, default=30)
    ap.add_argument("--rounds", type=int, default=20, help="rounds run before the timings")
    ap.add_argument("--repeats", type=int, default=30)
    if device:
        ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", required=True)
    return ap


def time_interleaved(variants: dict, repeats: int, device) -> dict[str, list[float]]:
    """Each variant's seconds, ``repeats`` runs interleaved (the host's noise hits them alike),
    timed by the host around a synchronise; every variant runs once first (modules loaded)."""
    import warp as wp

    times: dict[str, list[float]] = {name: [] for name in variants}
    for run in variants.values():
        run()
    wp.synchronize_device(device)
    for _ in range(repeats):
        for name, run in variants.items():
            start = time.perf_counter()
            run()
            wp.synchronize_device(device)
            times[name].append(time.perf_counter() - start)
    return times


def main(argv: list[str] | None = None) -> int:
    args = arguments(__doc__).parse_args(argv)

    import warp as wp

    import warpskin
    from warpskin.ssdr import kernels_weights as kw
    from warpskin.ssdr.solver import SSDRSolver

    s = SSDRSolver(warpskin.load_animation(args.path), args.bones, device=args.device)
    s.initialize(seed=0)
    s.iterate(iterations=args.rounds)
    d, sub, step = s.data, s.subspace, s.weights
    quarter = max(1, d.frames.shape[0] // 4)
    cut_frames, cut_transforms = d.frames[:quarter], wp.clone(s.transforms[:quarter])

    def weights(swaps: int, frames=d.frames, transforms=s.transforms):
        def run():
            kw.solve_weights(frames, d.rest, transforms, step.gram_q, sub.coeffs, step._basis, d.traj_sq,
                             d.adj_offsets, d.adj, step.extra, step.indices, step.weights, step.neighbour_weights,
                             step.next_indices, step.next_weights, step.errors, rest_rhs=step._rest_rhs,
                             rows=step._rows if frames is d.frames else None, rank=step.screen_rank, swaps=swaps)  # fmt: skip
        return run

    # The transform update from the moments of the current weights, on a copy of the transforms.
    s.fitter.moments(step.indices, step.weights, args.bones)
    scratch = wp.clone(s.transforms)

    def update(sweeps: int, schedule: str | None = None):
        def run():
            s.fitter.schedule = schedule
            s.fitter.update(scratch, sweeps)
            s.fitter.schedule = None
        return run

    # Every schedule of the transform update from the same start: the same transforms bit for bit.
    start = wp.clone(s.transforms)
    same = {}
    for schedule in ("frames", "lanes", "levels"):
        wp.copy(scratch, start)
        update(2, schedule)()
        same[schedule] = scratch.numpy()
    same = {name: bool((m == same["frames"]).all()) for name, m in same.items()}
    print("transform update schedules equal to frames bit for bit:", same)

    variants = {
        "weight solve, 2 swap passes (the rounds')": weights(2),
        "weight solve, 1 swap pass": weights(1),
        "weight solve, no swap search": weights(0),
        f"weight solve, 2 swap passes, {quarter} of {d.frames.shape[0]} frames": weights(2, cut_frames, cut_transforms),
        "transform update, 2 sweeps (the rounds')": update(2),
        "transform update, 1 sweep": update(1),
        "transform update, 2 sweeps, a thread a frame": update(2, "frames"),
        "transform update, 2 sweeps, a warp a frame": update(2, "lanes"),
    }
    times = time_interleaved(variants, args.repeats, s.device)
    device = wp.get_device(s.device)
    where = device.name if device.is_cuda else f"{platform.processor() or platform.machine()}, CPU"
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    command = "python benchmarks/round_parts.py " + " ".join(sys.argv[1:] if argv is None else argv)
    rows = {name: 1e3 * statistics.median(t) for name, t in times.items()}
    (out / "results.json").write_text(json.dumps({"command": command, "device": where, "median_ms": rows,
                                                  "schedules_equal": same, "all_seconds": times}, indent=1))  # fmt: skip
    lines = [f"# A round's two big kernels, {Path(args.path).stem}, {args.bones} bones, after {args.rounds} rounds ({where})",
             "", f"`{command}`", "", f"Median of {args.repeats} interleaved runs, host clock around a synchronise.", "",
             "| variant | ms |", "|---|---|"] + [f"| {name} | {ms:.3f} |" for name, ms in rows.items()]  # fmt: skip
    (out / "results.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines[-len(rows) - 2:]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
