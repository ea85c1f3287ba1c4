"""A production solve's world-space error pass: numpy a frame at a time (metrics.world_report's own)
against the Warp pass the jobs now hand it (kernels/playback.world_errors, on the CPU here).

    python benchmarks/results/cpu_oneoffs_s27/world_ab.py

A random 100k-vertex, 300-frame, 50-bone rig (K = 4) against random frames, a different turn and
scale above the SkelRoot every frame, with and without 4 corrective shapes; each way twice,
alternated; medians, and the relative difference of the sums.
"""

import statistics
import time

import numpy as np
from scipy.spatial.transform import Rotation

from warpskin.kernels.playback import world_errors
from warpskin.metrics import _world_sums
from warpskin.model import Correctives, Skinning

n, t, b = 100_000, 300, 50
rng = np.random.default_rng(0)
skinning = Skinning(rng.normal(size=(n, 3)), np.argsort(rng.random((n, b)), axis=1)[:, :4].astype(np.int32),
                    rng.dirichlet(np.ones(4), size=n), np.tile(np.eye(4), (t, b, 1, 1)))  # fmt: skip
skinning.transforms[:, :, :3, :] += 0.1 * rng.normal(size=(t, b, 3, 4))
frames = rng.normal(size=(t, n, 3)).astype(np.float32)
to_world = np.tile(np.eye(4), (t, 1, 1))
to_world[:, :3, :3] = Rotation.random(t, random_state=1).as_matrix() * np.linspace(0.5, 2.0, t)[:, None, None]


class Anim:  # what _world_sums reads of an animation
    frame_count, frames = t, frames


Anim.to_world = to_world
for label, shapes in (("no shapes", None), ("4 corrective shapes", Correctives(rng.normal(size=(4, n, 3)),
                                                                              rng.normal(size=(t, 4)), list("abcd")))):
    ways = {
        "numpy, a frame at a time": lambda: _world_sums(Anim, skinning, shapes),
        "Warp pass": lambda: world_errors(skinning.rest, skinning.indices, skinning.weights, skinning.transforms,
                                          frames, to_world=to_world, device="cpu",
                                          shapes=None if shapes is None else (shapes.weights, shapes.offsets)),
    }  # fmt: skip
    ways["Warp pass"]()  # the module loads
    times, outs = {k: [] for k in ways}, {}
    for _ in range(2):
        for k, fn in ways.items():
            start = time.perf_counter()
            outs[k] = fn()
            times[k].append(time.perf_counter() - start)
    (sq_a, worst_a), (sq_b, worst_b) = outs.values()
    print(f"{n} x {t}, {b} bones, {label}:")
    for k, ts in times.items():
        print(f"  {k}: {statistics.median(ts):.2f} s")
    print(f"  sums' largest relative difference {np.abs(sq_b / sq_a - 1).max():.1e}, "
          f"worst error {abs(worst_b / worst_a - 1):.1e}")
