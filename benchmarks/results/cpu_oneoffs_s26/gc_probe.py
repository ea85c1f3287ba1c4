"""The cyclic collector's work in one decompose command, by generation (session 26).

    python benchmarks/results/cpu_oneoffs_s26/gc_probe.py ../shared/data/horse_gallop.usdc default
    python benchmarks/results/cpu_oneoffs_s26/gc_probe.py ../shared/data/horse_gallop.usdc 20000,10,10

Runs ``warpskin.cli.main`` (not ``entry``, which sets the command's thresholds) in this
process, with Python's default thresholds or the given ones, and times every collection by
``gc.callbacks``: each full collection (start second, seconds, objects found, objects tracked),
the number of middle ones and the seconds of all but the youngest.
"""

import gc
import os
import sys
import time

t0 = time.perf_counter()
events, started = [], {}


def timed(phase, info):
    if phase == "start":
        started["t"] = time.perf_counter()
    elif info["generation"] >= 1:
        g = info["generation"]
        events.append((g, round(started["t"] - t0, 3), round(time.perf_counter() - started["t"], 4), info["collected"],
                       len(gc.get_objects(2)) if g == 2 else 0))  # fmt: skip


gc.callbacks.append(timed)
path, mode = sys.argv[1], sys.argv[2]
if mode != "default":
    gc.set_threshold(*map(int, mode.split(",")))
sys.argv = ["warpskin", "decompose", path, "-o", "/tmp/gc_probe.usdc", "--bones", "30", "--quiet"]
from warpskin.cli import main  # noqa: E402

code = main()
full = [e for e in events if e[0] == 2]
print(f"{mode}: full collections {full}, middle ones {sum(e[0] == 1 for e in events)}, their seconds with the "
      f"full ones {sum(e[2] for e in events):.3f}, command {time.perf_counter() - t0:.2f} s (from the interpreter)")
os._exit(code)
