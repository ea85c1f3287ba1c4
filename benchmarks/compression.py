"""Part III figures: weight reduction and two-layer compression, quality, storage and speed.

For each sequence (``../shared/data``: horse_gallop, samba), in one process:

1. a dense rig: ``warpskin.decompose(anim, 30, max_influences=8)`` (E_RMS
   against the animation), cached as a UsdSkel file in ``--cache`` and read
   back with ``load_skinned`` (what ``warpskin reduce`` / ``compress`` see);
2. against that rig's own deformation (E_RMS as in DESIGN.md): K=4 by plain
   truncation and by ``warpskin.reduce_weights``, and two-layer
   ``warpskin.compress`` for a sweep of V, with storage card(D) + card(A)
   against card(W); each also against the original animation;
3. skinning throughput (vertices x frames per second, every frame in one
   launch, float32) of the playback kernels of ``kernels/twolayer.py``: dense
   LBS (all B bones), K-sparse LBS (K = 8, the rig; K = 4, reduced) and
   two-layer (per-frame virtual-bone blend + 2 transforms per vertex), on
   the real rigs and on synthetic rigs of the same sizes (plus, on CUDA, a
   1M-vertex x 100-frame one).

The paper's claim (Le & Deng 2013): two-layer skinning about 20% faster than
4-bone LBS and 5x faster than dense LBS.

    python benchmarks/compression.py                                  # CPU: everything
    python benchmarks/compression.py --throughput-only --device cuda:0 --device cpu

``--throughput-only`` needs only numpy and warp (no usd-core, no data): the
synthetic rigs have the real ones' sizes (vertices, frames, bones, slots,
virtual bones, dictionary slots). Writes JSON (``--out``) and prints markdown.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from compare import machine  # noqa: E402  (one description of the machine for every benchmark)
DATA = HERE.parents[1] / "shared" / "data"
SETS = ("horse_gallop", "samba")
SWEEP = (30, 50, 100, 200, 400)
#: Synthetic playback sizes: name -> (vertices, frames); bones, slots and V as the real rigs.
#: "large" (an engine-sized batch) is timed on CUDA devices only.
SIZES = {"horse_gallop": (8431, 48), "samba": (9971, 175), "large": (1_000_000, 100)}


def device_name(device: str) -> str:
    import warp as wp

    d = wp.get_device(device)
    if d.is_cuda:
        return f"{d.name} ({device})"
    from warpskin.kernels.launch import cpu_threads

    return f"CPU ({cpu_threads()} threads): {machine()}"


# ------------------------------------------------------------------ quality


def dense_rig(name: str, bones: int, influences: int, cache: Path):
    """The dense rig of a sequence as a UsdSkel asset (decomposed once, cached), and the animation."""
    import warpskin
    from warpskin.io import write_usd
    from warpskin.io.skinned import load_skinned

    anim = warpskin.load_animation(DATA / f"{name}.usdc")
    path = cache / f"{name}_b{bones}_k{influences}.usdc"
    info = cache / f"{name}_b{bones}_k{influences}.json"
    if not path.exists() or not info.exists():
        start = time.perf_counter()
        result = warpskin.decompose(anim, bones, max_influences=influences)
        write_usd(result, path)
        info.write_text(json.dumps({"e_rms": result.report.e_rms, "seconds": time.perf_counter() - start}))
    return anim, load_skinned(path), json.loads(info.read_text())


def quality(name: str, args) -> tuple[dict, dict]:
    """Figures of one sequence; also returns the rigs for the playback timing."""
    import warpskin
    from warpskin.metrics import e_rms
    from warpskin.model import Skinning
    from warpskin.compression import truncate

    anim, rig, info = dense_rig(name, args.bones, args.influences, args.cache)
    diag = rig.animation.bbox_diagonal()
    reference = rig.animation.frames
    original = anim.frames

    def against_animation(points):
        return e_rms(original, points, diag)

    sk = rig.skinning
    row = {
        "sequence": name, "vertices": sk.vertex_count, "frames": sk.frame_count, "bones": sk.bone_count,
        "influences": args.influences, "card_weights": int(np.count_nonzero(sk.weights)),
        "mean_influences": float((sk.weights > 0).sum(axis=1).mean()),
        "dense_e_rms": info["e_rms"], "dense_e_rms_check": against_animation(reference),
    }
    t_idx, t_w = truncate(sk.indices, sk.weights, args.max_influences)
    truncated = Skinning(sk.rest, t_idx, t_w, sk.transforms).skin()
    start = time.perf_counter()
    reduced_skinning, reduced_report = warpskin.reduce_weights(sk, args.max_influences, device=args.quality_device)
    reduced = dataclasses.replace(rig, skinning=reduced_skinning, report=reduced_report)
    row["reduce_seconds"] = time.perf_counter() - start
    row["truncation_e_rms"] = reduced.report.truncation_e_rms
    row["truncation_e_rms_animation"] = against_animation(truncated)
    row["reduce_e_rms"] = reduced.report.e_rms
    row["reduce_e_rms_animation"] = against_animation(reduced.skinning.skin())
    row["card_reduced"] = int(np.count_nonzero(reduced.skinning.weights))
    row["two_layer"] = []
    rigs = {"rig": rig, "reduced": reduced}
    for v in args.virtual_bones:
        start = time.perf_counter()
        faces = (rig.animation.face_counts, rig.animation.face_indices)
        factors, rep = warpskin.compress(sk, v, faces=faces, device=args.quality_device, seed=0)
        seconds = time.perf_counter() - start
        points = factors.skin()
        row["two_layer"].append({
            "virtual_bones": v, "e_rms": rep.e_rms, "max_error": rep.max_error,
            "e_rms_animation": against_animation(points), "card_two_layer": rep.card_two_layer,
            "card_dictionary": rep.card_dictionary, "dictionary_influences": rep.dictionary_influences,
            "usdskel_influences": rep.max_influences, "iterations": rep.iterations, "seconds": seconds,
        })
        if v == args.playback_virtual_bones:
            rigs["two_layer"] = factors
        print(f"  {name} V={v}: E_RMS {rep.e_rms:.4f} ({seconds:.1f} s)", flush=True)
    assert np.allclose(reference, sk.skin(), atol=1e-5 * diag)
    return row, rigs


# --------------------------------------------------------------- throughput


def synthetic_rigs(n: int, t: int, b: int, k_dense: int, k: int, v: int, c: int, seed: int = 0) -> dict:
    """Random rigs of the given sizes (only sizes matter for playback speed)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    rest = rng.normal(size=(n, 3)).astype(np.float32)
    xf = np.tile(np.eye(4, dtype=np.float32), (t, b, 1, 1))
    xf[..., :3, :3] = Rotation.random(t * b, random_state=seed).as_matrix().reshape(t, b, 3, 3)
    xf[..., :3, 3] = rng.normal(size=(t, b, 3))

    def slots(rows, width):
        idx = np.argsort(rng.random((rows, b)), axis=1)[:, :width].astype(np.int32)
        w = rng.random((rows, width)).astype(np.float32) + 0.05
        return idx, w / w.sum(axis=1, keepdims=True)

    dense = rng.random((n, b)).astype(np.float32)
    dense /= dense.sum(axis=1, keepdims=True)
    pairs = np.argsort(rng.random((n, v)), axis=1)[:, :2].astype(np.int32)
    s = rng.random(n).astype(np.float32)
    return {
        "rest": rest, "transforms": xf, "dense": dense, "sparse": {k_dense: slots(n, k_dense), k: slots(n, k)},
        "dictionary": slots(v, c), "pairs": pairs, "coefficients": np.stack([s, 1 - s], axis=1),
    }


