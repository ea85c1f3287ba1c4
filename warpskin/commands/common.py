"""What every command shares: options, signals, progress, summaries."""

from __future__ import annotations

import argparse
import json
import re
import sys

PROG = "warpskin"


_PARAMETER = re.compile(r"`([a-z][a-z0-9_]*)`")


def flag_text(message: str) -> str:
    """A library message as the command line says it: the parameters it names in
    backquotes become flags (`` `max_influences` `` -> ``--max-influences``)."""
    return _PARAMETER.sub(lambda m: "--" + m.group(1).replace("_", "-"), message)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that ``finally`` blocks (temporary files) run."""


def add_common(p: argparse.ArgumentParser) -> None:
    """``--device``, ``--quiet``, ``--json``, ``--debug``."""
    p.add_argument("--device", default="cpu", help="Warp device: cpu (default) or cuda:0")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no summary line")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object on stdout")
    p.add_argument("--debug", action="store_true", help="show tracebacks and Warp's own messages")


def add_skinned_io(parser) -> None:
    """IN, -o OUT, --mesh and --report of the commands that take a UsdSkel-skinned asset."""
    parser.add_argument("input", help="a UsdSkel-skinned asset (.usd/.usda/.usdc/.usdz)")
    parser.add_argument("-o", "--output", required=True, help="output stage (.usd, .usda or .usdc); written atomically")
    parser.add_argument("--mesh", help="prim path of the skinned mesh when the stage has several")
    parser.add_argument("--report", help="also write the figures of the run to this JSON file")


def emit(args, report, keys: tuple[str, ...], line: str) -> None:
    """A command's result on stdout: the ``keys`` of the report (a
    :class:`~warpskin.report.Report`) as one JSON object with ``--json``, else
    ``line`` unless ``--quiet``."""
    if args.json:
        figures = report.to_dict()
        print(json.dumps({k: figures[k] for k in keys if k in figures} | {"output": report.output}))
    elif not args.quiet:
        print(f"{PROG}: {line}")


def summary(args, report) -> None:
    """The decompose run's one summary line (or one JSON object with ``--json``) on stdout."""
    keys = ("e_rms", "max_error", "vertices", "frames", "bones", "max_influences", "iterations", "stopped_by",
            "seconds", "device",
            "joints", "start_bones", "bone_length_change", "bone_model", "correctives", "corrective_floats",
            "e_rms_lbs")
    joints = getattr(report, "joints", None)
    rig = f"{joints} joints (from {report.start_bones} bones)" if joints is not None else f"{report.bones} bones"
    shapes = getattr(report, "correctives", None)
    corrected = f" with {shapes} correctives (skinning alone {report.e_rms_lbs:.4f})" if shapes else ""
    line = (
        f"E_RMS {report.e_rms:.4f}{corrected}, max error {report.max_error:.3f}, "
        f"{rig} x {report.max_influences} influences, {report.iterations} iterations{_stop(report)}, "
        f"{report.seconds:.2f} s on {report.device} -> {report.output}"
    )
    emit(args, report, keys, line)


def _stop(report) -> str:
    by = getattr(report, "stopped_by", None)
    return {"tolerance": " (converged)", "cap": " (the --iterations cap)"}.get(by, "")


class Progress:
    """A tqdm bar on stderr showing the iteration and the current E_RMS (terminals only:
    logs and pipes get the summary line alone); ``total`` None: a round counter (runs
    that stop at the tolerance)."""

    def __init__(self, total: int | None, enabled: bool, desc: str = "decompose"):
        self.bar = None
        if enabled:
            from tqdm import tqdm

            # No monitor thread (tqdm starts one with its first bar, shown or not): a second thread
            # stops the job forking its file helper (warpskin.helper), and the horse's command
            # without --quiet then imported OpenUSD and loaded after Warp instead of beside it.
            tqdm.monitor_interval = 0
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
