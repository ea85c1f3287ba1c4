"""What a warm solve asks of the host, phase by phase and call site by call site.

    python benchmarks/host_traffic.py ../shared/data/horse_gallop.usdc --bones 30 --device cuda:0

On a small mesh a CUDA solve is host-bound (the horse's warm clustering: some 5 ms of kernels
in 45 ms). One untimed solve first (modules loaded, memory pool warm), then one solve with
Warp's launches, graph replays, device-to-host reads (``array.numpy()``, ``wp.copy``) and
host-to-device writes (arrays made from host data, ``array.assign``) counted by phase
(upload, clustering, rounds, result) and by call site: the two innermost frames in warpskin.
Only counts: the counted solve's seconds include the counting. Each read of a CUDA array
waits for the device to finish everything queued before it.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import traceback
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # this checkout's warpskin, not an installed copy

KINDS = ("launch", "replay", "read", "write")


def call_site() -> str:
    """The innermost two warpskin frames of the caller's stack, innermost first."""
    frames = [f for f in traceback.extract_stack()[:-3] if "/warpskin/" in f.filename]
    return " < ".join(f"{f.filename.rsplit('/warpskin/', 1)[1]}:{f.lineno}" for f in frames[-2:][::-1]) or "(outside)"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("path", help="an animation file")
    ap.add_argument("--bones", type=int, default=30)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--top", type=int, default=12, help="call sites to list per kind")
    ap.add_argument("--out", help="write the counts as JSON here")
    args = ap.parse_args(argv)

    import warp as wp

    import warpskin
    from warpskin.ssdr.solver import SSDRSolver

    wp.config.quiet = True
    anim = warpskin.load_animation(args.path)
    SSDRSolver(anim, args.bones, device=args.device).solve(seed=0)  # modules, pool, caches

    phase = ["upload"]
    by_phase = {k: collections.Counter() for k in KINDS}
    by_site = {k: collections.Counter() for k in KINDS}

    def tally(kind: str) -> None:
        by_phase[kind][phase[0]] += 1
        by_site[kind][call_site()] += 1

    inside = [0]  # a read or write being counted: the copies Warp makes inside it are not counted again

    def counted(kind: str, fn, when=lambda *a, **k: True):
        def wrapper(*a, **k):
            if inside[0] or not when(*a, **k):
                return fn(*a, **k)
            tally(kind)
            if kind == "launch" or kind == "replay":
                return fn(*a, **k)
            inside[0] += 1
            try:
                return fn(*a, **k)
            finally:
                inside[0] -= 1

        return wrapper

    def entering(name: str, fn):
        def wrapper(*a, **k):
            phase[0] = name
            return fn(*a, **k)

        return wrapper

    cuda = wp.get_device(args.device).is_cuda
    patches = [
        (wp, "launch", counted("launch", wp.launch)),
        (wp, "capture_launch", counted("replay", wp.capture_launch)),
        (wp, "copy", counted("read", wp.copy, lambda dest, src, *a, **k: dest.device.is_cpu and src.device.is_cuda)),
        (wp.array, "numpy", counted("read", wp.array.numpy, lambda self, *a, **k: self.device.is_cuda or not cuda)),
        (wp.array, "assign", counted("write", wp.array.assign)),
        (wp.array, "__init__", counted("write", wp.array.__init__, lambda self, data=None, *a, **k: data is not None)),
        (SSDRSolver, "initialize", entering("clustering", SSDRSolver.initialize)),
        (SSDRSolver, "iterate", entering("rounds", SSDRSolver.iterate)),
        (SSDRSolver, "result", entering("result", SSDRSolver.result)),
    ]
    saved = [(owner, name, getattr(owner, name)) for owner, name, _ in patches]
    for owner, name, fn in patches:
        setattr(owner, name, fn)
    try:
        decomposition = SSDRSolver(anim, args.bones, device=args.device).solve(seed=0)
    finally:
        for owner, name, fn in saved:
            setattr(owner, name, fn)
    report = decomposition.report
    phases = ("upload", "clustering", "rounds", "result")
    print(f"{args.path} at {args.bones} bones on {args.device}: {report.iterations} rounds, "
          f"E_RMS {report.e_rms:.6f} (counted solve {report.seconds:.3f} s)")  # fmt: skip
    print(f"{'kind':8s} " + " ".join(f"{p:>10s}" for p in phases) + f" {'total':>7s}")
    for kind in KINDS:
        row = by_phase[kind]
        print(f"{kind:8s} " + " ".join(f"{row[p]:10d}" for p in phases) + f" {sum(row.values()):7d}")
    for kind in KINDS:
        print(f"\n{kind}: by call site")
        for site, n in by_site[kind].most_common(args.top):
            print(f"  {n:5d}  {site}")
    if args.out:
        Path(args.out).write_text(json.dumps({
            "path": args.path, "bones": args.bones, "device": args.device, "rounds": report.iterations,
            "e_rms": report.e_rms, "by_phase": {k: dict(v) for k, v in by_phase.items()},
            "by_site": {k: dict(v) for k, v in by_site.items()},
        }, indent=1))  # fmt: skip


if __name__ == "__main__":
    main()
