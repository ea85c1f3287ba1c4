"""CUDA's by-bone pass reading each frame's transforms from shared memory (tiles), against the [T, B] table (session 27).

    python benchmarks/results/gpu_h100_s27/oneoffs/pass_tiles.py ../shared/data/horse_gallop.usdc 30 20
    python benchmarks/results/gpu_h100_s27/oneoffs/pass_tiles.py 200000x1000 100 6

A probe, not a change. In the by-bone pass a thread reads its vertex's 8 bones' transforms of
each frame from the [T, B] table in global memory; neighbouring threads mostly want different
bones, so each of those loads touches up to 32 lines (the pass is 8.5 of the solve's 9.9 ms at
200k x 1000 x 100, session 26). Here each block of 64 threads first copies FC frames' rows of
every bone into shared memory (one cooperative, coalesced load) and the threads read their rows
from there. Variants (copies of kernels_weights.py with the pass edited):

- mat44d: a tile of FC x BCAP mat44d (128 bytes a bone: every thread's row in the same banks);
- rows: FC x BCAP x 3 vec4d (96 bytes a bone, the homogeneous row left out);
- pad13: FC x (BCAP * 13) float64, 13 doubles a bone (an odd stride in 8-byte words: the
  banks of different bones differ), rows rebuilt as vec4d.

Same products in the same order, so every variant's weights must equal the table's bit for bit
(checked). From a seeded solver's state after ROUNDS rounds, the variants run interleaved
(medians of 20, host clock around a synchronise). Also runs on the CPU (a block is one thread
there: slow, but a check that the variants compile and agree).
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
device = sys.argv[4] if len(sys.argv) > 4 else "cuda:0"
BCAP = 128
source = Path(kw.__file__).read_text()

OLD_PASS = """            hs = mat_h()
            for t in range(frames.shape[0]):
                p = wp.vec3d(frames[t, i])
                for r in range(S):
                    m = transforms[t, order[r]]
                    hs[r] = hs[r] + (m[0] * p[0] + m[1] * p[1] + m[2] * p[2])
"""
TILE_LOOP = """            hs = mat_h()
            n_frames = frames.shape[0]
            for t0 in range(0, n_frames, FC):
                tile = wp.tile_load(rows, shape=SHAPE, offset=OFFSET, storage="shared")
                for tt in range(wp.min(FC, n_frames - t0)):
                    p = wp.vec3d(frames[t0 + tt, i])
                    for r in range(S):
