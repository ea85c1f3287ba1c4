"""``warpskin compress``: a UsdSkel asset -> two-layer skinning W = D A (virtual bones)."""

from __future__ import annotations

import time

from ..errors import InputError
from .common import Progress, add_common, add_skinned_io, check_outputs, emit, finish_report, native_stderr_quiet


def register(sub) -> None:
    c = sub.add_parser(
        "compress",
        help="UsdSkel asset -> two-layer skinning: V virtual bones, 2 per vertex (W = D A)",
        description=(
            "Two-layer sparse compression (Le & Deng 2013): approximate the rig's weights W by D A, "
            "a dictionary D of V virtual bones (each a non-negative, affine blend of the rig's bones) "
            "and exactly two virtual bones per vertex, fitted so that the mesh deforms over the "
            "animation as closely as possible to the input rig. OUT is a standard UsdSkel asset whose "
            "joint weights are D A (any UsdSkel consumer plays it exactly), with D and A themselves as "
            "warpskin:twoLayer:* attributes on the mesh (see the README)."
        ),
        epilog=(
            "IN is any UsdSkel-skinned asset (a mesh bound to a Skeleton with a SkelAnimation). E_RMS "
            "is measured against IN's own deformation (1000 * RMS vertex error / rest bounding-box "
            "diagonal). Example: warpskin compress usd_samples/creature_dense.usdc -o "
            "creature_2layer.usda --virtual-bones 24"
        ),
    )
    add_skinned_io(c)
    c.add_argument("--virtual-bones", type=int, required=True, help="dictionary size V (at least 2)")
    c.add_argument(
        "--dictionary-influences",
        type=int,
        help="most bones per virtual bone (default: the input's most influences per vertex + 1)",
    )
    c.add_argument("--iterations", type=int, default=100, help="most rounds of (A, D) updates (default 100)")
    c.add_argument(
        "--tolerance",
        type=float,
        default=1e-5,
        help="stop when two rounds lower the squared error by less than twice this fraction (default 1e-5)",
    )
    c.add_argument(
        "--metric",
        choices=("deformation", "weights"),
        default="deformation",
        help="fit the deformation over the animation (default) or the weights themselves",
    )
    c.add_argument("--no-extrapolate", action="store_true", help="keep every coefficient in [0, 1] (A >= 0)")
    c.add_argument("--seed", type=int, default=0, help="seed of the initial dictionary (default 0)")
    add_common(c)
    c.set_defaults(func=run)


def run(args) -> int:
    start = time.perf_counter()
    if args.virtual_bones < 2:
        raise InputError(f"--virtual-bones must be at least 2, got {args.virtual_bones}")
    if args.dictionary_influences is not None and args.dictionary_influences < 1:
        raise InputError(f"--dictionary-influences must be at least 1, got {args.dictionary_influences}")
    if args.iterations < 1:
        raise InputError(f"--iterations must be at least 1, got {args.iterations}")
    if not args.tolerance >= 0.0:  # NaN fails too
        raise InputError(f"--tolerance must be 0 or more, got {args.tolerance}")
    out, report_path = check_outputs(args)

    from ..compression import check_compress, compress
    from ..device import init_warp
    from ..io.skinned import load_skinned
    from ..io.twolayer import write_two_layer

    init_warp(args.device)
    with native_stderr_quiet(not args.debug):
        rig = load_skinned(args.input, mesh=args.mesh)
    check_compress(rig, args.virtual_bones, args.dictionary_influences)
    progress = Progress(args.iterations, enabled=not (args.quiet or args.json), desc="compress")
    try:
        result = compress(
            rig,
            args.virtual_bones,
            iterations=args.iterations,
            tolerance=args.tolerance,
            device=args.device,
            seed=args.seed,
            metric=args.metric,
            dictionary_influences=args.dictionary_influences,
            extrapolate=not args.no_extrapolate,
            callback=progress.update,
        )
    finally:
        progress.close()
    write_two_layer(result, out)
    report = finish_report(result.report, args, out, report_path, start)
    keys = (
        "e_rms", "max_error", "vertices", "frames", "bones", "virtual_bones", "dictionary_influences",
        "card_two_layer", "card_weights", "max_influences", "iterations", "seconds", "device",
    )
    line = (
        f"E_RMS {report['e_rms']:.4f}, max error {report['max_error']:.3f}, "
        f"{report['bones']} bones -> {report['virtual_bones']} virtual bones x 2 per vertex, "
        f"card(D)+card(A) {report['card_two_layer']} vs card(W) {report['card_weights']}, "
        f"{report['iterations']} iterations, {report['seconds']:.2f} s on {report['device']} -> {out}"
    )
    emit(args, report, out, keys, line)
    return 0
