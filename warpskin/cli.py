"""The ``warpskin`` command line.

``main(argv) -> int`` never raises for bad input: a :class:`WarpskinError`
becomes one line ``warpskin: error: <what> (<where>)`` on stderr and its exit
status (2 for usage and input errors, 1 for failures during the run);
``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import gc
import logging
import os

# Before numpy loads: its BLAS would start a thread per core for the few small dense
# products and QRs of a solve (the subspace sketch: 2048 x 58), which then spin against
# Warp's own CPU threads. On 2 busy cores a 2048 x 58 QR took 0.1-1.3 s so, 6 ms on one
# thread: about 2 s of the horse's 4 s command. The heavy loops are Warp kernels anyway.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import traceback  # noqa: E402
from importlib import import_module  # noqa: E402

from . import __version__  # noqa: E402
from .commands.common import PROG, Terminated, flag_text  # noqa: E402
from .errors import WarpskinError  # noqa: E402

#: Subcommands, each a module of ``warpskin.commands`` with ``register(subparsers)``.
COMMANDS = ("decompose", "evaluate", "info", "reduce", "compress", "batch", "warmup")


class _Parser(argparse.ArgumentParser):
    """argparse, but usage errors are one line and exit status 2."""

    def error(self, message: str):  # noqa: D401 - argparse API
        self.exit(2, f"{PROG}: error: {message} (see '{self.prog} --help')\n")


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

    for name in COMMANDS:
        import_module(f"warpskin.commands.{name}").register(sub)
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
    previous = _catch_sigterm()
    try:
        return args.func(args)
    except WarpskinError as exc:
        if args.debug:
            traceback.print_exc()
        # One line whatever the message holds (a path or a library message with newlines).
        print(f"{PROG}: error: {' '.join(flag_text(str(exc)).splitlines())}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt as exc:
        # Ctrl-C, or SIGTERM (a batch system's kill): temporary files are gone by now.
        print(f"{PROG}: interrupted; no output written", file=sys.stderr)
        return 143 if isinstance(exc, Terminated) else 130
    except MemoryError:
        print(f"{PROG}: error: out of memory", file=sys.stderr)
        return 1
    except Exception as exc:  # noqa: BLE001 - the contract is one line, never a traceback
        if args.debug:
            traceback.print_exc()
        message = " ".join(str(exc).splitlines())
        print(f"{PROG}: error: internal error: {type(exc).__name__}: {message} (rerun with --debug)", file=sys.stderr)
        return 1
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _raise_terminated(signum, frame):
    raise Terminated()


def _catch_sigterm():
    """Turn SIGTERM into :class:`Terminated` for the run; returns the handler to restore (None: not set)."""
    if threading.current_thread() is not threading.main_thread():
        return None  # signal handlers can only be set from the main thread
    try:
        return signal.signal(signal.SIGTERM, _raise_terminated)
    except (ValueError, OSError):
        return None


#: The cyclic collector's thresholds for a command's process (Python's default: 700, 10, 10).
GC_THRESHOLDS = (20000, 10, 10)


def entry() -> None:
    """Console-script entry point: runs :func:`main`, then leaves without the interpreter's teardown."""
    # Importing Warp and OpenUSD leaves ~150k objects, which every full collection walks again;
    # at Python's default threshold a horse or samba command ran 20 middle and 2 full collections,
    # 0.12-0.14 s of its 1.2-1.6 s, while refcounting freed nearly everything (they found a few
    # hundred objects). Collections every 20000 allocations instead: none of those two kinds in
    # either command, and cyclic garbage still goes (benchmarks/results/cpu_oneoffs_s26/).
    gc.set_threshold(*GC_THRESHOLDS)
    code = main()
    # Freeing every module of Warp and OpenUSD at exit takes ~0.4 s of a run on a small
    # machine, after the work is done. Every output is written and closed by now, so only the
    # standard streams and logging are flushed before leaving at once.
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe (`| head`): nothing more to say there
            code = code or 1
    os._exit(code)


if __name__ == "__main__":
    entry()
