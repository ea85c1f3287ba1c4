"""``warpskin decompose``: animated mesh -> UsdSkel asset (SSDR; with ``--skeleton`` a joint hierarchy)."""

from __future__ import annotations

from .common import Progress, add_common, summary


def register(sub) -> None:
    d = sub.add_parser(
        "decompose",
        help="animated mesh -> UsdSkel asset (bones, weights, bone animation)",
        description=(
            "Fit linear blend skinning to an animated mesh: B rigid bones moving per frame and "
            "at most K weights per vertex (non-negative, summing to one), then write a UsdSkel "
            "stage (SkelRoot, Skeleton, SkelAnimation, skinned mesh) that plays in any USD viewer."
        ),
        epilog=(
            "Quality is E_RMS = 1000 * RMS vertex error / rest bounding-box diagonal (the SSDR "
            "paper's measure). Example: warpskin decompose usd_samples/creature.usdc -o creature_skin.usda "
            "--bones 14 --report report.json"
        ),
    )
    d.add_argument(
        "input",
        nargs="+",
        metavar="IN",
        help="animated mesh: .usd/.usda/.usdc/.usdz, or a folder / glob of .obj/.ply/.off frames; several: the "
        "takes of one character, fitted with one rig and written as a 'clip' variant per take (named after its file)",
    )
    d.add_argument("-o", "--output", required=True, help="output stage (.usd, .usda or .usdc); written atomically")
    d.add_argument(
        "--bones",
        type=int,
        default=None,
        help="number of bones B (default 20); with --skeleton the count to start from, an upper "
        "bound (default: chosen from the mesh size; redundant bones are pruned)",
    )
    d.add_argument(
        "--skeleton",
        action="store_true",
        help="extract a real joint hierarchy (Le & Deng 2014): joints with parents, rest positions, "
        "per-frame local rotations and translations, smooth weights; the joint count is found",
    )
    d.add_argument(
        "--fixed-lengths",
        action="store_true",
        help="with --skeleton: bones of constant length; every joint below the root only rotates "
        "(its local translation is the rest offset at every frame)",
    )
    rig = d.add_argument_group("existing rigs (UsdSkel RIG: a Skeleton with a SkelAnimation, flat or hierarchical)")
    rig.add_argument(
        "--skeleton-from",
        metavar="RIG",
        help="keep RIG's joints, hierarchy, bind/rest transforms and animation exactly (its animation must "
        "cover the input's time codes); solve only the weights",
    )
    rig.add_argument(
        "--weights-from",
        metavar="RIG",
        help="keep RIG's skinned mesh and weights exactly (same vertex count and order as the input); solve "
        "the joints' motion for every frame (joint-local in RIG's hierarchy)",
    )
    rig.add_argument(
        "--add-bones",
        type=int,
        default=0,
        metavar="N",
        help="with --skeleton-from: add N free helper bones (joints helper_00... under the RIG joint each "
        "moves with most), solved with all the weights",
    )
    rig.add_argument(
        "--lock-joints",
        nargs="+",
        default=(),
        metavar="PATTERN",
        help="with --skeleton-from: keep only the RIG joints whose name or path matches a pattern "
        "(fnmatch: 'spine*', '*/hand_?') fixed; solve the others",
    )
    beyond = d.add_argument_group("beyond rigid bones (still plain UsdSkel)")
    beyond.add_argument(
        "--correctives",
        type=int,
        default=0,
        metavar="R",
        help="after the fit, add R corrective blend shapes (rest-space PCA of the residual, EigenSkin style), "
        "written as UsdSkel BlendShapes with per-time-code weights in the SkelAnimation",
    )
    beyond.add_argument(
        "--scaled-bones",
        action="store_true",
        help="free bones that also scale along their own axes each frame (SkelAnimation scales; "
        "9 numbers per bone and frame instead of 6)",
    )
    beyond.add_argument(
        "--affine-bones",
        action="store_true",
        help="refused: UsdSkel cannot hold general affine (flex) bones; the Python API fits them",
    )
    d.add_argument("--max-influences", type=int, default=4, help="most bones per vertex K (default 4)")
    d.add_argument("--iterations", type=int, default=None, help="most solver rounds (default 100 for free bones, which the tolerance ends first, "
                   "usually after 20-45; 40 with --skeleton, 30 with --skeleton-from/--weights-from)")
    d.add_argument(
        "--tolerance",
        type=float,
        default=None,
        help="stop when a round lowers the squared error by less than this fraction (default 1e-2 for free "
        "bones, 1e-3 with --skeleton or a given rig; smaller runs longer for a few percent lower error)",
    )
    d.add_argument("--seed", type=int, default=0, help="seed of the initial clustering (default 0)")
    d.add_argument(
        "--init-seeds",
        type=int,
        default=1,
        metavar="N",
        help="clustering runs to start from the best of (far-pair and rest-pose splits, then the next seed; "
        "each costs one clustering; default 1)",
    )
    d.add_argument(
        "--mesh",
        nargs="+",
        action="extend",
        metavar="PRIM",
        help="prim path(s) of the meshes to skin, one shared skeleton (default: every animated mesh of the stage)",
    )
    d.add_argument(
        "--layer",
        action="store_true",
        help="write OUT as a small layer over IN (IN sublayered by a relative path; IN is never written) "
        "instead of the whole asset",
    )
    d.add_argument(
        "--rigid-skeletons",
        action="store_true",
        help="bind each rigidly moving mesh (static points under an animated parent) to its own one-joint "
        "Skeleton under its parent, not to a joint of the shared one: the layout Blender's USD importer plays right",
    )
    d.add_argument("--rest-frame", type=int, help="use this frame (0-based) as rest pose instead of the mesh's default points")
    d.add_argument(
        "--keep-rest",
        action="store_true",
        help="write the input's rest points exactly; by default free bones also fit them (each moves about "
        "0.1%% of the mesh's diagonal, the report's rest_shift), which lowers the error by 10-30%%",
    )
    d.add_argument("--fps", type=float, default=24.0, help="frame rate of an OBJ/PLY/OFF sequence (default 24)")
    d.add_argument("--report", help="also write the figures of the run to this JSON file")
    add_common(d)
    d.set_defaults(func=run)


