"""The batch itself: :func:`batch` (the client's loop) and :func:`run_item` (the Dask task).

:func:`batch` checks its arguments, collects the items, prepares OUTDIR,
submits one :func:`run_item` task per item to the cluster
(:func:`~warpskin.batching.cluster.connect`) and records each finished one in
the summary (:class:`~warpskin.batching.summary.Summary`) as it comes back.
:func:`run_item` runs in a worker: it fingerprints the item, skips it when
OUTDIR already holds its result, else runs
:func:`warpskin.pipeline.decompose_file` and writes the report with the
fingerprint, last.
"""

from __future__ import annotations

import contextlib
import glob
import importlib.util
import os
import re
import socket
import time
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path

from ..errors import InputError, OutputError, WarpskinError
from ..pipeline import DecomposeJob, decompose_file, write_json
from .cluster import connect
from .fingerprint import file_sha256, finished_report, fingerprint
from .inputs import BatchItem, collect_inputs, parse_options
from .summary import (
    DONE, FAILED, INTERRUPTED, PENDING, SKIPPED, SUMMARY_STEM, BatchResult, Summary, one_line, row,
)  # fmt: skip

#: Output stage formats.
OUTPUT_FORMATS: tuple[str, ...] = (".usda", ".usdc", ".usd")


# ------------------------------------------------------------------ the batch