def real_rigs(rigs: dict, k_dense: int, k: int) -> dict:
    rig, reduced, tl = rigs["rig"], rigs["reduced"], rigs["two_layer"]
    joints, weights = tl.dictionary_slots()
    sk = rig.skinning
    return {
        "rest": sk.rest.astype(np.float32), "transforms": sk.transforms.astype(np.float32),
        "dense": sk.dense_weights().astype(np.float32),
        "sparse": {
            k_dense: (sk.indices.astype(np.int32), sk.weights.astype(np.float32)),
            k: (reduced.skinning.indices.astype(np.int32), reduced.skinning.weights.astype(np.float32)),
        },
        "dictionary": (joints, weights.astype(np.float32)), "pairs": tl.indices.astype(np.int32),
        "coefficients": tl.coefficients.astype(np.float32),
    }


def timed(fns: dict, device, min_seconds: float) -> dict:
    """Seconds per call of each function, interleaved so that every one sees the same machine.

    After a warm-up (compiles), each function gets a batch size that takes
    about 20 ms; then rounds of one batch per function, in turn, until every
    function had ``min_seconds``; the best batch mean of each. A shared
    machine's speed drifts: measuring one kernel after the other would put
    the drift into the ratios.
    """
    import warp as wp

    def run(fn, count):
        start = time.perf_counter()
        for _ in range(count):
            fn()
        wp.synchronize_device(device)
        return time.perf_counter() - start

    batch = {}
    for key, fn in fns.items():
        run(fn, 1)
        count = 1
        while (took := run(fn, count)) < 0.02 and count < 1 << 20:
            count *= 2
        batch[key] = count
    best = {key: np.inf for key in fns}
    spent = 0.0
    while spent < min_seconds:
        for key, fn in fns.items():
            took = run(fn, batch[key])
            best[key] = min(best[key], took / batch[key])
            spent += took / len(fns)
    return best


