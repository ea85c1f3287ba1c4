"""Where a weight solve's time goes: the kernel cut short after each of its steps, one device.

    python benchmarks/weight_stages.py ../shared/data/horse_gallop.usdc --bones 30 --out DIR
    python benchmarks/weight_stages.py 200000x1000 --bones 100 --rounds 6 --device cuda:0 --out DIR

A seeded solver runs its clustering and ``--rounds`` rounds of a real file (or of NxT, a synthetic
articulated sequence, as in profile_solve.py); from that state the
weight solve runs as the rounds run it and as copies of its source that return early: after the
candidates are picked, after the pass over the frames, after the Gram matrix is filled, after the
first QP, after the truncation's QP, after the swap search (then comes the old support's check and
the writes). Each copy is the module's source with an early ``return`` patched in (the work before
it is the same code on the same state, so differences of medians are each step's cost), loaded
beside the real module as ``warpskin.ssdr._stages_N``. A cut keeps only what reaches it: a vertex
whose first QP already has K bones or fewer skips the truncation, so the later cuts time every
vertex's work up to there. On CUDA the first three cuts sit in its own pass over the frames (a
vertex a thread, its bones in bone order); the later ones are in the exact solve both share.

Every variant runs ``--repeats`` times, interleaved (host clock around a synchronise), medians kept.
Only timings: no variant's result is kept. Round_parts.py's "quarter of the frames" variant read
the pass over the frames from the whole solve's change, but the solves change with the frames too:
this is the direct measure.
"""

from __future__ import annotations

import importlib.util
import json
import platform
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # this checkout's warpskin, not an installed copy
from round_parts import arguments, time_interleaved  # noqa: E402  (the same options and clock)

# (name, anchor in kernels_weights.py, the cut's code, put "before" or "after" the anchor). Each copy
# sets a module constant STAGE, so wp.static keeps only that copy's cut in its kernel.
_ANCHOR_PICKED = "            hg = mat_gh()\n            for t in range(frames.shape[0]):"
_ANCHOR_PASSED = "            for u in range(count):\n                v = rest[first + u]\n                vh = wp.vec4d(v[0], v[1], v[2], wp.float64(1.0))\n                h = mat_h()"
_ANCHOR_GRAM = "        # Start from the vertex's current weights (its own bones are the first unknowns)."
_ANCHOR_QP = "        nnz = int(0)\n        for a in range(S):\n            if w[a] > wp.float64(0.0):\n                nnz += 1"
_ANCHOR_TRUNCATED = "            # The truncation is a start: swap bones in and out while that lowers the error."
_ANCHOR_SWAPPED = "            if n_own > 0 and same == 0:"
CUTS = [
    ("launch and arguments only", "            n = rest.shape[0]\n            first = (wp.tid() + offset) * G\n            count = wp.min(G, n - first)\n",
     "            if wp.static(STAGE == 0):\n                for u in range(count):\n                    new_indices[first + u, 0] = old_indices[first + u, 0]\n                return\n",
     "after"),
    ("candidates picked", _ANCHOR_PICKED,
     "            if wp.static(STAGE == 1):\n                for u in range(count):\n                    new_indices[first + u, 0] = picks[u * S] + picks[u * S + S - 1]\n                return\n",
     "before"),
    ("+ the pass over the frames", _ANCHOR_PASSED,
     "            if wp.static(STAGE == 2):\n                for u in range(count):\n                    acc = wp.vec4d()\n                    for a in range(S):\n                        acc += hg[u * S + a]\n                    rest_rhs[first + u] = wp.vec3d(acc[0], acc[1], acc[2] + acc[3])\n                return\n",
     "before"),
    ("+ the Gram matrix", _ANCHOR_GRAM,
     "        if wp.static(STAGE == 3):\n            errors[i] = scale + gram[1, 2] + rhs[3]\n            return\n", "before"),
    ("+ the first QP (all candidates)", _ANCHOR_QP,
     "        if wp.static(STAGE == 4):\n            errors[i] = w[0] + w[S - 1]\n            return\n", "before"),
    ("+ the truncation's QP", _ANCHOR_TRUNCATED,
     "            if wp.static(STAGE == 5):\n                errors[i] = w[0] + w[S - 1]\n                return\n", "before"),
    ("+ the swap search", _ANCHOR_SWAPPED,
     "            if wp.static(STAGE == 6):\n                errors[i] = w[0] + w[S - 1]\n                return\n", "before"),
]
# The same three cuts in CUDA's pass (a vertex a thread, its bones in bone order): (stage, anchor,
# code, where). The later cuts are in the shared exact solve, so one copy serves both devices.
_BY_BONE_START = "            i = wp.tid() + offset\n            v = rest[i]\n            vh = wp.vec4d(v[0], v[1], v[2], wp.float64(1.0))\n            bones, n_pick"
_BY_BONE_PICKED = "            places = slot_ranks(bones)"
_BY_BONE_PASSED = "            h = mat_h()\n            for a in range(S):\n                for r in range(S):\n                    if places[a] == r:"
BY_BONE_CUTS = [
    (0, _BY_BONE_START, "            if wp.static(STAGE == 0):\n                new_indices[wp.tid() + offset, 0] = old_indices[wp.tid() + offset, 0]\n                return\n", "before"),
    (1, _BY_BONE_PICKED, "            if wp.static(STAGE == 1):\n                new_indices[i, 0] = bones[0] + bones[S - 1]\n                return\n", "before"),
    (2, _BY_BONE_PASSED, "            if wp.static(STAGE == 2):\n                acc = wp.vec4d()\n                for a in range(S):\n                    acc += hs[a]\n                rest_rhs[i] = wp.vec3d(acc[0], acc[1], acc[2] + acc[3])\n                return\n", "before"),
]


