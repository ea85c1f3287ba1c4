"""``warpskin info``: what a stage holds (meshes, counts, time codes, skeletons, skinning)."""

from __future__ import annotations

import json


def register(sub) -> None:
    i = sub.add_parser(
        "info",
        help="what a stage holds: meshes, vertex and face counts, time codes, skeletons, influences",
        description=(
            "Summarise a USD stage (or an OBJ/PLY/OFF sequence): its up axis, units and time codes; every "
            "mesh with its vertex and face counts and time samples; every UsdSkel Skeleton with its joints, "
            "hierarchy and animation; the influences per vertex of skinned meshes; and the figures a "
            "warpskin result carries. Reads only: nothing is skinned or solved."
        ),
        epilog="Example: warpskin info usd_samples/creature.usdc   (or --json for scripts)",
    )
    i.add_argument(
        "file", metavar="FILE", help="a .usd/.usda/.usdc/.usdz stage, or a folder / glob of .obj/.ply/.off frames"
    )
    i.add_argument("--fps", type=float, default=24.0, metavar="F", help="frame rate of an OBJ/PLY/OFF sequence (default 24)")
    i.add_argument("--quiet", action="store_true", help="print nothing: only check that FILE can be read (exit status)")
    i.add_argument("--json", action="store_true", help="print the figures as one JSON object on stdout")
    i.add_argument("--debug", action="store_true", help="show tracebacks")
    i.set_defaults(func=run)


def run(args) -> int:
    from ..info import format_info, stage_info

    info = stage_info(args.file, fps=args.fps)
    if args.json:
        print(json.dumps(info))
    elif not args.quiet:
        print(format_info(info))
    return 0
