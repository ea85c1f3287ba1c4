"""``warpskin reduce``: a UsdSkel asset -> the same rig with at most K influences per vertex."""

from __future__ import annotations

from .common import add_common, add_skinned_io, emit


def register(sub) -> None:
    r = sub.add_parser(
        "reduce",
        help="UsdSkel asset -> the same rig with at most K influences per vertex (weights re-solved)",
        description=(
            "Weight reduction: keep the rig's skeleton and animation, and re-solve every vertex's "
            "skinning weights (non-negative, summing to one, at most K nonzeros) so that the mesh "
            "deforms over the animation as closely as possible to the input rig. Plain truncation "
            "(the K largest weights, renormalised) is the baseline, reported beside it."
        ),
        epilog=(
            "IN is any UsdSkel-skinned asset (a mesh bound to a Skeleton with a SkelAnimation), "
            "written by warpskin or another tool. E_RMS is measured against IN's own deformation "
            "(1000 * RMS vertex error / rest bounding-box diagonal). Example: warpskin reduce "
            "usd_samples/creature_dense.usdc -o creature_k4.usda --max-influences 4"
        ),
    )
    add_skinned_io(r)
    r.add_argument("--max-influences", type=int, required=True, help="most bones per vertex K")
    add_common(r)
    r.set_defaults(func=run)


def run(args) -> int:
    from ..pipeline import ReduceJob, reduce_file

    job = ReduceJob(
        input=args.input, output=args.output, max_influences=args.max_influences, report=args.report,
        mesh=args.mesh, device=args.device,
    )  # fmt: skip
    report = reduce_file(job, quiet=not args.debug)
    keys = (
        "e_rms", "max_error", "truncation_e_rms", "truncation_max_error", "vertices", "frames", "bones",
        "max_influences", "input_max_influences", "seconds", "device",
    )
    line = (
        f"E_RMS {report.e_rms:.4f} (truncation {report.truncation_e_rms:.4f}), "
        f"max error {report.max_error:.3f} (truncation {report.truncation_max_error:.3f}), "
        f"{report.bones} bones x {report.max_influences} influences "
        f"(from {report.input_max_influences}), {report.seconds:.2f} s on {report.device} -> {report.output}"
    )
    emit(args, report, keys, line)
    return 0
