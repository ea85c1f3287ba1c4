"""``warpskin compress``: a UsdSkel asset -> two-layer skinning W = D A (virtual bones)."""

from __future__ import annotations

from .common import Progress, add_common, add_skinned_io, emit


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
    from ..pipeline import CompressJob, compress_file

    job = CompressJob(
        input=args.input, output=args.output, virtual_bones=args.virtual_bones, report=args.report, mesh=args.mesh,
        dictionary_influences=args.dictionary_influences, iterations=args.iterations, tolerance=args.tolerance,
        metric=args.metric, extrapolate=not args.no_extrapolate, seed=args.seed, device=args.device,
    )  # fmt: skip
    progress = Progress(max(job.iterations, 1), enabled=not (args.quiet or args.json), desc="compress")
    try:
        report = compress_file(job, callback=progress.update, quiet=not args.debug)
    finally:
        progress.close()
    keys = (
        "e_rms", "max_error", "vertices", "frames", "bones", "virtual_bones", "dictionary_influences",
        "card_two_layer", "card_weights", "max_influences", "iterations", "seconds", "device",
    )
    line = (
        f"E_RMS {report.e_rms:.4f}, max error {report.max_error:.3f}, "
        f"{report.bones} bones -> {report.virtual_bones} virtual bones x 2 per vertex, "
        f"card(D)+card(A) {report.card_two_layer} vs card(W) {report.card_weights}, "
        f"{report.iterations} iterations, {report.seconds:.2f} s on {report.device} -> {report.output}"
    )
    emit(args, report, keys, line)
    return 0
