"""Where a process's first solve loses time against its second (issue 18, item 2's "first solve").

    python benchmarks/first_solve.py --device cuda:0 --files horse_gallop --repeats 2 --out benchmarks/results/gpu_first_solve

Each run is a fresh process on the kernel cache as found (warm: run after anything that
built the modules). In it: Warp's start-up and the device (``init_warp``), then, by
variant, nothing (``lazy``: modules load at their first launch, inside the solve) or every
module the solve uses loaded ahead (``preload_1``: one at a time; ``preload_N``: on N
threads), then two seeded solves of the same file. Recorded: each part's seconds and the
two solves' reports (E_RMS, phases), so that first - second is the process's one-off cost
left inside the solve.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # this checkout's warpskin, not an installed copy


def one_run(path: str, bones: int, device: str, workers: int | None) -> dict:
    """In this process: start-up, the optional preload, two solves (see the module docstring)."""
    mark = time.perf_counter()
    import warp as wp

    import warpskin
    from warpskin.device import init_warp
    from warpskin.warmup import kernel_modules

    out = {"import_seconds": time.perf_counter() - mark}
    anim = warpskin.load_animation(path)
    mark = time.perf_counter()
    dev = init_warp(device)
    wp.synchronize_device(dev)
    out["init_warp_seconds"] = time.perf_counter() - mark
    out["preload_seconds"] = 0.0
    if workers is not None:
        mark = time.perf_counter()
        wp.force_load(device=dev, modules=kernel_modules(), max_workers=workers)
        out["preload_seconds"] = time.perf_counter() - mark
    for key in ("first", "second"):
        mark = time.perf_counter()
        rep = warpskin.decompose(anim, bones=bones, max_influences=4, seed=0, device=device).report.to_dict()
        out[key] = {"wall_seconds": time.perf_counter() - mark, "e_rms": rep["e_rms"],
                    **{k: v for k, v in rep.items() if k.endswith("seconds") and k != "history_seconds"}}  # fmt: skip
    return out


def main(argv: list[str] | None = None) -> int:
    from command_time import data_arguments  # the options shared with the other benchmarks on the shared data

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    data_arguments(ap, ["horse_gallop"])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--repeats", type=int, default=2, help="fresh processes per variant and file, alternated")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="threads of the parallel preload")
    ap.add_argument("--out")
    ap.add_argument("--child", nargs=2, metavar=("PATH", "WORKERS"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        workers = None if args.child[1] == "none" else int(args.child[1])
        print(json.dumps(one_run(args.child[0], args.bones, args.device, workers)))
        return 0
    variants = {"lazy": "none", "preload_1": "1", f"preload_{args.workers}": str(args.workers)}
    rows = []
    for name in args.files:
        path = Path(args.data) / f"{name}.usdc"
        if not path.exists():
            print(f"skip {name}: {path} not found")
            continue
        for rep in range(args.repeats):
            for variant, workers in variants.items():
                done = subprocess.run([sys.executable, __file__, "--device", args.device, "--bones", str(args.bones),
                                       "--child", str(path), workers], capture_output=True, text=True)  # fmt: skip
                if done.returncode != 0:
                    raise SystemExit(f"first_solve: {variant} failed: {done.stderr.strip().splitlines()[-1:]}")
                got = json.loads(done.stdout.strip().splitlines()[-1])
                rows.append({"file": name, "variant": variant, "repeat": rep, **got})
                print(f"{name} {variant}: init_warp {got['init_warp_seconds']:.3f} s, preload {got['preload_seconds']:.3f} s, "
                      f"first solve {got['first']['seconds']:.3f} s (upload {got['first']['upload_seconds']:.3f}, "
                      f"init {got['first']['init_seconds']:.3f}, iterate {got['first']['iterate_seconds']:.3f}), "
                      f"second {got['second']['seconds']:.3f} s, E_RMS {got['first']['e_rms']:.4f}", flush=True)  # fmt: skip
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        command = "python benchmarks/first_solve.py " + " ".join(sys.argv[1:] if argv is None else argv)
        (out / "results.json").write_text(json.dumps({"command": command, "device": args.device, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
