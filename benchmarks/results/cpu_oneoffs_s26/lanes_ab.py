"""The bone scans by lanes against bone by bone, on a real solver state (session 26).

    python benchmarks/results/cpu_oneoffs_s26/lanes_ab.py ../shared/data/horse_gallop.usdc 30

A seeded solver runs its clustering and 6 rounds; then the weight step's screening and the
clustering's reassignment run both ways: the outputs compared bit for bit, then 30 timed
calls each (host clock around a synchronise, medians), twice.
"""

import sys
import time

import numpy as np
import warp as wp

import warpskin
from warpskin.ssdr import kernels_moments as km
from warpskin.ssdr import kernels_subspace as kss
from warpskin.ssdr.solver import SSDRSolver

wp.config.quiet = True
path, bones = sys.argv[1], int(sys.argv[2])
s = SSDRSolver(warpskin.load_animation(path), bones, device="cpu")
s.initialize(seed=0)
s.iterate(iterations=6)
d, sub, step = s.data, s.subspace, s.weights
n = d.vertex_count


def median_ms(fn, reps=30):
    fn()
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        wp.synchronize()
        times.append(time.perf_counter() - t)
    return 1e3 * np.median(times)


some_dead = np.ones(bones, np.int32)
some_dead[[3, bones - 1]] = 0
for slots in (4, 1, 8):
    for alive in (step._all_alive, wp.array(some_dead, device="cpu")):
        got = []
        for lanes in (False, True):
            out = wp.zeros((n, slots), dtype=wp.int32, device="cpu")
            kss.screen_bones(sub.coeffs, d.rest, step._basis, step.gram_q, bones, out, rank=12, alive=alive,
                             lanes=lanes)  # fmt: skip
            got.append(out.numpy())
        print(f"screen, {slots} slots: the same lists: {np.array_equal(*got)}")
gram = wp.empty((bones, bones), dtype=wp.mat44d, device="cpu")
km.transform_gram(s.transforms, bones, out=gram, diagonal=True)
labels = wp.array(step.indices.numpy()[:, 0].copy(), dtype=wp.int32, device="cpu")
for nb in (bones, bones // 2, 9):
    lab = wp.array(np.minimum(labels.numpy(), nb - 1).astype(np.int32), device="cpu")
    got = []
    for lanes in (False, True):
        out, err = wp.zeros_like(lab), wp.zeros(n, dtype=wp.float64, device="cpu")
        kss.reassign(sub.coeffs, d.rest, step._basis, gram, nb, lab, d.traj_sq, out, err, rank=12, lanes=lanes)
        got.append((out.numpy(), err.numpy()))
    same = np.array_equal(got[0][0], got[1][0]) and np.array_equal(got[0][1], got[1][1])
    print(f"reassign, {nb} bones: the same labels and errors: {same}")
screened = wp.zeros((n, 4), dtype=wp.int32, device="cpu")
out, err = wp.zeros_like(labels), wp.zeros(n, dtype=wp.float64, device="cpu")
for _ in range(2):
    scr = [median_ms(lambda: kss.screen_bones(sub.coeffs, d.rest, step._basis, step.gram_q, bones, screened,
                                              rank=12, alive=step._all_alive, lanes=lanes)) for lanes in (False, True)]
    rea = [median_ms(lambda: kss.reassign(sub.coeffs, d.rest, step._basis, gram, bones, labels, d.traj_sq, out, err,
                                          rank=12, lanes=lanes)) for lanes in (False, True)]
    print(f"ms a call, bone by bone -> lanes: screening {scr[0]:.3f} -> {scr[1]:.3f}, reassignment {rea[0]:.3f} -> "
          f"{rea[1]:.3f}")
