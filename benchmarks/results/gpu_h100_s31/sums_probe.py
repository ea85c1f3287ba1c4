"""One-off probe (session 31): the chunk sums of kernels/sums.py against variants, on CUDA.

    python3 benchmarks/results/gpu_h100_s31/sums_probe.py [device]

The 1M x 1000 x 100 case's profile (gpu_h200_s31/scale_log.txt) gave its two chunk sums a
round (32 x 1000 x 100 and 81 x 100 x 100 tables of mat44d, 0.5 GB) 14.5 ms, ~35 GB/s. Each
variant adds the same chunks in the same order (checked bit for bit against the package's
kernel); only the loads ahead and the block size differ. Medians of 20 launches, timed by
CUDA events around each (the package's line includes its Python, ~20 us). Run at af621ad,
where the package's kernel was the four-ahead one in blocks of 256 for big tables; the
outcome (sums_probe.txt): every form reads the 1M tables at 1.3-2.4 TB/s, 0.27 ms a round
for both, so the profile's 14.5 ms was the pair sum's events on the second stream spanning
the frame moments that ran beside it, not the sums' cost. Reverted (71e01e6); the 1M case
4.7 s either way (scale_1m_tree_log.txt, scale_1m_head_log.txt).
"""

import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))

import numpy as np
import warp as wp

from warpskin.kernels import sums

wp.config.quiet = True


def make(block: int, ahead: int):
    def body_simple(partial: wp.array3d(dtype=wp.float64), out: wp.array2d(dtype=wp.float64)):
        x, y = wp.tid()
        total = partial[0, x, y]
        for c in range(1, partial.shape[0]):
            total += partial[c, x, y]
        out[x, y] = total

    def body_ahead(partial: wp.array3d(dtype=wp.float64), out: wp.array2d(dtype=wp.float64)):
        x, y = wp.tid()
        n = partial.shape[0]
        total = partial[0, x, y]
        c = int(1)
        while c + 4 <= n:
            a = partial[c, x, y]
            b = partial[c + 1, x, y]
            d = partial[c + 2, x, y]
            e = partial[c + 3, x, y]
            total += a
            total += b
            total += d
            total += e
            c += 4
        while c < n:
            total += partial[c, x, y]
            c += 1
        out[x, y] = total

    body = body_ahead if ahead else body_simple
    return wp.kernel(body, module="unique", module_options={"enable_backward": False, "block_dim": block})


VARIANTS = {f"block{b}_{'ahead4' if a else 'plain'}": (b, make(b, a)) for b in (16, 64, 256) for a in (0, 1)}


def timed(fn, repeats=20):
    if not wp.get_device().is_cuda:
        fn()
        return float("nan")
    fn()
    wp.synchronize()
    out = []
    for _ in range(repeats):
        s, e = wp.Event(enable_timing=True), wp.Event(enable_timing=True)
        wp.record_event(s)
        fn()
        wp.record_event(e)
        wp.synchronize()
        out.append(wp.get_event_elapsed_time(s, e))
    return statistics.median(out)


def main():
    d = sys.argv[1] if len(sys.argv) > 1 else "cuda:0"
    rng = np.random.default_rng(0)
    cases = {"1M frame (32 x 1000 x 100)": (32, 1000, 100), "1M pair (81 x 100 x 100)": (81, 100, 100),
             "horse frame (32 x 48 x 30)": (32, 48, 30), "horse pair (64 x 30 x 30)": (64, 30, 30)}
    wp.set_device(d)
    print(wp.get_device(d).name)
    for label, (c, x, y) in cases.items():
        if not wp.get_device(d).is_cuda:
            c, x, y = c, min(x, 8), min(y, 5)  # a quick check of the bits on the CPU
        partial = wp.array(rng.standard_normal((c, x, y, 4, 4)), dtype=wp.mat44d, device=d)
        out = wp.empty((x, y), dtype=wp.mat44d, device=d)
        ms = timed(lambda: sums.sum_chunks(partial, out))
        ref = out.numpy().copy()
        gb = partial.size * 128 / 1e9
        print(f"{label}: package {ms:.3f} ms ({gb / ms * 1e3:.0f} GB/s)")
        pv, ov = sums._scalar_views(partial, out)
        for name, (block, kernel) in VARIANTS.items():
            def run():
                wp.launch(kernel, dim=ov.shape, inputs=[pv, ov], device=d, block_dim=block)
            ov.zero_()
            ms = timed(run)
            same = np.array_equal(out.numpy(), ref)
            print(f"  {name:16s} {ms:.3f} ms ({gb / ms * 1e3:.0f} GB/s) same bits: {same}")


main()