def batch(
    inputs,
    outdir: str | os.PathLike,
    *,
    local: int | None = None,
    scheduler: str | None = None,
    client=None,
    device: str = "cpu",
    gpus: Sequence[int] | None = None,
    bones: int | None = None,
    max_influences: int | None = None,
    iterations: int | None = None,
    tolerance: float | None = None,
    seed: int | None = None,
    skeleton: bool | None = None,
    fixed_lengths: bool | None = None,
    mesh: str | None = None,
    rest_frame: int | None = None,
    fps: float | None = None,
    keep_rest: bool | None = None,
    output_format: str = ".usda",
    force: bool = False,
    threads: int = 1,
    retries: int = 2,
    memory_limit="auto",
    progress: bool = False,
    quiet_logs: bool = True,
    callback: Callable[[dict], None] | None = None,
) -> BatchResult:
    """Decompose every input into ``outdir`` on a Dask cluster (``warpskin batch``).

    Args:
        inputs: folders, globs, USD files, manifests or :class:`BatchItem` (see
            :func:`collect_inputs` and :func:`read_manifest`).
        outdir: the output folder (made if missing): per item ``<name>.usda``
            and ``<name>.json``, and ``batch_summary.csv`` / ``.json``.
        local: workers of the local cluster (default: one per usable core; with
            ``device="cuda"`` one per GPU).
        scheduler: address of an existing Dask scheduler (``tcp://host:8786``)
            to run on instead; its workers must see the same paths.
        client: an existing ``distributed.Client`` to run on (not closed here).
        device: ``"cpu"``, or ``"cuda"`` / ``"cuda:N"``: locally one worker per
            GPU (or the one card), each pinned to its card.
        gpus: with ``device="cuda"``: which cards (``[0, 2]``), default all.
        bones, max_influences, iterations, tolerance, seed, skeleton, fixed_lengths, mesh,
            rest_frame, fps, keep_rest: ``warpskin decompose``'s options for every item
            (``None``: those of :class:`~warpskin.pipeline.DecomposeJob`); an
            item's manifest entry overrides them.
        output_format: ``".usda"`` (default), ``".usdc"`` or ``".usd"``.
        force: redo items already done.
        threads: Warp CPU threads per item (``WARPSKIN_THREADS``); 1 suits one
            single-thread worker per core.
        retries: Dask retries of a task that raised something other than a
            :class:`WarpskinError` (which fails the item at once).
        memory_limit: per local worker, as Dask takes it (``"4GB"``, ``0`` for
            none); ``"auto"``: host memory / workers.
        progress: a progress bar over items on stderr (terminals only).
        quiet_logs: hide Dask's own warnings (worker restarts) from a local cluster.
        callback: called with each finished item's row (in the calling thread).

    Returns:
        A :class:`BatchResult`; items that failed are rows with status
        ``"failed"`` and their error, not exceptions.

    Raises:
        InputError: bad inputs, manifest or options; ``distributed`` missing;
            no scheduler at ``scheduler``.
        OutputError: OUTDIR cannot be made or written.
        KeyboardInterrupt: Ctrl-C, after the summary is written and temporary
            files are gone.
    """
    started = time.perf_counter()
    if client is not None and (scheduler or local is not None):
        raise ValueError("give client, scheduler or local, not several")
    if scheduler and local is not None:
        raise InputError("`local` and `scheduler` exclude each other")
    if local is not None and local < 1:
        raise InputError(f"`local` must be at least 1, got {local}")
    if threads < 1:
        raise InputError(f"`threads` must be at least 1, got {threads}")
    device = str(device)
    if not re.fullmatch(r"cpu|cuda(:\d+)?", device):
        raise InputError(f"unknown device {device!r}: use cpu, cuda or cuda:N")
    if gpus is not None and not device.startswith("cuda"):
        raise InputError("`gpus` needs `device` cuda")
    fmt = output_format if output_format.startswith(".") else f".{output_format}"
    if fmt.lower() not in OUTPUT_FORMATS:
        raise InputError(f"unsupported output format {output_format!r} (use {', '.join(OUTPUT_FORMATS)})")
    if importlib.util.find_spec("distributed") is None:
        raise InputError("warpskin batch needs Dask distributed: pip install 'warpskin[batch]'")

    common = parse_options(
        {
            "bones": bones, "max_influences": max_influences, "iterations": iterations, "tolerance": tolerance,
            "seed": seed, "skeleton": skeleton, "fixed_lengths": fixed_lengths, "mesh": mesh, "rest_frame": rest_frame, "fps": fps,
            "keep_rest": keep_rest,
        }  # fmt: skip
    )
    items = collect_inputs(inputs)
    out = _prepare_outdir(Path(outdir), items, fmt)
    _sweep_temporaries(out, items, fmt)

    rows = [row(item.input, item.name, out / f"{item.name}{fmt}") for item in items]
    meta = {"outdir": str(out), "device": device, "scheduler": scheduler, "workers": None}
    summary = Summary(out, rows, meta)
    summary.write(finished=False)
    bar = _progress_bar(len(items), progress)
    interrupted = False
    owned = False
    workers = 0
    try:
        with connect(
            client, scheduler, local, device=device, gpus=gpus, threads=threads, memory_limit=memory_limit,
            quiet_logs=quiet_logs,
        ) as (dask, owned):
            from distributed import as_completed

            workers = len(dask.scheduler_info().get("workers", {}))
            meta["workers"] = workers
            token = uuid.uuid4().hex[:8]
            # Our local GPU workers each see one card, as cuda:0; elsewhere the device as given.
            task_device = "cuda" if owned and device.startswith("cuda") else device
            futures = {}
            for index, item in enumerate(items):
                spec = {
                    "input": item.input, "name": item.name, "outdir": str(out), "format": fmt,
                    "options": {**common, **item.options}, "device": task_device,
                    "force": bool(force), "threads": int(threads),
                }  # fmt: skip
                future = dask.submit(run_item, spec, key=f"warpskin-{item.name}-{token}", pure=False, retries=retries)
                futures[future] = index
            try:
                for future in as_completed(futures):
                    index = futures[future]
                    finished = _result_row(future, rows[index])
                    summary.update(index, finished)
                    _advance(bar, summary)
                    if callback is not None:
                        callback(finished)
            except BaseException:
                dask.cancel(list(futures), force=True)
                raise
    except KeyboardInterrupt:
        interrupted = True
        raise
    finally:
        for entry in rows:
            if entry["status"] == PENDING and interrupted:
                entry["status"] = INTERRUPTED
        # No task of ours writes any more (or, cancelled on a farm, its rename would only
        # fail): temporary files left are those of workers that died mid-write.
        _sweep_temporaries(out, items, fmt)
        if bar is not None:
            bar.close()
        summary.write(finished=not interrupted)
    return BatchResult(
        rows=rows,
        outdir=out,
        summary_csv=summary.csv,
        summary_json=summary.json,
        seconds=time.perf_counter() - started,
        workers=workers,
    )


def _result_row(future, pending: dict) -> dict:
    """A finished future as a row: its result, or the reason it has none."""
    from concurrent.futures import CancelledError

    from distributed import KilledWorker

    try:
        return future.result()
    except KilledWorker as exc:
        error = f"a worker died each time it ran this item ({one_line(str(exc))})"
    except CancelledError:
        error = "cancelled: the scheduler dropped the task"
    except MemoryError:
        error = "out of memory"
    except Exception as exc:  # noqa: BLE001 - one item's failure never stops the batch
        error = f"internal error: {type(exc).__name__}: {one_line(str(exc))}"
    return {**pending, "status": FAILED, "error": error}


