"""The SkelRoot's extents of the horse's rig: frame by frame (before) against bone by bone (usd_write.skinned_bounds).

    python benchmarks/results/cpu_oneoffs_s27/bounds_ab.py ../shared/data/horse_gallop.usdc

A decompose of 3 rounds (the rig's shape is what counts, not its error), then both forms of the
bounds alternated 10 times; medians, and whether the float32 bounds are identical.
"""

import statistics
import sys
import time

import numpy as np

import warpskin
from warpskin.io import usd_write
from warpskin.io.usd_common import extent
from warpskin.ssdr import decompose


def frame_by_frame(skinning):
    # The writer's form before session 27: gather each slot's matrix, blend, apply, per frame.
    rest_h = np.concatenate([skinning.rest, np.ones((skinning.vertex_count, 1))], axis=1)
    indices = skinning.indices.clip(0, skinning.bone_count - 1)
    out = []
    for f in range(skinning.transforms.shape[0]):
        blended = np.einsum("nk,nkij->nij", skinning.weights, skinning.transforms[f][indices, :3, :])
        out.append(np.asarray(extent(np.einsum("nij,nj->ni", blended, rest_h))))
    return np.array(out)


skinning = decompose(warpskin.load_animation(sys.argv[1]), 30, device="cpu", seed=0, iterations=3).skinning
times = {frame_by_frame: [], usd_write.skinned_bounds: []}
for _ in range(10):
    for fn in times:
        start = time.perf_counter()
        fn(skinning)
        times[fn].append(time.perf_counter() - start)
for fn, ts in times.items():
    print(f"{fn.__name__}: {1e3 * statistics.median(ts):.1f} ms (min {1e3 * min(ts):.1f})")
print("identical float32 bounds:", np.array_equal(frame_by_frame(skinning), usd_write.skinned_bounds(skinning)))
