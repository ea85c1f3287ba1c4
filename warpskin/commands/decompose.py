"""``warpskin decompose``: animated mesh -> UsdSkel asset (SSDR; with ``--skeleton`` a joint hierarchy)."""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

from ..errors import InputError
from .common import add_common, check_outputs, finish_report, native_stderr_quiet, Progress, summary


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
    d.add_argument("input", help="animated mesh: .usd/.usda/.usdc/.usdz, or a folder / glob of .obj/.ply/.off frames")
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
    d.add_argument("--max-influences", type=int, default=4, help="most bones per vertex K (default 4)")
    d.add_argument("--iterations", type=int, default=None, help="most solver rounds (default 30; 40 with --skeleton)")
    d.add_argument(
        "--tolerance",
        type=float,
        default=1e-3,
        help="stop when a round lowers the squared error by less than this fraction (default 1e-3)",
    )
    d.add_argument("--seed", type=int, default=0, help="seed of the initial clustering (default 0)")
    d.add_argument("--mesh", help="prim path of the mesh when the stage has several animated meshes")
    d.add_argument("--rest-frame", type=int, help="use this frame (0-based) as rest pose instead of the mesh's default points")
    d.add_argument("--fps", type=float, default=24.0, help="frame rate of an OBJ/PLY/OFF sequence (default 24)")
    d.add_argument("--report", help="also write the figures of the run to this JSON file")
    add_common(d)
    d.set_defaults(func=run)


def run(args) -> int:
    report, out = decompose_file(args)
    summary(args, report, out)
    return 0


def decompose_file(args, *, exclusive: bool = True) -> tuple[dict, Path]:
    """What ``warpskin decompose`` does to one input, less the summary line: check the
    options and output paths, load, solve, write OUT (and ``--report``) atomically.

    ``warpskin batch`` runs it once per item (:func:`warpskin.batching.run_item`).

    Args:
        args: the parsed ``decompose`` options (an :class:`argparse.Namespace`).
        exclusive: the process runs nothing else meanwhile, so fd 2 may be
            silenced and the address space capped while loading (both are
            process-wide); ``False`` in a worker that runs several items at once.

    Returns:
        The report (the dict ``--report`` writes) and OUT.

    Raises:
        WarpskinError: bad options, paths or input; a failure during the run.
    """
    start = time.perf_counter()
    if args.iterations is None:
        args.iterations = 40 if args.skeleton else 30
    if args.bones is None and not args.skeleton:
        args.bones = 20
    if args.bones is not None and args.bones < 1:
        raise InputError(f"--bones must be at least 1, got {args.bones}")
    if args.max_influences < 1:
        raise InputError(f"--max-influences must be at least 1, got {args.max_influences}")
    if args.iterations < 1:
        raise InputError(f"--iterations must be at least 1, got {args.iterations}")
    if not args.tolerance >= 0.0:  # NaN fails too
        raise InputError(f"--tolerance must be 0 or more, got {args.tolerance}")
    if not 0.0 < args.fps < float("inf"):
        raise InputError(f"--fps must be a positive number, got {args.fps}")
    out, report_path = check_outputs(args)

    from ..device import init_warp
    from ..io import load_animation, write_usd
    from ..resources import address_space_limit
    from ..rig import default_start_bones, extract_skeleton
    from ..ssdr import check_problem, decompose

    init_warp(args.device)
    # Quiet: OpenUSD's own warnings about a damaged file. Capped: a damaged file that
    # claims huge arrays fails with an error instead of meeting the OOM killer.
    cap = address_space_limit() if exclusive else contextlib.nullcontext()
    with native_stderr_quiet(exclusive and not args.debug), cap:
        anim = load_animation(args.input, mesh=args.mesh, rest_frame=args.rest_frame, fps=args.fps)
    bones = args.bones if args.bones is not None else default_start_bones(anim.vertex_count)
    check_problem(anim, bones, args.max_influences)
    progress = Progress(args.iterations, enabled=not (args.quiet or args.json), desc="skeleton" if args.skeleton else "decompose")
    solve = extract_skeleton if args.skeleton else decompose
    try:
        result = solve(
            anim,
            bones,
            max_influences=args.max_influences,
            iterations=args.iterations,
            tolerance=args.tolerance,
            device=args.device,
            seed=args.seed,
            callback=progress.update,
        )
    finally:
        progress.close()
    write_usd(result, out)
    report = finish_report(result.report, args, out, report_path, start)
    return report, out