def _prepare_outdir(out: Path, items: Sequence[BatchItem], fmt: str) -> Path:
    """Make OUTDIR; refuse one that holds inputs (outputs beside their inputs would be
    read as inputs by the next run over that folder, or overwrite them)."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot make the output folder: {exc.strerror or exc}", str(out)) from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise OutputError("the output folder is not writable", str(out))
    target = out.resolve()
    for item in items:
        for text in item.sources():
            source = Path(text)
            if not glob.has_magic(text) and target in (source.resolve(), source.resolve().parent):
                raise InputError("the output folder holds inputs; choose another output folder", str(out))
    return out


def _sweep_temporaries(out: Path, items: Sequence[BatchItem], fmt: str) -> None:
    """Remove the temporary files (``.<name>.tmp-<pid>-<hex><ext>``, see
    :func:`warpskin.io.atomic.temporary_path`) of the batch's own outputs."""
    names = {item.name for item in items} | {SUMMARY_STEM}
    pattern = re.compile(r"^\.(?P<name>.+)\.tmp-\d+-[0-9a-f]+(?P<ext>\.[A-Za-z]+)$")
    try:
        entries = list(os.scandir(out))
    except OSError:
        return
    for entry in entries:
        match = pattern.match(entry.name)
        if match and match["name"] in names and match["ext"].lower() in {fmt.lower(), ".json", ".csv"}:
            with contextlib.suppress(OSError):
                os.unlink(entry.path)


def _progress_bar(total: int, enabled: bool):
    if not enabled:
        return None
    import sys

    from tqdm import tqdm

    return tqdm(total=total, desc="batch", unit="item", file=sys.stderr, leave=False, dynamic_ncols=True, disable=None)


def _advance(bar, summary: Summary) -> None:
    if bar is None:
        return
    counts = summary.counts()
    bar.set_postfix_str(f"{counts[DONE]} done, {counts[SKIPPED]} skipped, {counts[FAILED]} failed", refresh=False)
    bar.update(1)


# --------------------------------------------------------------------- one item


def run_item(spec: dict) -> dict:
    """The Dask task: decompose one item into OUTDIR, or skip it if already done.

    Args:
        spec: ``input``, ``name``, ``outdir``, ``format`` (".usda"), ``options``
            (the item's decompose options), ``device``, ``force``, ``threads``
            (Warp CPU threads for this item).

    Returns:
        The item's summary row (:data:`~warpskin.batching.summary.SUMMARY_COLUMNS`). A
        :class:`~warpskin.errors.WarpskinError` becomes ``status="failed"``
        with its one-line message; anything else is raised, for Dask to retry.
    """
    start = time.perf_counter()
    # Before Warp's first launch in this process; launch.cpu_threads() reads it on every launch.
    os.environ["WARPSKIN_THREADS"] = str(int(spec.get("threads", 1)))
    outdir = Path(spec["outdir"])
    output = outdir / f"{spec['name']}{spec.get('format', '.usda')}"
    report_path = outdir / f"{spec['name']}.json"
    worker, exclusive = _worker_info()
    result = row(spec["input"], spec["name"], output)
    result["worker"] = worker
    try:
        device = str(spec.get("device", "cpu"))
        options = {k: v for k, v in spec.get("options", {}).items() if v is not None}
        source = spec["input"] if isinstance(spec["input"], str) else tuple(spec["input"])
        job = DecomposeJob(input=source, output=str(output), device=device, **options).resolved()
        mark = fingerprint(spec["input"], job.solver_options(), device)
        done = None if spec.get("force") else finished_report(output, report_path, mark["sha256"])
        if done is not None:
            result.update(status=SKIPPED, e_rms=done.get("e_rms"), device=done.get("device"))
        else:
            debug = bool(os.environ.get("WARPSKIN_DEBUG"))
            report = decompose_file(job, exclusive=exclusive, quiet=not debug)
            data = report.to_dict() | {"fingerprint": {**mark, "output_sha256": file_sha256(output)}}
            write_json(data, report_path)  # last: the item counts as done once it is there
            result.update(status=DONE, e_rms=report.e_rms, device=_device_label(report.device))
    except WarpskinError as exc:
        result.update(status=FAILED, error=one_line(str(exc)))
    result["seconds"] = round(time.perf_counter() - start, 3)
    return result


def _worker_info() -> tuple[str, bool]:
    """This worker's address, and whether it runs one task at a time (fd 2 and the address
    space cap are process-wide: only then may an item use them)."""
    try:
        from distributed import get_worker

        worker = get_worker()
        threads = getattr(worker.state, "nthreads", None) or getattr(worker, "nthreads", 0)
        return str(worker.address), threads == 1
    except (ImportError, ValueError, AttributeError):
        return f"{socket.gethostname()}:{os.getpid()}", False


def _device_label(device) -> str | None:
    """The Warp device, with the card it is when the worker is pinned to one GPU."""
    if device is None:
        return None
    visible = os.environ.get("CUDA_VISIBLE_DEVICES", "")
    if str(device).startswith("cuda") and visible and "," not in visible:
        return f"{device} (CUDA_VISIBLE_DEVICES={visible})"
    return str(device)
