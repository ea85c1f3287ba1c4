"""``warpskin warmup``: compile every kernel into Warp's cache ahead of the first solve."""

from __future__ import annotations

import argparse
import json
import textwrap

from ..errors import WarpskinError
from .common import PROG


def register(sub) -> None:
    w = sub.add_parser(
        "warmup",
        help="compile every kernel ahead of time (run once at install or image build time)",
        description=textwrap.fill(
            "warpskin ships its kernels prebuilt for x86-64 CPUs with AVX2/FMA and for CUDA sm_75 to sm_120, "
            "for the Warp version it was built with; anything else compiles on first use. This command runs "
            "every part of warpskin on a tiny synthetic rig so that Warp builds all of its kernels into its "
            "kernel cache (~/.cache/warp, or WARP_CACHE_PATH). A later process sharing that cache compiles "
            "nothing in its first solve: run it when a machine, container image or farm node is set up.",
            79,
        ),
        epilog=(
            "Example: warpskin warmup --device cpu cuda:0\n"
            "Maintainers: warpskin warmup --ship (after changing a kernel, or for a new Warp version)"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    w.add_argument("--device", nargs="+", default=["cpu"], help="devices to build for (default cpu)")
    w.add_argument(
        "--max-influences", nargs="+", type=int, default=[4], metavar="K", help="K values to build for (default 4)"
    )
    w.add_argument(
        "--ship",
        action="store_true",
        help="instead, build the binaries that ship inside the package (warpskin/kernels/shipped: the portable "
        "x86-64-v3 CPU target and CUDA cubins for sm_75 to sm_120, needing no GPU) for this Warp version",
    )
    w.add_argument("--quiet", action="store_true", help="print nothing")
    w.add_argument("--json", action="store_true", help="print the seconds per device as JSON")
    w.add_argument("--debug", action="store_true", help="show tracebacks and Warp's own messages")
    w.set_defaults(func=run)


def run(args) -> int:
    from ..warmup import ship, warmup

    if args.ship:
        try:
            archive = ship(progress=None if args.quiet else lambda name: print(f"{PROG}: building {name}", flush=True))
        except RuntimeError as e:
            raise WarpskinError(str(e)) from None
        if not args.quiet:
            print(f"{PROG}: kernels shipped in {archive}")
        return 0
    seconds = warmup(args.device, max_influences=args.max_influences)
    if args.json:
        print(json.dumps(seconds))
    elif not args.quiet:
        done = ", ".join(f"{device} {s:.1f} s" for device, s in seconds.items())
        print(f"{PROG}: kernels built into Warp's cache ({done})")
    return 0
