"""``warpskin batch``: ``decompose`` over many inputs into one folder, on Dask distributed."""

from __future__ import annotations

import json
import sys

from ..errors import InputError
from .common import PROG, add_common


def register(sub) -> None:
    b = sub.add_parser(
        "batch",
        help="decompose many inputs into one folder, on Dask (local cores, GPUs or a cluster)",
        description=(
            "Run 'warpskin decompose' on every input, as tasks of a Dask distributed cluster: by default "
            "N local worker processes of one thread each (one item per core at a time); --device cuda: one "
            "worker per GPU, each pinned to its card; --scheduler: an existing cluster. Per item, OUTDIR gets "
            "<name>.usda and <name>.json (the report), written atomically; batch_summary.csv and "
            "batch_summary.json (input, status, E_RMS, seconds, worker, error) are updated as items finish. "
            "Items already done with the same input content and options are skipped, so a rerun does only "
            "what is left; an input that fails is recorded and the batch goes on; an item whose worker dies "
            "is retried on another."
        ),
        epilog=(
            "INPUTS: folders (their USD files, and sub-folders of OBJ/PLY/OFF frames), globs, USD files, or "
            "manifests: a text file with one input per line, or .json / .csv with per-item options "
            "(input, name, bones, max_influences, iterations, tolerance, seed, skeleton, mesh, rest_frame, fps) "
            "that override the options given here. Exit status 0 when every item is done or skipped, 1 when "
            "one failed, 2 for bad arguments, 130 on Ctrl-C (finished items kept, no partial file). "
            "Example: warpskin batch shots/ -o rigs/ --bones 14 --local 8"
        ),
    )
    b.add_argument("inputs", nargs="+", metavar="INPUTS", help="folders, globs, USD files or manifests (.txt, .json, .csv)")
    b.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output folder (made if missing)")
    where = b.add_mutually_exclusive_group()
    where.add_argument(
        "--local",
        type=int,
        metavar="N",
        help="a local cluster of N worker processes, one thread each (default: one per core; "
        "with --device cuda one per GPU, more go round-robin over the cards)",
    )
    where.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="join an existing Dask cluster, e.g. tcp://farm:8786 (its workers need warpskin and the same paths)",
    )
    b.add_argument(
        "--gpus", metavar="LIST", help="with --device cuda: the cards to use, e.g. 0,1,3 (default: every visible GPU)"
    )
    g = b.add_argument_group("decompose options (for every item; a manifest's per-item values win)")
    g.add_argument("--bones", type=int, help="number of bones B (default 20; with --skeleton the count to start from)")
    g.add_argument("--skeleton", action="store_true", default=None, help="extract a joint hierarchy")
    g.add_argument("--fixed-lengths", action="store_true", default=None, help="with --skeleton: bones of constant length")
    g.add_argument("--max-influences", type=int, help="most bones per vertex K (default 4)")
    g.add_argument("--iterations", type=int, help="most solver rounds (default 100 for free bones, ended first by the "
                   "tolerance; 40 with --skeleton)")
    g.add_argument("--tolerance", type=float, help="relative decrease that stops the solver (default 1e-2 for free bones, "
                   "1e-3 with --skeleton)")
    g.add_argument("--seed", type=int, help="seed of the initial clustering (default 0)")
    g.add_argument("--mesh", help="prim path of the mesh in stages with several animated meshes")
    g.add_argument("--rest-frame", type=int, help="frame (0-based) to use as rest pose")
    g.add_argument("--fps", type=float, help="frame rate of OBJ/PLY/OFF sequences (default 24)")
    g.add_argument("--keep-rest", action="store_true", default=None, help="write the input's rest points exactly")
    b.add_argument("--format", choices=("usda", "usdc", "usd"), default="usda", help="output stage format (default usda)")
    b.add_argument("--force", action="store_true", help="redo items already done")
    b.add_argument("--threads", type=int, default=1, help="Warp CPU threads per item (default 1: one item per core)")
    b.add_argument(
        "--memory-limit",
        default="auto",
        metavar="BYTES",
        help="memory per local worker before Dask restarts it, e.g. 8GB, 0 for none (default: host memory / workers)",
    )
    add_common(b)
    for action in b._actions:
        if action.dest == "device":
            action.help = "cpu (default); cuda: local workers on every GPU, one per card; cuda:N: on card N"
    b.set_defaults(func=run)


def _gpu_list(text: str | None) -> list[int] | None:
    if text is None:
        return None
    try:
        gpus = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise InputError(f"--gpus takes card numbers like 0,1,3, got {text!r}") from None
    if not gpus or min(gpus) < 0:
        raise InputError(f"--gpus takes card numbers like 0,1,3, got {text!r}")
    return gpus


def run(args) -> int:
    from ..batching import DONE, FAILED, SKIPPED, batch
    from .common import Terminated

    memory = args.memory_limit
    if memory == "0":
        memory = 0
    try:
        result = batch(
            args.inputs,
            args.output,
            local=args.local,
            scheduler=args.scheduler,
            device=args.device,
            gpus=_gpu_list(args.gpus),
            bones=args.bones,
            max_influences=args.max_influences,
            iterations=args.iterations,
            tolerance=args.tolerance,
            seed=args.seed,
            skeleton=args.skeleton,
            fixed_lengths=args.fixed_lengths,
            mesh=args.mesh,
            rest_frame=args.rest_frame,
            fps=args.fps,
            keep_rest=args.keep_rest,
            output_format=f".{args.format}",
            force=args.force,
            threads=args.threads,
            memory_limit=memory,
            progress=not (args.quiet or args.json),
            quiet_logs=not args.debug,
        )
    except KeyboardInterrupt as exc:
        print(
            f"{PROG}: batch interrupted; finished items are kept, no partial file was left; "
            "rerun the same command to do the rest",
            file=sys.stderr,
        )
        return 143 if isinstance(exc, Terminated) else 130
    counts = result.counts
    for row in result.failed:
        print(f"{PROG}: failed: {row['name']}: {row['error']}", file=sys.stderr)
    if args.json:
        print(
            json.dumps(
                {
                    "items": len(result.rows),
                    "counts": counts,
                    "seconds": result.seconds,
                    "workers": result.workers,
                    "items_per_minute": result.items_per_minute,
                    "summary_csv": str(result.summary_csv),
                    "summary_json": str(result.summary_json),
                    "failed": [{"input": r["input"], "error": r["error"]} for r in result.failed],
                }
            )
        )
    elif not args.quiet:
        print(
            f"{PROG}: batch of {len(result.rows)} items: {counts[DONE]} done, {counts[SKIPPED]} skipped, "
            f"{counts[FAILED]} failed; {result.seconds:.1f} s on {result.workers} workers "
            f"({result.items_per_minute:.1f} items/min) -> {result.summary_csv}"
        )
    return 0 if result.ok else 1