def throughput(arrays: dict, device: str, min_seconds: float) -> dict:
    """Vertices x frames per second of dense, K-sparse and two-layer LBS on ``device``."""
    import warp as wp

    from warpskin.kernels import common

    d = wp.get_device(device)
    n = arrays["rest"].shape[0]
    t = arrays["transforms"].shape[0]
    rest = wp.array(arrays["rest"], dtype=wp.vec3, device=d)
    xf = wp.array(arrays["transforms"], dtype=wp.mat44, device=d)
    out = wp.empty((t, n), dtype=wp.vec3, device=d)
    dense = wp.array(arrays["dense"], dtype=wp.float32, device=d)
    fns = {"dense": lambda: common.skin_dense(rest, dense, xf, out=out)}
    sparse_keys = []
    for k, (idx, w) in sorted(arrays["sparse"].items(), reverse=True):
        idx_wp = wp.array(idx, dtype=wp.int32, device=d)
        w_wp = wp.array(w, dtype=wp.float32, device=d)
        fns[f"sparse_k{k}"] = lambda idx_wp=idx_wp, w_wp=w_wp: common.skin_sparse(rest, idx_wp, w_wp, xf, out=out)
        sparse_keys.append(f"sparse_k{k}")
    joints = wp.array(arrays["dictionary"][0], dtype=wp.int32, device=d)
    dweights = wp.array(arrays["dictionary"][1], dtype=wp.float32, device=d)
    pairs = wp.array(arrays["pairs"], dtype=wp.int32, device=d)
    coeffs = wp.array(arrays["coefficients"], dtype=wp.float32, device=d)
    virtual = wp.empty((t, joints.shape[0]), dtype=wp.mat44, device=d)

    def two_layer():
        common.blend_virtual_bones(joints, dweights, xf, out=virtual)
        common.skin_sparse(rest, pairs, coeffs, virtual, out=out)

    fns["two_layer"] = two_layer
    fns["two_layer_blend"] = lambda: common.blend_virtual_bones(joints, dweights, xf, out=virtual)
    seconds = timed(fns, d, min_seconds)
    result = {f"{key}_seconds": value for key, value in seconds.items()}
    for key in ("dense", *sparse_keys, "two_layer"):
        result[f"{key}_rate"] = n * t / seconds[key]
    result.update(vertices=n, frames=t, bones=arrays["transforms"].shape[1], virtual_bones=joints.shape[0],
                  dictionary_slots=joints.shape[1], device=device_name(device))
    return result


# ------------------------------------------------------------------- output


