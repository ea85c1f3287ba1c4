"""The SkelRoot's per-frame extents of a rig three ways: numpy frame by frame (the writer before
session 27), numpy bone by bone (the writer's own since: usd_write.skinned_bounds) and the Warp
pass the jobs now hand the writer (kernels/bounds.frame_bounds, on the CPU here).

    python benchmarks/results/cpu_oneoffs_s27/bounds_ab.py ../shared/data/horse_gallop.usdc

Rigs: the horse's after a 3-round decompose, and a random 100k-vertex, 300-frame, 50-bone one
(K = 4). Each way alternated (10 runs on the horse, 2 on the big rig; the frame-by-frame form
only on the first 30 of its frames, scaled by 10); medians, and whether the float32 bounds agree.
"""

import statistics
import sys
import time

import numpy as np

import warpskin
from warpskin.io import usd_write
from warpskin.io.usd_common import extent
from warpskin.kernels.playback import frame_bounds
from warpskin.model import Skinning
from warpskin.ssdr import decompose


def frame_by_frame(skinning):
    rest_h = np.concatenate([skinning.rest, np.ones((skinning.vertex_count, 1))], axis=1)
    indices = skinning.indices.clip(0, skinning.bone_count - 1)
    out = []
    for f in range(skinning.transforms.shape[0]):
        blended = np.einsum("nk,nkij->nij", skinning.weights, skinning.transforms[f][indices, :3, :])
        out.append(np.asarray(extent(np.einsum("nij,nj->ni", blended, rest_h))))
    return np.array(out)


def warp_pass(skinning):
    return frame_bounds(skinning.rest, skinning.indices, skinning.weights, skinning.transforms, device="cpu")


def random_rig(n, t, b, seed=0):
    rng = np.random.default_rng(seed)
    indices = np.argsort(rng.random((n, b)), axis=1)[:, :4].astype(np.int32)
    weights = rng.dirichlet(np.ones(4), size=n)
    transforms = np.tile(np.eye(4), (t, b, 1, 1))
    transforms[:, :, :3, :] += 0.1 * rng.normal(size=(t, b, 3, 4))
    return Skinning(rng.normal(size=(n, 3)), indices, weights, transforms)


horse = decompose(warpskin.load_animation(sys.argv[1]), 30, device="cpu", seed=0, iterations=3).skinning
big = random_rig(100_000, 300, 50)
big_head = Skinning(big.rest, big.indices, big.weights, big.transforms[:30])
warp_pass(horse)  # the module loads (from the shipped binaries)
for name, rig, repeats, ways in (
    ("horse_gallop's rig (8431 x 48, 30 bones)", horse, 10,
     {"numpy frame by frame": (frame_by_frame, 1), "numpy bone by bone": (usd_write.skinned_bounds, 1),
      "Warp pass": (warp_pass, 1)}),
    ("random rig 100000 x 300, 50 bones", big, 2,
     {"numpy frame by frame (30 frames x 10)": (lambda s: frame_by_frame(big_head), 10),
      "numpy bone by bone": (usd_write.skinned_bounds, 1), "Warp pass": (warp_pass, 1)}),
):  # fmt: skip
    times = {way: [] for way in ways}
    for _ in range(repeats):
        for way, (fn, scale) in ways.items():
            start = time.perf_counter()
            fn(rig)
            times[way].append(scale * (time.perf_counter() - start))
    print(name)
    for way, ts in times.items():
        print(f"  {way}: {1e3 * statistics.median(ts):.1f} ms")
    reference = usd_write.skinned_bounds(rig)
    print(f"  Warp pass = numpy bone by bone (float32): {np.array_equal(warp_pass(rig), reference)}")
    if rig is horse:
        print(f"  numpy frame by frame = bone by bone (float32): {np.array_equal(frame_by_frame(rig), reference)}")
