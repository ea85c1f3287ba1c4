"""CUDA's by-bone pass reading a float32 copy of the transforms, against the float64 table (session 26).

    python benchmarks/results/gpu_h100_s26/oneoffs/pass_f32.py ../shared/data/horse_gallop.usdc 30 20
    python benchmarks/results/gpu_h100_s26/oneoffs/pass_f32.py 200000x1000 100 6

A probe, not a change: a copy of kernels_weights.py whose kernel takes the [T, B] transforms as
mat44 (float32) and multiplies the frame point by them in float32, summing in float64 as before.
From a seeded solver's state after ROUNDS rounds, both weight solves run interleaved (medians of
20 on the host clock around a synchronise); then how far the float32 pass's weights and errors
are from the float64 ones. At 200k x 1000 x 100 the pass over the frames is 8.5 of the solve's
9.9 ms (weight_stages.py); the transforms are 8 of its loads a frame, 128 bytes each.
"""

import importlib.util
import statistics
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
path, bones, rounds = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
source = Path(kw.__file__).read_text()
edits = [
    ("        transforms: wp.array2d(dtype=wp.mat44d),\n        rows: wp.array3d(dtype=wp.vec4d),",
     "        transforms: wp.array2d(dtype=wp.mat44),\n        rows: wp.array3d(dtype=wp.vec4d),"),
    ("                p = wp.vec3d(frames[t, i])\n                for r in range(S):\n                    m = transforms[t, order[r]]\n"
     "                    hs[r] = hs[r] + (m[0] * p[0] + m[1] * p[1] + m[2] * p[2])",
     "                p = frames[t, i]\n                for r in range(S):\n                    m = transforms[t, order[r]]\n"
     "                    hs[r] = hs[r] + wp.vec4d(m[0] * p[0] + m[1] * p[1] + m[2] * p[2])"),
]
for old, new in edits:
    assert source.count(old) == 1, old
    source = source.replace(old, new)
folder = Path(tempfile.mkdtemp(prefix="warpskin-f32-"))
(folder / "_pass_f32.py").write_text(source)
spec = importlib.util.spec_from_file_location("warpskin.ssdr._pass_f32", folder / "_pass_f32.py")
f32 = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = f32
spec.loader.exec_module(f32)

if Path(path).exists() or "x" not in path:
    anim = warpskin.load_animation(path)
else:
    from warpskin import synthetic

    n, t = (int(v) for v in path.split("x"))
    anim, _, _ = synthetic.articulated(n, t, bones, seed=0)
s = SSDRSolver(anim, bones, device="cuda:0")
s.initialize(seed=0)
s.iterate(iterations=rounds)
d, sub, step = s.data, s.subspace, s.weights
alive = wp.ones(bones, dtype=wp.int32, device=s.device)
t32 = wp.array(s.transforms.numpy().astype(np.float32), dtype=wp.mat44, device=s.device)
outs = {}


def solve(module, transforms, name):
    ind, wts, err = wp.empty_like(step.next_indices), wp.empty_like(step.next_weights), wp.empty_like(step.errors)
    outs[name] = (ind, wts, err)

    def run():
        module.solve_weights(d.frames, d.rest, transforms, step.gram_q, sub.coeffs, step._basis, d.traj_sq,
                             d.adj_offsets, d.adj, step.extra, step.indices, step.weights, step.neighbour_weights,
                             ind, wts, err, rest_rhs=wp.empty_like(step._rest_rhs), rank=step.screen_rank,
                             alive=alive)  # fmt: skip
    return run


runs = {"float64 table": solve(kw, s.transforms, "float64 table"), "float32 copy": solve(f32, t32, "float32 copy")}
times = {name: [] for name in runs}
for run in runs.values():
    run()
wp.synchronize_device(s.device)
for _ in range(20):
    for name, run in runs.items():
        start = time.perf_counter()
        run()
        wp.synchronize_device(s.device)
        times[name].append(time.perf_counter() - start)
print(f"{path}, {bones} bones, after {rounds} rounds, {wp.get_device(s.device).name}")
for name, ts in times.items():
    print(f"  {name}: {1e3 * statistics.median(ts):.3f} ms (min {1e3 * min(ts):.3f})")
(i64, w64, e64), (i32, w32, e32) = (tuple(a.numpy() for a in outs[k]) for k in runs)
print(f"  same bones: {np.mean(i64 == i32):.5f} of slots; weights max |diff| {np.abs(w64 - w32).max():.2e}; "
      f"total error {e64.sum():.6e} vs {e32.sum():.6e} (rel {abs(e32.sum() / e64.sum() - 1):.2e})")