def _cut_module(source: str, stage: int, folder: Path):
    """kernels_weights.py with every cut patched in, STAGE = ``stage``, imported beside the real one."""
    text = source
    for anchor, code, where in [cut[1:] for cut in CUTS] + [cut[1:] for cut in BY_BONE_CUTS]:
        assert text.count(anchor) == 1, anchor  # the kernel changed: mend the anchors
        text = text.replace(anchor, anchor + "\n" + code if where == "after" else code + anchor)
    text = text.replace("wp.set_module_options(OPTIONS)", f"wp.set_module_options(OPTIONS)\nSTAGE = {stage}", 1)
    path = folder / f"_stages_{stage}.py"
    path.write_text(text)
    name = f"warpskin.ssdr._stages_{stage}"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def main(argv: list[str] | None = None) -> int:
    args = arguments(__doc__).parse_args(argv)

    import warp as wp

    import warpskin
    from warpskin.ssdr import kernels_weights as kw
    from warpskin.ssdr.solver import SSDRSolver

    if Path(args.path).exists() or "x" not in args.path:
        anim = warpskin.load_animation(args.path)
    else:  # NxT: a synthetic articulated sequence (as profile_solve.py)
        from warpskin import synthetic

        n, t = (int(v) for v in args.path.split("x"))
        anim, _, _ = synthetic.articulated(n, t, args.bones, seed=0)
    s = SSDRSolver(anim, args.bones, device=args.device)
    s.initialize(seed=0)
    s.iterate(iterations=args.rounds)
    d, sub, step = s.data, s.subspace, s.weights
    alive = wp.ones(args.bones, dtype=wp.int32, device=s.device)

    def solve(module):
        def run():
            module.solve_weights(d.frames, d.rest, s.transforms, step.gram_q, sub.coeffs, step._basis, d.traj_sq,
                                 d.adj_offsets, d.adj, step.extra, step.indices, step.weights, step.neighbour_weights,
                                 step.next_indices, step.next_weights, step.errors, rest_rhs=step._rest_rhs,
                                 rows=step._rows, rank=step.screen_rank, alive=alive)  # fmt: skip
        return run

    source = Path(kw.__file__).read_text()
    with tempfile.TemporaryDirectory(prefix="warpskin-stages-") as folder:
        copies = [_cut_module(source, stage, Path(folder)) for stage in range(len(CUTS))]
        # Every copy compiles (NVRTC on CUDA: ~10 s each); side by side rather than at first launch.
        from warpskin.kernels.launch import preload

        preload([c.weight_kernel(s.max_influences, by_bone=s.device.is_cuda) for c in copies], s.device)
        variants = {name: solve(copy) for (name, *_), copy in zip(CUTS, copies)}
        variants["the whole solve (as the rounds run it)"] = solve(kw)
        times = time_interleaved(variants, args.repeats, s.device)
    where = f"{platform.processor() or platform.machine()}, CPU" if s.device.is_cpu else f"{s.device.name}, {s.device.alias}"
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    command = "python benchmarks/weight_stages.py " + " ".join(sys.argv[1:] if argv is None else argv)
    rows = {name: 1e3 * statistics.median(t) for name, t in times.items()}
    steps, last = {}, 0.0
    for name, ms in rows.items():
        steps[name] = ms - last
        last = ms
    (out / "results.json").write_text(json.dumps({"command": command, "device": where, "median_ms": rows,
                                                  "step_ms": steps, "all_seconds": times}, indent=1))  # fmt: skip
    lines = [f"# The weight solve cut short after each step, {Path(args.path).stem}, {args.bones} bones, "
             f"after {args.rounds} rounds ({where})", "", f"`{command}`", "",
             f"Median of {args.repeats} interleaved runs, host clock around a synchronise; each step's cost is the "
             "difference from the cut before it.", "",
             "| cut after | ms | the step |", "|---|---|---|"] + [
             f"| {name} | {ms:.2f} | {steps[name]:+.2f} |" for name, ms in rows.items()]  # fmt: skip
    (out / "results.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines[-len(rows) - 2:]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
