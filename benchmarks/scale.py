"""How warpskin's cost grows: seconds per iteration against vertices, frames and bones.

Large procedural sequences (``warpskin.synthetic.articulated``: a random tree
of bones with a quad tube each) decomposed with a fixed number of iterations
(tolerance 0), one configuration at a time, in one process:

    python benchmarks/scale.py --device cuda:0 --profile --sweep-iterations 5   # headline + sweeps
    python benchmarks/scale.py --device cuda:0 --only 1000000x1000x100
    python benchmarks/scale.py --device cpu --quick                # a small CPU sweep

For each run: phase seconds (upload, initialisation, iterations), seconds per
iteration, E_RMS, peak device memory (Warp's memory pool high-water mark on
CUDA) and a per-kernel time profile of one iteration (Warp's CUDA timing),
with the bytes the dominant kernel must read and the bandwidth that implies.
Writes JSON (``--out``) and prints a markdown table.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


HERE = Path(__file__).resolve().parent

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # this checkout's warpskin, not an installed copy

HEADLINE = (1_000_000, 1000, 100)
# Around a 100k-vertex, 100-frame, 50-bone base: each sweep varies one of N, T, B
# (the headline case is the 1M x 1000 x 100 corner).
SWEEPS = {
    "vertices": [(n, 100, 50) for n in (100_000, 250_000, 500_000, 1_000_000)],
    "frames": [(100_000, t, 50) for t in (100, 250, 500, 1000)],
    "bones": [(100_000, 100, b) for b in (25, 50, 100, 200)],
}
QUICK = {"vertices": [(n, 40, 20) for n in (5_000, 10_000, 20_000)], "frames": [(10_000, t, 20) for t in (20, 40, 80)]}


def parse(text: str) -> tuple[int, int, int]:
    n, t, b = (int(x) for x in text.lower().split("x"))
    return n, t, b


def run_one(n: int, t: int, b: int, k: int, iterations: int, device: str, profile: bool,
            host_profile: int = 0) -> dict:
    import cProfile
    import io
    import pstats

    import warp as wp

    import warpskin
    from warpskin import synthetic

    start = time.perf_counter()
    anim, _, _ = synthetic.articulated(n, t, b, seed=0, max_influences=k)
    generate = time.perf_counter() - start
    dev = wp.get_device(device)
    if dev.is_cuda:
        wp.synchronize_device(dev)
        base = wp.get_mempool_used_mem_current(dev)
    window = ProfileWindow(start=1, stop=3) if profile and dev.is_cuda else None
    if window is not None:
        window.begin()
    host = cProfile.Profile() if host_profile else None
    if host is not None:
        host.enable()
    result = warpskin.decompose(
        anim, b, max_influences=k, iterations=iterations, tolerance=0.0, device=device, callback=window,
    )
    if host is not None:
        host.disable()
    rep = result.report.to_dict()
    row = {
        "vertices": n, "frames": t, "bones": b, "max_influences": k, "iterations": rep["iterations"],
        "e_rms": rep["e_rms"], "seconds": rep["seconds"], "generate_seconds": generate,
        "upload_seconds": rep["upload_seconds"], "init_seconds": rep["init_seconds"],
        "iterate_seconds": rep["iterate_seconds"],
        # Rounds after the first (which has no transform fit): the steady cost of one iteration.
        "seconds_per_iteration": _steady_round(rep["history_seconds"], rep["iterate_seconds"]),
        "frames_gib": anim.frames.nbytes / 2**30, "device": str(dev),
        # Seconds since the rounds began, after each counted round: a jump is a split/merge
        # event (its trial rounds are not counted when it is undone) or a rejected momentum step.
        "round_clock": [round(x, 4) for x in rep["history_seconds"]],
    }
    if host is not None:
        # Where the host spends the solve (on CUDA, a read of a device value also waits for
        # the kernels before it: those lines hold GPU time, the others are host work).
        text = io.StringIO()
        pstats.Stats(host, stream=text).sort_stats("tottime").print_stats(host_profile)
        # And warpskin's own functions by time including their callees: which step of a
        # split/merge event (planning, splitting, trial rounds, restoring) holds its seconds.
        pstats.Stats(host, stream=text).sort_stats("cumulative").print_stats("warpskin", host_profile)
        row["host_profile"] = text.getvalue()
    if dev.is_cuda:
        row["peak_device_gib"] = (wp.get_mempool_used_mem_high(dev) - base) / 2**30
        row["device_total_gib"] = dev.total_memory / 2**30
    if window is not None:
        row["profile"] = window.summary(anim.frames.nbytes, dev)
    del anim, result
    return row


def _steady_round(clock: list[float], total: float) -> float:
    if len(clock) >= 2:
        return (clock[-1] - clock[0]) / (len(clock) - 1)
    return total / max(len(clock), 1)


# Bytes per second each card's memory can move (the vendors' figures), for the bandwidth analysis.
PEAK_BANDWIDTH = {"H100 80GB HBM3": 3.35e12, "H100 PCIe": 2.0e12, "H200": 4.8e12, "A100": 2.0e12}


#: Kernels that read all the frames once per launch (names as Warp reports them).
FRAME_KERNELS = ("_frame_moments", "solve_weights", "_skin_error_blocks", "_project", "_trajectory_norms", "_normalise")


def card_bandwidth(name: str) -> float | None:
    for key, bw in PEAK_BANDWIDTH.items():
        if key in name:
            return bw
    return None


class ProfileWindow:
    """Per-kernel CUDA times of the measured run itself, in two windows.

    Passed as decompose's progress callback: the first window runs from
    :meth:`begin` (before the call) to the end of round ``start`` (upload,
    subspace, clustering and the first round), the second over rounds
    ``start+1 .. stop``. One run, no second initialisation; the timing events
    add a little to the phases they cover.
    """

    def __init__(self, start: int, stop: int):
        self.start, self.stop = start, stop
        self.init_results: list = []
        self.results: list = []

    def begin(self) -> None:
        import warp as wp

        wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)

    def __call__(self, rounds: int, e_rms: float) -> None:
        import warp as wp

        if rounds == self.start:
            self.init_results = wp.timing_end()
            wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)
        elif rounds == self.stop:
            self.results = wp.timing_end()

    def summary(self, frames_bytes: int, device) -> dict:
        return {
            "iterations": _kernel_table(self.results, self.stop - self.start, frames_bytes, device),
            "initialisation": _kernel_table(self.init_results, 1, frames_bytes, device),
        }


def _kernel_table(results, rounds: int, frames_bytes: int, device) -> list[dict]:
    totals: dict[str, list] = {}
    for r in results:
        name = r.name.split("(")[0].replace("forward kernel ", "")
        entry = totals.setdefault(name, [0, 0.0])
        entry[0] += 1
        entry[1] += r.elapsed
    peak = card_bandwidth(device.name)
    all_ms = sum(ms for _, ms in totals.values()) or 1.0
    rows = []
    for kernel, (count, ms) in sorted(totals.items(), key=lambda kv: -kv[1][1]):
        row = {"kernel": kernel, "launches_per_round": count / rounds, "ms_per_round": ms / rounds,
               "share": ms / all_ms}
        # The kernels that stream every frame of every vertex have those bytes as their floor:
        # for them, frames bytes / time against the card's peak (the others read small tables).
        if any(tag in kernel for tag in FRAME_KERNELS):
            row["frames_read_gb_per_s"] = frames_bytes * count / (ms / 1000.0) / 1e9
            if peak:
                row["fraction_of_peak_bandwidth"] = row["frames_read_gb_per_s"] * 1e9 / peak
        rows.append(row)
    return rows


def table(rows: list[dict], machine: str) -> str:
    out = [
        f"machine: {machine}",
        "",
        "| vertices | frames | bones | K | iterations | E_RMS | s/iteration | upload s | init s | total s | peak GPU GiB |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "error" in r:
            out.append(f"| {r['vertices']} | {r['frames']} | {r['bones']} | | | {r['error']} | | | | | |")
            continue
        peak = f"{r['peak_device_gib']:.1f}" if "peak_device_gib" in r else "-"
        out.append(
            f"| {r['vertices']:,} | {r['frames']} | {r['bones']} | {r['max_influences']} | {r['iterations']} | "
            f"{r['e_rms']:.3f} | {r['seconds_per_iteration']:.3f} | {r['upload_seconds']:.2f} | {r['init_seconds']:.2f} | {r['seconds']:.1f} | {peak} |"
        )
    return "\n".join(out) + "\n"


def run_in_subprocess(n: int, t: int, b: int, iterations: int, profile: bool, args) -> dict:
    """One size through ``scale.py --only`` in a fresh process; its row (or an error row)."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "row.json"
        cmd = [sys.executable, str(Path(__file__).resolve()), "--device", args.device, "--iterations", str(iterations),
               "--max-influences", str(args.max_influences), "--only", f"{n}x{t}x{b}", "--out", str(out)]
        proc = subprocess.run(cmd + (["--profile"] if profile else []), capture_output=True, text=True)
        if out.exists():
            return json.loads(out.read_text())["rows"][0]
        last = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else f"exit {proc.returncode}"
        return {"vertices": n, "frames": t, "bones": b, "error": last}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", help="warp device (default: cuda:0, or cpu with --quick)")
    p.add_argument("--iterations", type=int, default=30)
    p.add_argument("--sweep-iterations", type=int, help="iterations of the sweep runs (default: --iterations)")
    p.add_argument("--max-influences", type=int, default=4)
    p.add_argument("--only", nargs="*", help="configurations NxTxB, e.g. 1000000x1000x100")
    p.add_argument("--sweeps", nargs="*", default=list(SWEEPS), help="which sweeps: vertices frames bones")
    p.add_argument("--quick", action="store_true", help="small sizes (a CPU smoke run)")
    p.add_argument("--no-headline", action="store_true")
    p.add_argument("--profile", action="store_true", help="per-kernel CUDA times of rounds 2-3 of the headline case")
    p.add_argument("--host-profile", type=int, default=0, metavar="N",
                   help="with --only one size: cProfile the solve and keep its N costliest host functions")
    p.add_argument("--out", type=Path, default=HERE / "results" / "scale.json")
    args = p.parse_args(argv)
    from compare import machine

    import warpskin.device

    from warpskin.errors import InputError

    args.device = args.device or ("cpu" if args.quick else "cuda:0")
    try:
        dev = warpskin.device.init_warp(args.device)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    name = machine() + (f", {dev.name}" if dev.is_cuda else "")
    sweep_iterations = args.sweep_iterations or args.iterations
    configs: list[tuple[tuple[int, int, int], bool, int]] = []
    if args.only:
        configs = [(parse(c), args.profile, args.iterations) for c in args.only]
    else:
        if not args.no_headline and not args.quick:
            configs.append((HEADLINE, args.profile, args.iterations))
        sweeps = QUICK if args.quick else SWEEPS
        for s in args.sweeps:
            for c in sweeps.get(s, []):
                if all(c != seen for seen, _, _ in configs):  # a size shared by two sweeps runs once
                    configs.append((c, False, sweep_iterations))
    rows = []
    args.out.parent.mkdir(parents=True, exist_ok=True)
    for (n, t, b), prof, iterations in configs:
        if len(configs) == 1:
            try:
                row = run_one(n, t, b, args.max_influences, iterations, args.device, prof, args.host_profile)
            except Exception as exc:  # one line in the table, not a traceback
                row = {"vertices": n, "frames": t, "bones": b, "error": f"{type(exc).__name__}: {exc}"}
        else:
            # Each size in a process of its own: the memory pool's high-water mark cannot be
            # reset, so in one process every row after the largest would report its peak.
            row = run_in_subprocess(n, t, b, iterations, prof, args)
        rows.append(row)
        print(json.dumps({k: v for k, v in row.items() if k not in ("profile", "host_profile")}), flush=True)
        if "host_profile" in row:
            print(row["host_profile"], flush=True)
        for phase, kernels in row.get("profile", {}).items():
            print(f"  {phase}:", flush=True)
            for r in kernels[:8]:
                print("   ", {k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()}, flush=True)
        args.out.write_text(json.dumps({"machine": name, "rows": rows}, indent=1))
    print(table(rows, name))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(HERE))
    sys.exit(main())
