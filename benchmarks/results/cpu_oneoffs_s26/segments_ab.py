"""build_segments on the CPU: one counting pass against the radix-sort path (session 26).

    python benchmarks/results/cpu_oneoffs_s26/segments_ab.py

Random sparse weights (30% empty slots); the radix path is the CUDA one (its four kernels
launched on the CPU). Every array compared; then 50 timed calls each at 8431 x 4 slots,
30 bones (the horse's), alternated twice.
"""

import time

import numpy as np
import warp as wp

from warpskin.kernels import segments as sg

wp.config.quiet = True
wp.init()
rng = np.random.default_rng(0)


def radix(indices, weights, b, out):
    n, k = indices.shape
    count = n * k
    wp.launch(sg._slot_keys, dim=(n, k), inputs=[indices, weights, b, out.keys, out.order], device="cpu")
    wp.utils.radix_sort_pairs(out.keys, out.order, count)
    wp.launch(sg._lower_bounds, dim=b + 1, inputs=[out.keys, count, out.offsets], device="cpu")
    if count:
        wp.launch(sg._gather_entries, dim=count, inputs=[out.order, weights, out.vertex, out.weight], device="cpu")
    return out


def problem(n, k, b):
    idx = rng.integers(0, b, (n, k)).astype(np.int32)
    w = rng.random((n, k))
    w[rng.random((n, k)) < 0.3] = 0.0
    return wp.array(idx, device="cpu"), wp.array(w, dtype=wp.float64, device="cpu")


for n, k, b in ((8431, 4, 30), (100, 2, 7), (5, 3, 9), (20000, 1, 16), (0, 4, 3)):
    indices, weights = problem(n, k, b)
    a = sg.build_segments(indices, weights, b)
    r = radix(indices, weights, b, sg.build_segments(indices, weights, b))
    count = n * k
    same = all(np.array_equal(getattr(a, f).numpy()[:count], getattr(r, f).numpy()[:count])
               for f in ("order", "keys", "vertex", "weight")) and np.array_equal(a.offsets.numpy(), r.offsets.numpy())
    print(f"{n} x {k} slots, {b} bones: the same segments: {same}")
indices, weights = problem(8431, 4, 30)
seg = sg.build_segments(indices, weights, 30)
for _ in range(2):
    for name, fn in (("radix sort", lambda: radix(indices, weights, 30, seg)),
                     ("counting", lambda: sg.build_segments(indices, weights, 30, out=seg))):
        fn()
        times = []
        for _ in range(50):
            t = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t)
        print(f"{name}: {1e3 * np.median(times):.3f} ms a call")