def run(args) -> int:
    from ..pipeline import DecomposeJob, decompose_file

    job = DecomposeJob(
        input=args.input[0] if len(args.input) == 1 else tuple(args.input), output=args.output, report=args.report, bones=args.bones, skeleton=args.skeleton,
        fixed_lengths=args.fixed_lengths,
        max_influences=args.max_influences, iterations=args.iterations, tolerance=args.tolerance, seed=args.seed,
        init_seeds=args.init_seeds, mesh=args.mesh, rest_frame=args.rest_frame, fps=args.fps, device=args.device, layer=args.layer,
        skeleton_from=args.skeleton_from, weights_from=args.weights_from, add_bones=args.add_bones,
        lock_joints=tuple(args.lock_joints or ()), correctives=args.correctives, scaled_bones=args.scaled_bones,
        affine_bones=args.affine_bones, rigid_skeletons=args.rigid_skeletons, keep_rest=args.keep_rest,
    ).resolved()  # fmt: skip
    given = job.skeleton_from or job.weights_from
    # Free bones stop at the tolerance, usually long before the cap: a bar out of the cap would
    # promise rounds (and an ETA) that never come, so it counts rounds and shows E_RMS only.
    total = job.iterations if (job.skeleton or given) else None
    progress = Progress(total, enabled=not (args.quiet or args.json),
                        desc="skeleton" if job.skeleton else "rig" if given else "decompose")  # fmt: skip
    try:
        report = decompose_file(job, callback=progress.update, quiet=not args.debug)
    finally:
        progress.close()
    summary(args, report)
    return 0
