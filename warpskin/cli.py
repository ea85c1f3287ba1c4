"""The ``warpskin`` command line.

``main(argv) -> int`` never raises for bad input: a :class:`WarpskinError`
becomes one line ``warpskin: error: <what> (<where>)`` on stderr and its exit
status (2 for usage and input errors, 1 for failures during the run);
``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import traceback
from pathlib import Path

from . import __version__
from .errors import InputError, WarpskinError

PROG = "warpskin"


class _Parser(argparse.ArgumentParser):
    """argparse, but usage errors are one line and exit status 2."""

    def error(self, message: str):  # noqa: D401 - argparse API
        self.exit(2, f"{PROG}: error: {message} (see '{self.prog} --help')\n")


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--device", default="cpu", help="Warp device: cpu (default) or cuda:0")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no summary line")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object on stdout")
    p.add_argument("--debug", action="store_true", help="show tracebacks and Warp's own messages")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog=PROG,
        description=(
            "Turn an animated mesh (a USD stage with time-sampled points, or an OBJ/PLY/OFF "
            "sequence) into a UsdSkel rig: bones, sparse skinning weights and per-frame bone "
            "motion that reproduce the animation (SSDR, Le & Deng 2012), on NVIDIA Warp."
        ),
        epilog="Run 'warpskin COMMAND --help' for the options of a command.",
    )
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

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
    d.add_argument("--bones", type=int, default=20, help="number of bones B (default 20)")
    d.add_argument("--max-influences", type=int, default=4, help="most bones per vertex K (default 4)")
    d.add_argument("--iterations", type=int, default=30, help="most solver rounds (default 30)")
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
    _add_common(d)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    if args.debug:
        os.environ["WARPSKIN_DEBUG"] = "1"
    try:
        return _COMMANDS[args.command](args)
    except WarpskinError as exc:
        if args.debug:
            traceback.print_exc()
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; no output written", file=sys.stderr)
        return 130
    except MemoryError:
        print(f"{PROG}: error: out of memory", file=sys.stderr)
        return 1
    except Exception as exc:  # noqa: BLE001 - the contract is one line, never a traceback
        if args.debug:
            traceback.print_exc()
        print(f"{PROG}: error: internal error: {type(exc).__name__}: {exc} (rerun with --debug)", file=sys.stderr)
        return 1


def entry() -> None:
    """Console-script entry point."""
    sys.exit(main())


def _check_outputs(args) -> tuple[Path, Path | None]:
    from .io.atomic import check_output_path

    out = check_output_path(args.output, inputs=(args.input,))
    report = None
    if args.report:
        report = check_output_path(args.report, inputs=(args.input, args.output), extensions=(".json",))
    return out, report


def _cmd_decompose(args) -> int:
    start = time.perf_counter()
    if args.bones < 1:
        raise InputError(f"--bones must be at least 1, got {args.bones}")
    if args.max_influences < 1:
        raise InputError(f"--max-influences must be at least 1, got {args.max_influences}")
    if args.iterations < 1:
        raise InputError(f"--iterations must be at least 1, got {args.iterations}")
    out, report_path = _check_outputs(args)

    from .device import init_warp
    from .io import load_animation, write_usd
    from .ssdr import check_problem, decompose

    init_warp(args.device)
    anim = load_animation(args.input, mesh=args.mesh, rest_frame=args.rest_frame, fps=args.fps)
    check_problem(anim, args.bones, args.max_influences)
    progress = _Progress(args.iterations, enabled=not (args.quiet or args.json))
    try:
        result = decompose(
            anim,
            bones=args.bones,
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
    report = dict(result.report)
    report["input"] = str(args.input)
    report["output"] = str(out)
    report["seconds"] = time.perf_counter() - start
    if report_path is not None:
        _write_json(report, report_path)
    _summary(args, report, out)
    return 0


def _write_json(data: dict, path: Path) -> None:
    from .io.atomic import atomic_output

    with atomic_output(path) as tmp:
        Path(tmp).write_text(json.dumps(data, indent=2) + "\n")


def _summary(args, report: dict, out: Path) -> None:
    if args.json:
        keys = ("e_rms", "max_error", "vertices", "frames", "bones", "max_influences", "iterations", "seconds", "device")
        print(json.dumps({k: report[k] for k in keys} | {"output": str(out)}))
    elif not args.quiet:
        print(
            f"{PROG}: E_RMS {report['e_rms']:.4f}, max error {report['max_error']:.3f}, "
            f"{report['bones']} bones x {report['max_influences']} influences, {report['iterations']} iterations, "
            f"{report['seconds']:.2f} s on {report['device']} -> {out}"
        )


class _Progress:
    """A tqdm bar on stderr showing the iteration and the current E_RMS (terminals only:
    logs and pipes get the summary line alone)."""

    def __init__(self, total: int, enabled: bool):
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(
                total=total, desc="decompose", unit="it", file=sys.stderr, leave=False, dynamic_ncols=True, disable=None
            )

    def update(self, iteration: int, e_rms: float) -> None:
        if self.bar is not None:
            self.bar.update(iteration - self.bar.n)
            self.bar.set_postfix_str(f"E_RMS {e_rms:.4f}", refresh=False)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


_COMMANDS = {"decompose": _cmd_decompose}


if __name__ == "__main__":
    entry()
