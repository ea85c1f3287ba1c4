"""How long the threads of split CPU launches wait on each other, with and without moving cuts.

    python benchmarks/results/cpu_oneoffs_s28/launch_balance.py ../shared/data/horse_gallop.usdc 3

One process, a warm-up solve, then REPEATS solves each way, alternated: "even" (the cuts stay at
equal row counts: kernels/launch.py's ``_rebalance`` made a no-op) and "moving" (as shipped; the
cuts are forgotten before each solve, as in a fresh command). Per kernel, the sum over its split
launches of |end of chunk 0 - end of chunk 1| (what the thread that ended first waited), and
each solve's seconds; and with even cuts, how often the calling thread's chunk (the first
rows) ended last. The solves' results are the same either way (checked).
"""

import collections
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
import numpy as np  # noqa: E402

import warpskin  # noqa: E402
from warpskin.kernels import launch as L  # noqa: E402

anim = warpskin.load_animation(sys.argv[1])
repeats = int(sys.argv[2]) if len(sys.argv) > 2 else 3
opts = dict(bones=30, max_influences=4, device="cpu", seed=0)
moving = L._rebalance
gaps: dict = collections.defaultdict(lambda: collections.defaultdict(list))


def recorder(mode, rebalance):
    def record(split, bounds, ends):
        gaps[mode][split[1]].append((abs(ends[0] - ends[1]), ends[0] > ends[1]))
        rebalance(split, bounds, ends)
    return record


reference = warpskin.decompose(anim, **opts)
seconds = {"even": [], "moving": []}
for _ in range(repeats):
    for mode in ("even", "moving"):
        L._bounds.clear()
        L._rebalance = recorder(mode, moving if mode == "moving" else (lambda *a: None))
        start = time.perf_counter()
        result = warpskin.decompose(anim, **opts)
        seconds[mode].append(time.perf_counter() - start)
        assert np.array_equal(result.skinning.weights, reference.skinning.weights)
L._rebalance = moving
print(f"{Path(sys.argv[1]).name}, {repeats} solves each way; per solve: waited ms (even -> moving)")
kernels = sorted(gaps["even"], key=lambda k: -sum(g for g, _ in gaps["even"][k]))[:6]
for k in kernels:
    even, mov = (1e3 * sum(g for g, _ in gaps[m][k]) / repeats for m in ("even", "moving"))
    later = sum(first for _, first in gaps["even"][k])
    print(f"  {k[:40]:40s} {len(gaps['even'][k]) // repeats:4d} launches  {even:6.1f} -> {mov:6.1f}"
          f"   (even cuts: the calling thread's chunk ended last in {later} of {len(gaps['even'][k])})")
print("  solve s, median: even %.3f, moving %.3f" % (statistics.median(seconds["even"]), statistics.median(seconds["moving"])))
