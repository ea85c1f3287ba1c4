"""Where a warm CUDA initialisation (the clustering) of the horse spends its host time.

    python3 benchmarks/results/gpu_h200_s29/init_profile.py DATA/horse_gallop.usdc OUT.txt

Three solvers in one process: the first loads the modules, the second warms the memory pool,
the third is profiled (cProfile around ``initialize``), printed by cumulative time and
restricted to warpskin's functions and Warp's copies, launches and captures.
"""

import cProfile
import io
import pstats
import sys
import time

import warp as wp

import warpskin
from warpskin.ssdr.solver import SSDRSolver

anim = warpskin.load_animation(sys.argv[1])
for attempt in range(3):
    s = SSDRSolver(anim, 30, device="cuda:0")
    wp.synchronize_device("cuda:0")
    prof = cProfile.Profile() if attempt == 2 else None
    start = time.perf_counter()
    if prof:
        prof.enable()
    s.initialize(seed=0)
    wp.synchronize_device("cuda:0")
    if prof:
        prof.disable()
    print(f"initialize {attempt}: {time.perf_counter() - start:.4f} s", flush=True)
out = io.StringIO()
stats = pstats.Stats(prof, stream=out).sort_stats("cumulative")
stats.print_stats(r"warpskin|copy|capture|launch|numpy|synchronize|zeros|array", 60)
stats.sort_stats("tottime").print_stats(25)
open(sys.argv[2], "w").write(out.getvalue())
print(out.getvalue()[:6000])
