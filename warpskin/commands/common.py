"""What every command shares: options, output checks, progress, summaries."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from ..stderr import silenced_stderr

PROG = "warpskin"


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that ``finally`` blocks (temporary files) run."""


def add_common(p: argparse.ArgumentParser) -> None:
    """``--device``, ``--quiet``, ``--json``, ``--debug``."""
    p.add_argument("--device", default="cpu", help="Warp device: cpu (default) or cuda:0")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no summary line")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object on stdout")
    p.add_argument("--debug", action="store_true", help="show tracebacks and Warp's own messages")


def check_outputs(args) -> tuple[Path, Path | None]:
    """Refuse bad ``-o`` / ``--report`` paths before any work (OUT must not be IN)."""
    from ..io.atomic import check_output_path

    out = check_output_path(args.output, inputs=(args.input,))
    report = None
    if args.report:
        report = check_output_path(args.report, inputs=(args.input, args.output), extensions=(".json",))
    return out, report


#: The commands' name for :func:`warpskin.stderr.silenced_stderr`.
native_stderr_quiet = silenced_stderr


def add_skinned_io(parser) -> None:
    """IN, -o OUT, --mesh and --report of the commands that take a UsdSkel-skinned asset."""
    parser.add_argument("input", help="a UsdSkel-skinned asset (.usd/.usda/.usdc/.usdz)")
    parser.add_argument("-o", "--output", required=True, help="output stage (.usd, .usda or .usdc); written atomically")
    parser.add_argument("--mesh", help="prim path of the skinned mesh when the stage has several")
    parser.add_argument("--report", help="also write the figures of the run to this JSON file")


def finish_report(figures: dict, args, out: Path, report_path: Path | None, start: float) -> dict:
    """The run's report: the solver's figures plus input, output and the command's seconds
    since ``start`` (perf_counter); written to ``--report`` (atomically) when asked.
    The solver's own seconds, where it gave them, stay as ``solve_seconds``."""
    report = dict(figures)
    if "seconds" in figures:
        report["solve_seconds"] = figures["seconds"]
    report["input"] = str(args.input)
    report["output"] = str(out)
    report["seconds"] = time.perf_counter() - start
    if report_path is not None:
        write_json(report, report_path)
    return report


def write_json(data: dict, path: Path) -> None:
    """Write ``data`` as JSON, atomically."""
    from ..io.atomic import atomic_output

    with atomic_output(path) as tmp:
        Path(tmp).write_text(json.dumps(data, indent=2) + "\n")


def emit(args, report: dict, out: Path, keys: tuple[str, ...], line: str) -> None:
    """A command's result on stdout: the ``keys`` of ``report`` as one JSON object
    with ``--json``, else ``line`` unless ``--quiet``."""
    if args.json:
        print(json.dumps({k: report[k] for k in keys if k in report} | {"output": str(out)}))
    elif not args.quiet:
        print(f"{PROG}: {line}")


def summary(args, report: dict, out: Path) -> None:
    """The decompose run's one summary line (or one JSON object with ``--json``) on stdout."""
    keys = ("e_rms", "max_error", "vertices", "frames", "bones", "max_influences", "iterations", "seconds", "device",
            "joints", "start_bones", "bone_length_change")
    rig = (
        f"{report['joints']} joints (from {report['start_bones']} bones)"
        if "joints" in report
        else f"{report['bones']} bones"
    )
    line = (
        f"E_RMS {report['e_rms']:.4f}, max error {report['max_error']:.3f}, "
        f"{rig} x {report['max_influences']} influences, {report['iterations']} iterations, "
        f"{report['seconds']:.2f} s on {report['device']} -> {out}"
    )
    emit(args, report, out, keys, line)


class Progress:
    """A tqdm bar on stderr showing the iteration and the current E_RMS (terminals only:
    logs and pipes get the summary line alone)."""

    def __init__(self, total: int, enabled: bool, desc: str = "decompose"):
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(
                total=total, desc=desc, unit="it", file=sys.stderr, leave=False, dynamic_ncols=True, disable=None
            )

    def update(self, iteration: int, e_rms: float) -> None:
        if self.bar is not None:
            self.bar.update(iteration - self.bar.n)
            self.bar.set_postfix_str(f"E_RMS {e_rms:.4f}", refresh=False)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
