"""``warpskin evaluate``: how well a UsdSkel asset reproduces an animation (no Warp needed)."""

from __future__ import annotations

import argparse
import json
import time

from ..errors import InputError
from ..pipeline import write_json
from .common import PROG


def _size(text: str) -> tuple[int, int]:
    from ..render import parse_size

    try:
        return parse_size(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def register(sub) -> None:
    e = sub.add_parser(
        "evaluate",
        help="error of a UsdSkel asset against an animation: E_RMS, max error, worst frames, pictures",
        description=(
            "Re-skin RESULT (any UsdSkel-skinned asset, warpskin's or another tool's) with OpenUSD's own "
            "skinning (UsdSkel.BakeSkinning) at ANIMATION's time codes and measure how far its points are "
            "from ANIMATION's: E_RMS, the largest vertex error and the worst frames; optionally a per-frame "
            "curve and a picture of the per-vertex error beside the dominant bones. Needs no GPU and no Warp."
        ),
        epilog=(
            "E_RMS = 1000 * RMS vertex error / ANIMATION's rest bounding-box diagonal (the SSDR paper's "
            "measure, as decompose reports it); max error is the largest vertex distance on the same scale. "
            "Example: warpskin evaluate usd_samples/creature.usdc creature_rig.usda --plot curve.png "
            "--render view.png"
        ),
    )
    e.add_argument(
        "animation",
        metavar="ANIMATION",
        help="the reference: a USD stage with time-sampled points, or a folder / glob of .obj/.ply/.off frames",
    )
    e.add_argument("result", metavar="RESULT", help="a UsdSkel-skinned asset (.usd/.usda/.usdc/.usdz) to judge")
    e.add_argument("--plot", metavar="CURVE.png", help="write the per-frame E_RMS curve to this PNG")
    e.add_argument(
        "--render",
        metavar="VIEW.png",
        help="write the rest mesh as a per-vertex error heat map beside the same mesh coloured by dominant bone "
        "(joints and bones drawn when RESULT's skeleton has a hierarchy)",
    )
    e.add_argument(
        "--size", type=_size, default=(1600, 800), metavar="WxH", help="pixel size of the PNGs (default 1600x800)"
    )
    e.add_argument(
        "--vmax", type=float, metavar="V", help="top of the heat map's colour scale (default: the 99th percentile of vertex errors)"
    )
    e.add_argument("--worst", type=int, default=5, metavar="N", help="how many worst frames to list (default 5)")
    e.add_argument("--mesh", metavar="PRIM", help="prim path of ANIMATION's mesh when its stage has several animated meshes")
    e.add_argument("--result-mesh", metavar="PRIM", help="prim path of RESULT's skinned mesh when it has several")
    e.add_argument(
        "--rest-frame", type=int, metavar="N", help="ANIMATION's frame (0-based) used as rest pose: give the one decompose used"
    )
    e.add_argument("--fps", type=float, default=24.0, metavar="F", help="frame rate of an OBJ/PLY/OFF sequence (default 24)")
    e.add_argument("--report", metavar="R.json", help="also write the figures (per-frame curve included) to this JSON file")
    e.add_argument("--quiet", action="store_true", help="no summary on stdout")
    e.add_argument("--json", action="store_true", help="print the figures as one JSON object on stdout")
    e.add_argument("--debug", action="store_true", help="show tracebacks")
    e.set_defaults(func=run)


def _outputs(args) -> dict:
    """Check every output path before any work; refuse two outputs on one file."""
    from ..io.atomic import check_output_path

    inputs = (args.animation, args.result)
    outputs = {}
    for key, extensions in (("plot", (".png",)), ("render", (".png",)), ("report", (".json",))):
        value = getattr(args, key)
        if value:
            taken = inputs + tuple(str(p) for p in outputs.values())
            outputs[key] = check_output_path(value, inputs=taken, extensions=extensions)
    return outputs


def run(args) -> int:
    start = time.perf_counter()
    if args.worst < 0:
        raise InputError(f"--worst must be at least 0, got {args.worst}")
    if args.vmax is not None and not args.vmax > 0:
        raise InputError(f"--vmax must be positive, got {args.vmax}")
    outputs = _outputs(args)

    from ..evaluate import evaluate

    ev = evaluate(
        args.animation,
        args.result,
        mesh=args.mesh,
        result_mesh=args.result_mesh,
        rest_frame=args.rest_frame,
        fps=args.fps,
    )
    if "plot" in outputs:
        ev.plot(outputs["plot"], size=args.size)
    if "render" in outputs:
        ev.render(outputs["render"], size=args.size, vmax=args.vmax)
    data = ev.summary(args.worst)
    data |= {key: str(path) for key, path in outputs.items() if key != "report"}
    data["seconds"] = time.perf_counter() - start
    if "report" in outputs:
        write_json(data, outputs["report"])
    if args.json:
        print(json.dumps(data))
    elif not args.quiet:
        print(
            f"{PROG}: E_RMS {ev.e_rms:.4f}, max error {ev.max_error:.3f} (vertex {ev.max_error_vertex}, "
            f"time code {ev.max_error_time_code:g}); {ev.vertex_count} vertices x {ev.frame_count} frames; "
            f"{args.result} against {args.animation}"
        )
        if args.worst:
            worst = ", ".join(f"{t:g}: {e:.4f}" for t, e in ev.worst_frames(args.worst))
            print(f"{PROG}: worst frames (time code: E_RMS): {worst}")
        for path in outputs.values():
            print(f"{PROG}: wrote {path}")
    return 0
