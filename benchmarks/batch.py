"""Throughput of ``warpskin batch``: items per minute against the number of workers.

One batch of animated meshes, decomposed with the same options by
:func:`warpskin.batch` on local Dask clusters of 1, 2, ... single-thread
worker processes (CPU), or of one worker per GPU (``--device cuda``), in one
run so that the ratios come from one machine:

    python benchmarks/batch.py                          # CPU: 1 and 2 workers (and every core)
    python benchmarks/batch.py --workers 1,2,4,8        # CPU, more cores
    python benchmarks/batch.py --device cuda --set large --workers 1,2   # one worker per GPU

For each worker count, two figures:

* **cold**: what ``warpskin batch`` does: the cluster started, the workers
  spawned, Warp loaded in each (kernels from the warm cache), the batch run:
  wall time from the call to the last summary.
* **warm**: the same batch on a cluster already started whose workers have
  run one small item each (the steady rate of a long batch).

plus the baseline, the same items one after the other in this process with
every core on each item (what a loop over ``warpskin decompose`` does).
Items are solved from scratch each time (``force=True``). Writes JSON
(``--out``) and prints a markdown table.

Sets (``--set``): ``samples`` (default): the creature (1808 vertices, 40
frames) and the tube (300 vertices, 40 frames) of ``usd_samples`` made with
``--count / 2`` seeds each, 14 bones; ``large``: ``synthetic.articulated``
sequences of 20,000 vertices x 200 frames, 40 bones (for GPUs).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # this checkout's warpskin, not an installed copy


def make_items(folder: Path, which: str, count: int) -> tuple[list[Path], dict]:
    from warpskin import synthetic
    from warpskin.io import write_animation

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    if which == "samples":
        for seed in range(count):
            kind = ("creature", "tube")[seed % 2]
            anim = synthetic.creature(seed=seed // 2)[0] if kind == "creature" else synthetic.tube(seed=seed // 2)[0]
            paths.append(write_animation(anim, folder / f"{kind}_{seed // 2}.usdc"))
        options = {"bones": 14}
    elif which == "large":
        for seed in range(count):
            anim = synthetic.articulated(20_000, 200, 40, seed=seed)[0]
            paths.append(write_animation(anim, folder / f"articulated_{seed}.usdc"))
        options = {"bones": 40}
    else:
        raise SystemExit(f"unknown set {which!r}")
    return paths, options


def _warm(path: str, device: str) -> float:
    """Run one small item in this (worker) process: Warp started, kernels loaded."""
    from warpskin.batching import run_item

    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        options = {"bones": 4, "iterations": 2}
        run_item({"input": path, "name": "warm", "outdir": tmp, "options": options, "device": device, "force": True})
    return time.perf_counter() - start


def run_batch(items, outdir: Path, options: dict, workers: int, device: str, warm_with: str | None) -> dict:
    import distributed

    import warpskin
    from warpskin.batching import local_cluster

    spec_device = "cuda" if device.startswith("cuda") else device
    if warm_with is None:  # cold: exactly warpskin batch --local N
        result = warpskin.batch(items, outdir, local=workers, device=device, force=True, **options)
    else:
        with local_cluster(workers, device=device) as cluster, distributed.Client(cluster) as client:
            client.run(_warm, warm_with, spec_device)
            result = warpskin.batch(items, outdir, client=client, device=spec_device, force=True, **options)
    assert result.counts["done"] == len(items), result.rows
    return {
        "workers": result.workers,
        "seconds": result.seconds,
        "items_per_minute": 60.0 * len(items) / result.seconds,
        "item_seconds": sum(r["seconds"] for r in result.rows),
        "mean_e_rms": sum(r["e_rms"] for r in result.rows) / len(result.rows),
        "devices": sorted({str(r["device"]) for r in result.rows}),
    }


def run_loop(items, outdir: Path, options: dict, device: str) -> dict:
    """The baseline: one item after the other in this process, every core on each."""
    from warpskin.pipeline import DecomposeJob, decompose_file

    outdir.mkdir(parents=True, exist_ok=True)
    _warm(str(items[-1]), device)  # compiles what the kernel cache lacks (after a kernel edit), untimed
    os.environ.pop("WARPSKIN_THREADS", None)  # set by the item run: back to every core
    start = time.perf_counter()
    for path in items:
        decompose_file(DecomposeJob(str(path), str(outdir / f"{path.stem}.usda"), bones=options["bones"], device=device))
    seconds = time.perf_counter() - start
    return {"workers": 1, "seconds": seconds, "items_per_minute": 60.0 * len(items) / seconds}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--set", default="samples", choices=("samples", "large"))
    parser.add_argument("--count", type=int, default=16, help="items in the batch (default 16)")
    parser.add_argument("--workers", default=None, help="worker counts, e.g. 1,2 (default: 1, 2 and every core / GPU)")
    parser.add_argument("--device", default="cpu", help="cpu (default) or cuda: one worker per GPU")
    parser.add_argument("--no-loop", action="store_true", help="skip the in-process baseline")
    parser.add_argument("--repeat", type=int, default=1, help="rounds (interleaved); the fastest of each run is kept")
    parser.add_argument("--out", default=None, help="write the figures as JSON here")
    args = parser.parse_args(argv)

    from warpskin.device import init_warp
    from warpskin.kernels.launch import cpu_threads

    init_warp(args.device)
    if args.device.startswith("cuda"):
        import warp as wp

        most = wp.get_cuda_device_count()
    else:
        most = cpu_threads()
    counts = sorted({int(w) for w in args.workers.split(",")}) if args.workers else sorted({1, 2, most})
    machine = f"{platform.machine()} {os.cpu_count()} cores"
    if args.device.startswith("cuda"):
        import warp as wp

        machine += ", " + ", ".join(f"{d.alias} {d.name}" for d in wp.get_cuda_devices())

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        items, options = make_items(root / "inputs", args.set, args.count)
        runs: dict[str, list[dict]] = {}
        load = [os.getloadavg()[0]]
        for _ in range(max(1, args.repeat)):
            if not args.no_loop:
                loop = run_loop(items, root / "loop", options, "cuda:0" if args.device == "cuda" else args.device)
                runs.setdefault("loop, in-process", []).append({"kind": "loop", **loop})
            for n in counts:
                for mode in ("cold", "warm"):
                    warm_with = None if mode == "cold" else str(items[-1])
                    figures = run_batch(items, root / f"out_{n}_{mode}", options, n, args.device, warm_with)
                    runs.setdefault(f"batch --local {n} ({mode})", []).append({"kind": mode, "asked": n, **figures})
                    rate = figures["items_per_minute"]
                    print(f"batch --local {n} ({mode}): {figures['seconds']:.2f} s, {rate:.1f} items/min", flush=True)
            load.append(os.getloadavg()[0])
        rows = []
        for mode, tries in runs.items():
            best = min(tries, key=lambda r: r["seconds"])
            rows.append({"mode": mode, **best, "all_seconds": [round(r["seconds"], 3) for r in tries]})

    one = {r["kind"]: r for r in rows if r.get("asked") == 1}
    print(f"\n{args.count} items ({args.set}, {options}), device {args.device}, {machine}; "
          f"best of {args.repeat}; load average {', '.join(f'{x:.2f}' for x in load)}\n")
    print("| run | workers | seconds | items/min | vs 1 worker |")
    print("|---|---|---|---|---|")
    for r in rows:
        base = one.get(r["kind"])
        ratio = f"{r['items_per_minute'] / base['items_per_minute']:.2f}x" if base else ""
        print(f"| {r['mode']} | {r['workers']} | {r['seconds']:.2f} | {r['items_per_minute']:.1f} | {ratio} |")
    if args.out:
        record = {
            "set": args.set, "count": args.count, "options": options, "device": args.device, "machine": machine,
            "repeat": args.repeat, "load_average": load, "rows": rows,
        }  # fmt: skip
        Path(args.out).write_text(json.dumps(record, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
