"""The weight solve's pass over the frames as a kernel of its own, a thread a vertex against 32 lanes a vertex (session 27).

    python benchmarks/results/gpu_h100_s27/oneoffs/pass_lanes.py 200000x1000 100 6

A probe, not a change. For each vertex and each of its 8 picked bones the pass sums
h_a = sum_t M_ta^T [v'_t; 0] (a vec4d). The kernel today does it a thread a vertex, bones in
bone order: a thread loads its 8 bones' rows every frame, and neighbouring threads mostly want
different bones, so a warp's load touches many lines. Here lane l of a vertex's warp owns
h[l // 4][l % 4]: the warp loads its vertex's 8 transforms a frame, 4 lanes a 32-byte row piece,
and the frame point once for all. Bones: each vertex's own bones, its screened extras, then its mesh
neighbours' bones, the first 8 distinct (the kernel's candidates, in place of its ranking), sorted, from a seeded solver after ROUNDS rounds.

Variants: `thread` (today's pass alone, [T, B] mat44d table), `lanes` ([T, B, 16] float64 copy
of the table), `lanes rows` (the bone-major [B, T, 3] point rows as float64 [B, T, 12]), in
blocks of 64/128/256 where it applies. The h of every variant must equal `thread`'s bit for
bit (the same products summed in the same order). Medians of 20 runs, host clock around a
synchronise.
"""

import statistics
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

import warpskin
from warpskin.ssdr.solver import SSDRSolver

wp.config.quiet = True
path, bones, rounds = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
device = sys.argv[4] if len(sys.argv) > 4 else "cuda:0"
S = 8
mat_h = wp.types.matrix(shape=(S, 4), dtype=wp.float64)


@wp.kernel
def pass_thread(frames: wp.array2d(dtype=wp.vec3), transforms: wp.array2d(dtype=wp.mat44d),
                picks: wp.array2d(dtype=wp.int32), h: wp.array2d(dtype=wp.vec4d)):  # fmt: skip
    i = wp.tid()
    hs = mat_h()
    for t in range(frames.shape[0]):
        p = wp.vec3d(frames[t, i])
        for r in range(S):
            m = transforms[t, picks[i, r]]
            hs[r] = hs[r] + (m[0] * p[0] + m[1] * p[1] + m[2] * p[2])
    for r in range(S):
        h[i, r] = hs[r]


@wp.kernel
def pass_lanes(frames: wp.array2d(dtype=wp.vec3), flat: wp.array3d(dtype=wp.float64),
               picks: wp.array2d(dtype=wp.int32), h: wp.array3d(dtype=wp.float64)):  # fmt: skip
    # flat[t, b, 4 k + c] = M_tb[k, c]; lane (r, c) sums column c of its bone's three point rows.
    tid = wp.tid()
    i = tid // 32
    r = (tid % 32) // 4
    c = tid % 4
    b = picks[i, r]
    acc = wp.float64(0.0)
    for t in range(frames.shape[0]):
        p = wp.vec3d(frames[t, i])
        acc = acc + (flat[t, b, c] * p[0] + flat[t, b, 4 + c] * p[1] + flat[t, b, 8 + c] * p[2])
    h[i, r, c] = acc


@wp.kernel
def pass_lanes_rows(frames: wp.array2d(dtype=wp.vec3), rows: wp.array3d(dtype=wp.float64),
                    picks: wp.array2d(dtype=wp.int32), h: wp.array3d(dtype=wp.float64)):  # fmt: skip
    # rows[b, t, 4 k + c] = M_tb[k, c] (bone-major, the homogeneous row left out).
    tid = wp.tid()
    i = tid // 32
    r = (tid % 32) // 4
    c = tid % 4
    b = picks[i, r]
    acc = wp.float64(0.0)
    for t in range(frames.shape[0]):
        p = wp.vec3d(frames[t, i])
        acc = acc + (rows[b, t, c] * p[0] + rows[b, t, 4 + c] * p[1] + rows[b, t, 8 + c] * p[2])
    h[i, r, c] = acc


if Path(path).exists() or "x" not in path:
    anim = warpskin.load_animation(path)
else:
    from warpskin import synthetic

    n, t = (int(v) for v in path.split("x"))
    anim, _, _ = synthetic.articulated(n, t, bones, seed=0)
s = SSDRSolver(anim, bones, device=device)
s.initialize(seed=0)
s.iterate(iterations=rounds)
d, step = s.data, s.weights
own, extra, wts = step.indices.numpy(), step.extra.numpy(), step.weights.numpy()
offsets, adj = d.adj_offsets.numpy(), d.adj.numpy()
n = own.shape[0]
picks = np.empty((n, S), np.int32)
for i in range(n):
    mine = [int(b) for b, w in zip(own[i], wts[i]) if w > 0]
    near = [int(b) for j in adj[offsets[i]:offsets[i + 1]] for b, w in zip(own[j], wts[j]) if w > 0]
    seen = list(dict.fromkeys(mine + [int(b) for b in extra[i] if b >= 0] + near))[:S]
    seen += [seen[0]] * (S - len(seen))
    picks[i] = sorted(seen)
tf = s.transforms.numpy()
T, B = tf.shape[:2]
picks_w = wp.array(picks, dtype=wp.int32, device=device)
flat = wp.array(tf.reshape(T, B, 16), dtype=wp.float64, device=device)
rows = wp.array(np.ascontiguousarray(tf[:, :, :3, :].transpose(1, 0, 2, 3).reshape(B, T, 12)), dtype=wp.float64,
                device=device)  # fmt: skip
h_thread = wp.empty((n, S), dtype=wp.vec4d, device=device)
outs = {}
runs = {}
for block in (64, 128, 256):
    runs[f"thread, blocks of {block}"] = (pass_thread, n, [d.frames, s.transforms, picks_w, h_thread], block, None)
for name, kernel, table in (("lanes", pass_lanes, flat), ("lanes rows", pass_lanes_rows, rows)):
    for block in (64, 128, 256):
        out = wp.empty((n, S, 4), dtype=wp.float64, device=device)
        runs[f"{name}, blocks of {block}"] = (kernel, 32 * n, [d.frames, table, picks_w, out], block, out)


def go(kernel, dim, inputs, block, _out):
    wp.launch(kernel, dim=dim, inputs=inputs, device=device, block_dim=block)


for run in runs.values():
    go(*run)
wp.synchronize_device(device)
times = {name: [] for name in runs}
for _ in range(20 if wp.get_device(device).is_cuda else 2):
    for name, run in runs.items():
        start = time.perf_counter()
        go(*run)
        wp.synchronize_device(device)
        times[name].append(time.perf_counter() - start)
base = h_thread.numpy().reshape(n, S, 4)
share = np.mean([len(set(picks[i])) for i in range(n)])
print(f"{path}, {bones} bones, after {rounds} rounds, {wp.get_device(device).name}; {share:.2f} distinct bones a vertex")
for name, ts in times.items():
    out = runs[name][4]
    same = True if out is None else bool(np.array_equal(out.numpy(), base))
    gbs = n * T * 12 / statistics.median(ts) / 1e9
    print(f"  {name}: {1e3 * statistics.median(ts):.3f} ms (min {1e3 * min(ts):.3f}), frames at {gbs:.0f} GB/s, "
          f"h bit for bit: {same}")
