"""``warpskin warmup``: compile every kernel into Warp's cache ahead of the first solve."""

from __future__ import annotations

import json

from .common import PROG


def register(sub) -> None:
    w = sub.add_parser(
        "warmup",
        help="compile every kernel ahead of time (run once at install or image build time)",
        description=(
            "Run every part of warpskin on a tiny synthetic rig so that Warp builds all of its kernels into its "
            "kernel cache (~/.cache/warp, or WARP_CACHE_PATH). A later process sharing that cache compiles "
            "nothing in its first solve: run it when a machine, container image or farm node is set up."
        ),
        epilog="Example: warpskin warmup --device cpu cuda:0",
    )
    w.add_argument("--device", nargs="+", default=["cpu"], help="devices to build for (default cpu)")
    w.add_argument(
        "--max-influences", nargs="+", type=int, default=[4], metavar="K", help="K values to build for (default 4)"
    )
    w.add_argument("--quiet", action="store_true", help="print nothing")
    w.add_argument("--json", action="store_true", help="print the seconds per device as JSON")
    w.add_argument("--debug", action="store_true", help="show tracebacks and Warp's own messages")
    w.set_defaults(func=run)


def run(args) -> int:
    from ..warmup import warmup

    seconds = warmup(args.device, max_influences=args.max_influences)
    if args.json:
        print(json.dumps(seconds))
    elif not args.quiet:
        done = ", ".join(f"{device} {s:.1f} s" for device, s in seconds.items())
        print(f"{PROG}: kernels built into Warp's cache ({done})")
    return 0
