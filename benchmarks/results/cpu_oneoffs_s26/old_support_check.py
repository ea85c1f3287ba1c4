"""What the weight solve's last check (the old support's QP, where the support changed) costs on the CPU.

    python benchmarks/results/cpu_oneoffs_s26/old_support_check.py ../shared/data/horse_gallop.usdc

A copy of kernels_weights.py whose check never runs (``same == 2``), against the real kernel,
from a seeded solver's state after 20 rounds at 30 bones: 40 interleaved runs each, medians.
"""

import importlib.util
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import warp as wp

import warpskin
from warpskin.ssdr import kernels_weights as kw
from warpskin.ssdr.solver import SSDRSolver

wp.config.quiet = True
source = Path(kw.__file__).read_text()
check = "            if n_own > 0 and same == 0:"
assert source.count(check) == 1
folder = Path(tempfile.mkdtemp(prefix="warpskin-nocheck-"))
(folder / "_nocheck.py").write_text(source.replace(check, "            if n_own > 0 and same == 2:"))
spec = importlib.util.spec_from_file_location("warpskin.ssdr._nocheck", folder / "_nocheck.py")
nocheck = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = nocheck
spec.loader.exec_module(nocheck)
s = SSDRSolver(warpskin.load_animation(sys.argv[1]), 30, device="cpu")
s.initialize(seed=0)
s.iterate(iterations=20)
d, sub, step = s.data, s.subspace, s.weights
alive = wp.ones(30, dtype=wp.int32, device="cpu")


def solve(module):
    def run():
        module.solve_weights(d.frames, d.rest, s.transforms, step.gram_q, sub.coeffs, step._basis, d.traj_sq,
                             d.adj_offsets, d.adj, step.extra, step.indices, step.weights, step.neighbour_weights,
                             step.next_indices, step.next_weights, step.errors, rest_rhs=step._rest_rhs,
                             rows=step._rows, rank=step.screen_rank, alive=alive)  # fmt: skip
    return run


runs = {"the whole solve": solve(kw), "without the check": solve(nocheck)}
times = {name: [] for name in runs}
for run in runs.values():
    run()
for _ in range(40):
    for name, run in runs.items():
        t = time.perf_counter()
        run()
        wp.synchronize()
        times[name].append(time.perf_counter() - t)
print(", ".join(f"{name} {1e3 * np.median(ts):.3f} ms" for name, ts in times.items()))