def markdown(report: dict) -> str:
    lines = []
    if report.get("quality"):
        lines += [
            f"Quality (machine: {report['machine']}); E_RMS against the dense rig's own deformation "
            "(in brackets: against the original animation).",
            "",
            "| sequence | dense rig E_RMS | K=4 truncation | K=4 reduce | card(W) |",
            "|---|---|---|---|---|",
        ]
        for row in report["quality"]:
            lines.append(
                f"| {row['sequence']} ({row['vertices']} v, {row['frames']} f, {row['bones']} bones x "
                f"{row['influences']}, {row['mean_influences']:.1f} used) | {row['dense_e_rms']:.3f} "
                f"| {row['truncation_e_rms']:.3f} ({row['truncation_e_rms_animation']:.3f}) "
                f"| {row['reduce_e_rms']:.3f} ({row['reduce_e_rms_animation']:.3f}) | {row['card_weights']} |"
            )
        lines += [
            "",
            "| sequence | V | two-layer E_RMS | card(D) + card(A) | vs card(W) | UsdSkel influences | seconds |",
            "|---|---|---|---|---|---|---|",
        ]
        for row in report["quality"]:
            for tl in row["two_layer"]:
                lines.append(
                    f"| {row['sequence']} | {tl['virtual_bones']} | {tl['e_rms']:.3f} ({tl['e_rms_animation']:.3f}) "
                    f"| {tl['card_dictionary']} + {row['vertices'] * 2} = {tl['card_two_layer']} "
                    f"| {tl['card_two_layer'] / row['card_weights']:.2f} | {tl['usdskel_influences']} "
                    f"| {tl['seconds']:.1f} |"
                )
        lines.append("")
    if report.get("throughput"):
        lines += [
            "Playback throughput, million vertices x frames per second (float32, all frames in one launch):",
            "",
            "| device | rig | N x T | dense (B) | K=8 | K=4 | two-layer (V) | two-layer vs K=4 | two-layer vs dense |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for row in report["throughput"]:
            lines.append(
                f"| {row['device']} | {row['rig']} | {row['vertices']} x {row['frames']} "
                f"| {row['dense_rate'] / 1e6:.1f} ({row['bones']}) | {row['sparse_k8_rate'] / 1e6:.1f} "
                f"| {row['sparse_k4_rate'] / 1e6:.1f} | {row['two_layer_rate'] / 1e6:.1f} ({row['virtual_bones']}) "
                f"| {row['two_layer_rate'] / row['sparse_k4_rate']:.2f}x "
                f"| {row['two_layer_rate'] / row['dense_rate']:.2f}x |"
            )
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sets", nargs="*", default=list(SETS), help="sequences in ../shared/data")
    p.add_argument("--bones", type=int, default=30, help="bones of the dense rig (default 30)")
    p.add_argument("--influences", type=int, default=8, help="influences of the dense rig (default 8)")
    p.add_argument("--max-influences", type=int, default=4, help="K of truncation and reduce (default 4)")
    p.add_argument("--virtual-bones", type=int, nargs="*", default=list(SWEEP), help="the sweep of V")
    p.add_argument("--playback-virtual-bones", type=int, default=100, help="V of the timed two-layer rig")
    p.add_argument("--dictionary-slots", type=int, default=9, help="c of the synthetic two-layer rigs")
    p.add_argument("--device", action="append", help="Warp device(s) of the throughput runs (default cpu)")
    p.add_argument("--quality-device", default="cpu", help="device of decompose / reduce / compress")
    p.add_argument("--throughput-only", action="store_true", help="synthetic rigs only: no data, no usd-core")
    p.add_argument("--no-large", action="store_true", help="skip the 1M-vertex synthetic case (CUDA only anyway)")
    p.add_argument("--min-seconds", type=float, default=3.0, help="timing per kernel (default 3 s, interleaved)")
    p.add_argument("--cache", type=Path, default=Path(os.environ.get("TMPDIR", "/tmp")) / "warpskin-bench")
    p.add_argument("--out", type=Path, default=HERE / "results" / "compression.json")
    args = p.parse_args(argv)
    devices = args.device or ["cpu"]

    from warpskin.device import init_warp

    for device in devices:
        init_warp(device)
    report = {"machine": machine(), "quality": [], "throughput": []}
    rigs_of = {}
    if not args.throughput_only:
        args.cache.mkdir(parents=True, exist_ok=True)
        if args.playback_virtual_bones not in args.virtual_bones:
            args.virtual_bones.append(args.playback_virtual_bones)
        for name in args.sets:
            print(f"{name}: quality", flush=True)
            row, rigs = quality(name, args)
            report["quality"].append(row)
            rigs_of[name] = rigs
    k_dense, k = args.influences, args.max_influences
    for device in devices:
        for name, rigs in rigs_of.items():
            print(f"{name}: throughput of the real rigs on {device}", flush=True)
            row = throughput(real_rigs(rigs, k_dense, k), device, args.min_seconds)
            report["throughput"].append({"rig": f"{name} (real)", **row})
        for name, (n, t) in SIZES.items():
            if name == "large" and (args.no_large or not device.startswith("cuda")):
                continue
            if not args.throughput_only and name != "large" and name not in args.sets:
                continue
            print(f"{name}: throughput of a synthetic rig on {device}", flush=True)
            arrays = synthetic_rigs(n, t, args.bones, k_dense, k, args.playback_virtual_bones, args.dictionary_slots)
            row = throughput(arrays, device, args.min_seconds)
            report["throughput"].append({"rig": f"{name} (synthetic)", **row})
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(markdown(report))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
