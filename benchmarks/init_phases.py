"""Where the clustering initialisation's time goes, step by step, on any device.

    python benchmarks/init_phases.py ../shared/data/horse_gallop.usdc --bones 30 --device cuda:0

Initialises the same seeded solver ``--repeats`` times in one process (the first loads the
modules and warms the memory pool), times the last ones plainly, then once more with the
clustering's steps wrapped: each wrapped call is timed between two device synchronisations
(its host work plus its kernels), and the Warp launches, graph replays and device-to-host
reads made inside it are counted. The wrapped total is larger than the plain one (every step
waits for the device); the counts say how much host traffic each step makes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # this checkout's warpskin, not an installed copy

import warp as wp  # noqa: E402

import warpskin  # noqa: E402
from warpskin.ssdr import clustering, steps  # noqa: E402
from warpskin.ssdr import kernels_clustering as kc  # noqa: E402
from warpskin.ssdr import kernels_moments as km  # noqa: E402
from warpskin.ssdr import kernels_subspace as kss  # noqa: E402
from warpskin.ssdr.solver import SSDRSolver  # noqa: E402

#: (owner, attribute, label): the steps timed, outermost first.
STEPS = [
    (clustering, "split_far", "split_far"),
    (clustering, "build_segments", "build_segments (level)"),
    (steps.TransformFitter, "fit", "fit"),
    (steps.TransformFitter, "moments", "fit: moments"),
    (steps.TransformFitter, "update", "fit: transform update"),
    (km, "transform_gram", "reassign: transform_gram"),
    (kss, "bone_basis", "reassign: bone_basis"),
    (kss, "reassign", "reassign: kernel"),
    (kc, "segment_sum", "segment_sum"),
    (kc, "segment_argmax", "segment_argmax"),
    (kc, "jittered", "jittered"),
    (wp, "capture_launch", "graph replay"),
]


class Tally:
    """Per-step seconds and counts; the innermost open step gets each launch or read."""

    def __init__(self, device: str):
        self.device = device
        self.seconds: dict = defaultdict(float)
        self.calls: dict = defaultdict(int)
        self.launches: dict = defaultdict(int)
        self.reads: dict = defaultdict(int)
        self.stack: list[str] = []

    def wrap(self, fn, label: str):
        def timed(*args, **kwargs):
            if wp.get_device(self.device).is_capturing:
                return fn(*args, **kwargs)  # recorded, not run: timed in its replays
            wp.synchronize_device(self.device)
            self.stack.append(label)
            start = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                wp.synchronize_device(self.device)
                self.seconds[label] += time.perf_counter() - start
                self.calls[label] += 1
                self.stack.pop()

        return timed

    def count(self, table: dict, fn):
        def counted(*args, **kwargs):
            table[self.stack[-1] if self.stack else "(other)"] += 1
            return fn(*args, **kwargs)

        return counted


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("path", help="an animation file")
    ap.add_argument("--bones", type=int, default=30)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--repeats", type=int, default=4, help="plain initialisations (the first is not reported)")
    ap.add_argument("--out", help="write the figures as JSON here")
    args = ap.parse_args(argv)
    anim = warpskin.load_animation(args.path)

    def once() -> float:
        solver = SSDRSolver(anim, args.bones, device=args.device)
        wp.synchronize_device(args.device)
        start = time.perf_counter()
        solver.initialize(seed=0)
        wp.synchronize_device(args.device)
        return time.perf_counter() - start

    plain = [once() for _ in range(args.repeats)][1:]
    tally = Tally(args.device)
    saved = []
    for owner, name, label in STEPS:
        saved.append((owner, name, getattr(owner, name)))
        setattr(owner, name, tally.wrap(getattr(owner, name), label))
    for owner, name, table in ((wp, "launch", tally.launches), (wp, "copy", tally.reads)):
        saved.append((owner, name, getattr(owner, name)))
        setattr(owner, name, tally.count(table, getattr(owner, name)))
    array_numpy = wp.array.numpy
    saved.append((wp.array, "numpy", array_numpy))
    wp.array.numpy = tally.count(tally.reads, array_numpy)
    try:
        wrapped = once()
    finally:
        for owner, name, fn in reversed(saved):
            setattr(owner, name, fn)
    print(f"{args.path} at {args.bones} bones on {args.device}: plain initialisations "
          + ", ".join(f"{s:.4f}" for s in plain) + f" s; wrapped {wrapped:.4f} s")  # fmt: skip
    labels = [label for _, _, label in STEPS] + ["(other)"]
    print(f"{'step':28s} {'calls':>6s} {'seconds':>9s} {'launches':>9s} {'reads':>6s}")
    for label in labels:
        if tally.calls[label] or tally.launches[label] or tally.reads[label]:
            print(f"{label:28s} {tally.calls[label]:6d} {tally.seconds[label]:9.4f} "
                  f"{tally.launches[label]:9d} {tally.reads[label]:6d}")  # fmt: skip
    if args.out:
        figures = {
            "path": args.path, "bones": args.bones, "device": args.device, "plain_seconds": plain,
            "wrapped_seconds": wrapped,
            "steps": {label: {"calls": tally.calls[label], "seconds": tally.seconds[label],
                              "launches": tally.launches[label], "reads": tally.reads[label]} for label in labels},
        }  # fmt: skip
        Path(args.out).write_text(json.dumps(figures, indent=1))


if __name__ == "__main__":
    main()