BODY
"""
BODIES = {
    "mat44d": """                        m = wp.tile_extract(tile, tt, order[r])
                        hs[r] = hs[r] + (m[0] * p[0] + m[1] * p[1] + m[2] * p[2])""",
    "rows": """                        b = order[r]
                        r0 = wp.tile_extract(tile, tt, b, 0)
                        r1 = wp.tile_extract(tile, tt, b, 1)
                        r2 = wp.tile_extract(tile, tt, b, 2)
                        hs[r] = hs[r] + (r0 * p[0] + r1 * p[1] + r2 * p[2])""",
    "pad13": """                        o = order[r] * 13
                        r0 = wp.vec4d(wp.tile_extract(tile, tt, o), wp.tile_extract(tile, tt, o + 1), wp.tile_extract(tile, tt, o + 2), wp.tile_extract(tile, tt, o + 3))
                        r1 = wp.vec4d(wp.tile_extract(tile, tt, o + 4), wp.tile_extract(tile, tt, o + 5), wp.tile_extract(tile, tt, o + 6), wp.tile_extract(tile, tt, o + 7))
                        r2 = wp.vec4d(wp.tile_extract(tile, tt, o + 8), wp.tile_extract(tile, tt, o + 9), wp.tile_extract(tile, tt, o + 10), wp.tile_extract(tile, tt, o + 11))
                        hs[r] = hs[r] + (r0 * p[0] + r1 * p[1] + r2 * p[2])""",
}
SIGNATURES = {
    "mat44d": "        rows: wp.array2d(dtype=wp.mat44d),",
    "rows": "        rows: wp.array3d(dtype=wp.vec4d),",
    "pad13": "        rows: wp.array2d(dtype=wp.float64),",
}
SHAPES = {"mat44d": ("(FC, BCAP)", "(t0, 0)"), "rows": ("(FC, BCAP, 3)", "(t0, 0, 0)"),
          "pad13": ("(FC, BCAP * 13)", "(t0, 0)")}


def variant(name: str, fc: int, block: int = 64):
    """A copy of kernels_weights whose by-bone pass reads ``name``'s tile of ``fc`` frames, in blocks of ``block``."""
    text = source
    loop = TILE_LOOP.replace("BODY", BODIES[name]).replace("SHAPE", SHAPES[name][0]).replace("OFFSET", SHAPES[name][1])
    loop = loop.replace("FC", str(fc)).replace("BCAP * 13", str(BCAP * 13)).replace("BCAP", str(BCAP))
    # The threads past the last vertex take part in the block's loads: they work on the last
    # vertex and write nothing.
    edits = [
        (OLD_PASS, loop),
        ("            i = wp.tid() + offset\n            v = rest[i]\n",
         "            i_thread = wp.tid() + offset\n            i = wp.min(i_thread, rest.shape[0] - 1)\n            v = rest[i]\n"),
        ("            solve_picked(i, h, bones, n_pick, n_own, vh, gram_q, traj_sq, adj_offsets, adj, old_indices,\n",
         "            if i_thread < rest.shape[0]:\n              solve_picked(i, h, bones, n_pick, n_own, vh, gram_q, traj_sq, adj_offsets, adj, old_indices,\n"),
        ("        rows: wp.array3d(dtype=wp.vec4d),\n        gram_q", SIGNATURES[name] + "\n        gram_q"),
        ("    if by_bone:\n        rows = _no_rows(device)\n", "    if by_bone:\n        pass  # the caller's tile table\n"),
        ("        dim=(rest.shape[0] + group - 1) // group,",
         f"        dim=((rest.shape[0] + {block - 1}) // {block}) * {block} if by_bone else (rest.shape[0] + group - 1) // group,"),
        ('"block_dim": 64}', f'"block_dim": {block}}}'),
    ]
    for old, new in edits:
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    folder = Path(tempfile.mkdtemp(prefix=f"warpskin-{name}-"))
    mod_name = f"warpskin.ssdr._pass_{name}_{fc}_{block}"
    (folder / f"{mod_name}.py").write_text(text)
    spec = importlib.util.spec_from_file_location(mod_name, folder / f"{mod_name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[mod_name] = module
    spec.loader.exec_module(module)
    return module


def table(name: str, transforms: np.ndarray):
    """The variant's copy of the [T, B] transforms (built once: a probe of the pass only)."""
    t, b = transforms.shape[:2]
    if name == "mat44d":
        return wp.array(transforms, dtype=wp.mat44d, device=device)
    if name == "rows":
        return wp.array(np.ascontiguousarray(transforms[:, :, :3, :]), dtype=wp.vec4d, device=device)
    padded = np.zeros((t, b, 13))
    padded[:, :, :12] = transforms[:, :, :3, :].reshape(t, b, 12)
    return wp.array(padded.reshape(t, b * 13), dtype=wp.float64, device=device)


if Path(path).exists() or "x" not in path:
    anim = warpskin.load_animation(path)
else:
    from warpskin import synthetic

    n, t = (int(v) for v in path.split("x"))
    anim, _, _ = synthetic.articulated(n, t, bones, seed=0)
s = SSDRSolver(anim, bones, device=device)
s.initialize(seed=0)
s.iterate(iterations=rounds)
d, sub, step = s.data, s.subspace, s.weights
alive = wp.ones(bones, dtype=wp.int32, device=s.device)
tf = s.transforms.numpy()
kinds = [(n, variant(n, fc, block), fc, block) for n, fc, block in
         (("mat44d", 2, 64), ("rows", 2, 64), ("rows", 4, 64), ("rows", 2, 128), ("rows", 4, 256), ("pad13", 2, 64),
          ("pad13", 4, 64))]
outs = {}


def solve(label, module, rows):
    ind, wts, err = wp.empty_like(step.next_indices), wp.empty_like(step.next_weights), wp.empty_like(step.errors)
    outs[label] = (ind, wts, err)

    def run():
        module.solve_weights(d.frames, d.rest, s.transforms, step.gram_q, sub.coeffs, step._basis, d.traj_sq,
                             d.adj_offsets, d.adj, step.extra, step.indices, step.weights, step.neighbour_weights,
                             ind, wts, err, rest_rhs=wp.empty_like(step._rest_rhs), rank=step.screen_rank,
                             alive=alive, rows=rows, by_bone=True)  # fmt: skip
    return run


runs = {"table": solve("table", kw, None)}
for name, module, fc, block in kinds:
    label = f"{name} FC={fc} block {block}"
    runs[label] = solve(label, module, table(name, tf))
times = {name: [] for name in runs}
start = time.perf_counter()
for run in runs.values():
    run()
wp.synchronize_device(s.device)
print(f"first runs (compiles) {time.perf_counter() - start:.1f} s")
repeats = 20 if wp.get_device(device).is_cuda else 2
for _ in range(repeats):
    for name, run in runs.items():
        t0 = time.perf_counter()
        run()
        wp.synchronize_device(s.device)
        times[name].append(time.perf_counter() - t0)
print(f"{path}, {bones} bones, after {rounds} rounds, {wp.get_device(s.device).name}")
base = tuple(a.numpy() for a in outs["table"])
for name, ts in times.items():
    got = tuple(a.numpy() for a in outs[name])
    same = all(np.array_equal(x, y) for x, y in zip(base, got))
    print(f"  {name}: {1e3 * statistics.median(ts):.3f} ms (min {1e3 * min(ts):.3f}), bit for bit: {same}")
