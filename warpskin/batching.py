"""Many animated meshes, one output folder, on Dask distributed: :func:`batch`.

``warpskin batch`` and ``warpskin.batch(...)`` run what ``warpskin decompose``
does to one file (:func:`warpskin.commands.decompose.decompose_file`) once per
item, as tasks of a `Dask distributed <https://distributed.dask.org>`_ cluster:

* by default a local cluster of N worker processes with one thread each (and
  one Warp CPU thread per item), so N items run on N cores at once;
* ``scheduler="tcp://host:8786"``: an existing cluster (a farm), whose workers
  see the inputs and OUTDIR at the same paths and have warpskin installed;
* ``device="cuda"``: one local worker per GPU, each pinned to its card through
  its own ``CUDA_VISIBLE_DEVICES`` (so Warp's ``cuda:0`` is that card), the
  way dask-cuda's LocalCUDACluster does it.

Per item, OUTDIR gets ``<name>.usda`` (the stage) and ``<name>.json`` (the
report), each written atomically, the report last: it carries a
``fingerprint`` (sha256 of the input's bytes, the effective options, the
device kind and the warpskin version, plus the sha256 of the stage written),
and an item whose stage and report are there with the same fingerprint is
skipped, so a rerun does only what is left. ``batch_summary.csv`` and
``batch_summary.json`` (input, status, E_RMS, seconds, worker, error per item)
are rewritten as items finish.

Faults: an input that fails (a :class:`~warpskin.errors.WarpskinError`) comes
back as a ``failed`` row with its one-line error, never as an exception; a
worker that dies mid-item has the item rescheduled by Dask on another worker
(up to ``distributed.scheduler.allowed-failures`` deaths, default 3, after
which the item is ``failed``); any other exception in a task is retried
``retries`` times. Ctrl-C (or SIGTERM) cancels what is left, closes a local
cluster and removes the temporary files of unfinished items: finished items
stay, no partial file is left.

The module is ``batching``, not ``batch``: a submodule ``warpskin.batch`` would
replace the package attribute ``warpskin.batch`` once imported, and
``warpskin.batch`` must stay the function. ``distributed`` is imported only when
a batch runs (``pip install "warpskin[batch]"``).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import glob
import hashlib
import importlib.util
import io
import json
import logging
import os
import re
import socket
import time
import uuid
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from .errors import InputError, OutputError, WarpskinError
from .io.load import USD_EXTENSIONS
from .io.meshseq import MESH_EXTENSIONS, natural_key

__all__ = [
    "BatchItem",
    "BatchResult",
    "batch",
    "collect_inputs",
    "cuda_worker_cards",
    "fingerprint",
    "gpu_worker_specs",
    "read_manifest",
    "run_item",
]

#: OUTDIR/<SUMMARY_STEM>.csv and .json: one row per item.
SUMMARY_STEM = "batch_summary"
#: Columns of the summary, in order.
SUMMARY_COLUMNS: tuple[str, ...] = ("input", "name", "status", "e_rms", "seconds", "worker", "device", "error", "output")
#: Item states: not finished yet, solved now, already done (skipped), failed, cut off by Ctrl-C.
PENDING, DONE, SKIPPED, FAILED, INTERRUPTED = "pending", "done", "skipped", "failed", "interrupted"
#: Output stage formats.
OUTPUT_FORMATS: tuple[str, ...] = (".usda", ".usdc", ".usd")

#: The decompose options an item may set, with their types (manifest columns/keys).
OPTION_TYPES: dict[str, type] = {
    "bones": int,
    "max_influences": int,
    "iterations": int,
    "tolerance": float,
    "seed": int,
    "skeleton": bool,
    "mesh": str,
    "rest_frame": int,
    "fps": float,
}
#: ``warpskin decompose``'s defaults (``None``: chosen from the other options or the mesh).
DEFAULT_OPTIONS: dict[str, object] = {
    "bones": None,
    "max_influences": 4,
    "iterations": None,
    "tolerance": 1e-3,
    "seed": 0,
    "skeleton": False,
    "mesh": None,
    "rest_frame": None,
    "fps": 24.0,
}

#: The scheduler's small HTTP server (health, metrics) on any free port, not on 8787.
_SCHEDULER_HTTP = {"dashboard_address": ":0"}
_SUMMARY_EVERY_S = 1.0  # while items are skipped, rewrite the summary at most this often
_TRUE, _FALSE = {"1", "true", "yes", "y", "on"}, {"0", "false", "no", "n", "off"}
_FRAMES_HINT = (
    "OBJ/PLY/OFF frames are one sequence, one item: give the folder that holds them "
    "(or a folder of such folders), or list the sequence in a manifest"
)


# ------------------------------------------------------------------- the inputs


@dataclass(frozen=True)
class BatchItem:
    """One input of a batch.

    Attributes:
        input: what ``warpskin decompose`` reads: a USD file, a folder or a glob
            of OBJ/PLY/OFF frames (absolute, so that every worker finds it).
        name: the output stem: OUTDIR/<name>.usda and OUTDIR/<name>.json.
        options: this item's own decompose options (keys of
            :data:`OPTION_TYPES`); they override the batch-wide ones.
    """

    input: str
    name: str
    options: dict = field(default_factory=dict)


def collect_inputs(inputs: str | os.PathLike | Iterable[str | os.PathLike | BatchItem]) -> list[BatchItem]:
    """The items of a batch, in order.

    Each entry is one of:

    * a folder: its USD files (``.usd``, ``.usda``, ``.usdc``, ``.usdz``) and its
      sub-folders that hold OBJ/PLY/OFF frames (one sequence each), in natural
      order; hidden files are ignored;
    * a glob pattern: the USD files and sequence folders it matches;
    * a USD file: one item;
    * any other file: a manifest (:func:`read_manifest`);
    * a :class:`BatchItem`, as is.

    Raises:
        InputError: an entry that is missing or holds no input, loose mesh
            frames, a bad manifest, two items with the same name.
    """
    if isinstance(inputs, (str, os.PathLike, BatchItem)):
        inputs = [inputs]
    items: list[BatchItem] = []
    for entry in inputs:
        items.extend(_expand(entry))
    if not items:
        raise InputError("no inputs given")
    check_names(items)
    return items


def _expand(entry) -> list[BatchItem]:
    if isinstance(entry, BatchItem):
        return [entry]
    text = os.path.expanduser(os.fspath(entry))
    path = Path(text)
    if path.is_dir():
        return _scan_folder(path)
    if path.is_file():
        suffix = path.suffix.lower()
        if suffix in USD_EXTENSIONS:
            return [_item(path)]
        if suffix in MESH_EXTENSIONS:
            raise InputError(_FRAMES_HINT, text)
        return read_manifest(path)
    if glob.has_magic(text):
        matches = sorted(glob.glob(text), key=natural_key)
        if not matches:
            raise InputError("no files match the pattern", text)
        items = []
        for match in matches:
            found = Path(match)
            if found.name.startswith("."):
                continue
            if found.is_dir():
                if _holds_frames(found):
                    items.append(_item(found))
            elif found.suffix.lower() in USD_EXTENSIONS:
                items.append(_item(found))
            elif found.suffix.lower() in MESH_EXTENSIONS:
                raise InputError(_FRAMES_HINT, text)
        if not items:
            raise InputError("the pattern matches no USD files or mesh-sequence folders", text)
        return items
    raise InputError("file not found", text)


def _scan_folder(folder: Path) -> list[BatchItem]:
    items, frames, stages = [], False, False
    for path in sorted(folder.iterdir(), key=lambda p: natural_key(p.name)):
        if path.name.startswith("."):
            continue  # hidden: our own temporary files among them
        if path.is_dir():
            if _holds_frames(path):
                items.append(_item(path))
        elif path.suffix.lower() in USD_EXTENSIONS:
            items.append(_item(path))
            stages = True
        elif path.suffix.lower() in MESH_EXTENSIONS:
            frames = True
    if frames:
        if stages:
            raise InputError(f"the folder holds both USD files and mesh frames; {_FRAMES_HINT}", str(folder))
        return [_item(folder)]  # the folder is one sequence
    if not items:
        raise InputError("no USD files or mesh-sequence folders in the folder", str(folder))
    return items


def _holds_frames(folder: Path) -> bool:
    try:
        return any(p.is_file() and p.suffix.lower() in MESH_EXTENSIONS for p in folder.iterdir())
    except OSError:
        return False


def _item(path: Path, options: dict | None = None, name: str | None = None) -> BatchItem:
    return BatchItem(input=os.path.abspath(path), name=name or default_name(str(path)), options=dict(options or {}))


def default_name(source: str) -> str:
    """The output stem of an input: a file's stem, a folder's name, a glob's stem without
    its frame number and wildcards (``frames/horse_*.obj`` -> ``horse``)."""
    path = Path(source.rstrip("/\\") or source)
    if path.is_dir():
        return path.resolve().name
    if glob.has_magic(source):
        stem = re.sub(r"[\d_.\-\s*?\[\]]+$", "", path.stem)
        return stem or path.parent.resolve().name
    return path.stem


def check_names(items: Sequence[BatchItem]) -> None:
    """Refuse names that are not plain file stems, or two items writing the same files."""
    seen: dict[str, str] = {}
    for item in items:
        name = item.name
        if not name or name != Path(name).name or name.startswith(".") or "/" in name or "\\" in name:
            raise InputError(f"bad output name {name!r}: a file stem without folders, not starting with '.'", item.input)
        key = name.lower()  # case-insensitive file systems
        if key == SUMMARY_STEM:
            raise InputError(f"the output name {name!r} is the batch summary's; name the item otherwise", item.input)
        if key in seen:
            raise InputError(
                f"two items would write {name}.usda: {seen[key]} and {item.input}; "
                "give one another name (a manifest's 'name' field)"
            )
        seen[key] = item.input


# ------------------------------------------------------------------ manifests


def read_manifest(path: str | os.PathLike) -> list[BatchItem]:
    """The items a manifest lists; relative paths are relative to the manifest's folder.

    Formats, by extension:

    * ``.json``: a list whose entries are paths or objects
      ``{"input": "shot010.usdc", "bones": 12, "skeleton": true, "name": "shot010_rig"}``,
      or ``{"defaults": {...options...}, "items": [...]}``;
    * ``.csv``: a header row with an ``input`` column and any of ``name`` and
      the option columns (``bones``, ``max_influences``, ``iterations``,
      ``tolerance``, ``seed``, ``skeleton``, ``mesh``, ``rest_frame``, ``fps``);
      an empty cell keeps the batch-wide value;
    * anything else: one input per line; blank lines and ``#`` comments skipped.

    An entry is given to ``warpskin decompose`` as is: a USD file, or a folder
    or glob of OBJ/PLY/OFF frames (one sequence). A missing input is not an
    error here: its item fails and the batch goes on.

    Raises:
        InputError: unreadable manifest, bad syntax, an unknown option or a
            value of the wrong type (with its line or entry number).
    """
    manifest = Path(path)
    where = str(manifest)
    try:
        text = manifest.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read the manifest: {getattr(exc, 'strerror', None) or exc}", where) from None
    base = manifest.resolve().parent
    suffix = manifest.suffix.lower()
    if suffix == ".json":
        entries = _json_entries(text, where)
    elif suffix == ".csv":
        entries = _csv_entries(text, where)
    else:
        entries = [
            (f"line {n}", {"input": line.strip()})
            for n, line in enumerate(text.splitlines(), 1)
            if line.strip() and not line.lstrip().startswith("#")
        ]
    items = []
    for label, raw in entries:
        raw = dict(raw)
        source = raw.pop("input", None)
        if not isinstance(source, str) or not source.strip():
            raise InputError(f"{label}: no input", where)
        name = raw.pop("name", None)
        if name is not None and not isinstance(name, str):
            raise InputError(f"{label}: 'name' must be text", where)
        options = parse_options(raw, f"{label}", where)
        source = os.path.expanduser(source.strip())
        full = source if os.path.isabs(source) else str(base / source)
        items.append(BatchItem(input=os.path.normpath(full), name=name or default_name(full), options=options))
    if not items:
        raise InputError("the manifest lists no inputs", where)
    return items


def _json_entries(text: str, where: str) -> list[tuple[str, dict]]:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"not valid JSON: {exc.msg} at line {exc.lineno}", where) from None
    defaults: dict = {}
    if isinstance(data, dict):
        unknown = set(data) - {"items", "defaults"}
        if "items" not in data or unknown:
            raise InputError("a JSON manifest is a list of inputs, or an object with 'items' (and 'defaults')", where)
        defaults = data.get("defaults") or {}
        if not isinstance(defaults, dict):
            raise InputError("'defaults' must be an object of options", where)
        data = data["items"]
    if not isinstance(data, list):
        raise InputError("a JSON manifest is a list of inputs, or an object with 'items' (and 'defaults')", where)
    entries = []
    for n, entry in enumerate(data, 1):
        if isinstance(entry, str):
            entry = {"input": entry}
        if not isinstance(entry, dict):
            raise InputError(f"entry {n}: expected a path or an object with 'input'", where)
        entries.append((f"entry {n}", {**defaults, **entry}))
    return entries


def _csv_entries(text: str, where: str) -> list[tuple[str, dict]]:
    reader = csv.DictReader(io.StringIO(text))
    fields = [f.strip() for f in (reader.fieldnames or [])]
    if "input" not in fields:
        raise InputError("a CSV manifest needs a header row with an 'input' column", where)
    entries = []
    for n, row in enumerate(reader, 2):
        if None in row:
            raise InputError(f"line {n}: more cells than columns", where)
        cells = {k.strip(): (v or "").strip() for k, v in row.items() if k is not None}
        if not any(cells.values()):
            continue
        entries.append((f"line {n}", {k: v for k, v in cells.items() if v != ""}))
    return entries


def parse_options(raw: dict, label: str = "options", where: str | None = None) -> dict:
    """Check and convert per-item options (JSON values or CSV text); ``-`` in keys reads as ``_``.

    Returns:
        ``{option: value}`` with the types of :data:`OPTION_TYPES`; ``None`` values dropped.

    Raises:
        InputError: an unknown option or a value of the wrong type.
    """
    options = {}
    for key, value in raw.items():
        name = str(key).strip().replace("-", "_")
        if name not in OPTION_TYPES:
            known = ", ".join(("input", "name", *OPTION_TYPES))
            raise InputError(f"{label}: unknown option {key!r} (known: {known})", where)
        if value is None:
            continue
        options[name] = _convert(name, value, label, where)
    return options


def _convert(name: str, value, label: str, where: str | None):
    kind = OPTION_TYPES[name]
    bad = InputError(f"{label}: {name} must be {'true/false' if kind is bool else kind.__name__}, got {value!r}", where)
    if isinstance(value, str):
        text = value.strip()
        if kind is str:
            return text
        if kind is bool:
            if text.lower() in _TRUE:
                return True
            if text.lower() in _FALSE:
                return False
            raise bad
        try:
            return kind(text)
        except ValueError:
            raise bad from None
    if kind is bool:
        if isinstance(value, bool):
            return value
        raise bad
    if isinstance(value, bool) or kind is str:
        raise bad
    if kind is int and isinstance(value, int):
        return value
    if kind is int and isinstance(value, float) and value.is_integer():
        return int(value)
    if kind is float and isinstance(value, (int, float)):
        return float(value)
    raise bad


def effective_options(options: dict) -> dict:
    """``warpskin decompose``'s defaults filled in (iterations 30, 40 with a skeleton; 20
    bones without), as the fingerprint records them."""
    merged = {**DEFAULT_OPTIONS, **{k: v for k, v in options.items() if v is not None}}
    if merged["iterations"] is None:
        merged["iterations"] = 40 if merged["skeleton"] else 30
    if merged["bones"] is None and not merged["skeleton"]:
        merged["bones"] = 20
    return merged


# ---------------------------------------------------------------- fingerprints


def _hash_file(digest, path: Path) -> None:
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)


def file_sha256(path: str | os.PathLike) -> str:
    """sha256 of a file's bytes (hex)."""
    digest = hashlib.sha256()
    _hash_file(digest, Path(path))
    return digest.hexdigest()


def input_sha256(source: str) -> str:
    """sha256 of what an input reads: a file's bytes, or a mesh sequence's frame files
    (names and bytes, in frame order). Layers a USD file references are not included.

    Raises:
        InputError: the input is missing (or a sequence without frames).
    """
    path = Path(source)
    if path.is_file() and path.suffix.lower() not in MESH_EXTENSIONS:
        return file_sha256(path)
    if not path.exists() and not glob.has_magic(source):
        raise InputError("file not found", source)
    from .io.meshseq import sequence_files

    digest = hashlib.sha256()
    for file in sequence_files(source):
        digest.update(file.name.encode("utf-8", "surrogateescape") + b"\0")
        _hash_file(digest, file)
        digest.update(b"\0")
    return digest.hexdigest()


def fingerprint(source: str, options: dict, device: str = "cpu") -> dict:
    """What an item's result depends on; ``sha256`` is the digest to compare.

    Args:
        source: the input (file, folder or glob).
        options: the effective decompose options (:func:`effective_options`).
        device: ``"cpu"`` or a CUDA device; only its kind counts (any GPU gives the same result).
    """
    from . import __version__

    record = {
        "input_sha256": input_sha256(source),
        "options": {k: options[k] for k in sorted(options)},
        "device": "cuda" if str(device).startswith("cuda") else "cpu",
        "warpskin": __version__,
    }
    record["sha256"] = hashlib.sha256(json.dumps(record, sort_keys=True).encode()).hexdigest()
    return record


def finished_report(output: Path, report: Path, sha256: str) -> dict | None:
    """The report of an item already done with this fingerprint (both files there, the
    fingerprint equal, the stage the one the report was written for), else ``None``."""
    try:
        if not (output.is_file() and report.is_file()):
            return None
        data = json.loads(report.read_text())
        mark = data.get("fingerprint") or {}
        if mark.get("sha256") != sha256 or mark.get("output_sha256") != file_sha256(output):
            return None
        return data
    except (OSError, ValueError, AttributeError):
        return None


# --------------------------------------------------------------------- one item


def run_item(spec: dict) -> dict:
    """The Dask task: decompose one item into OUTDIR, or skip it if already done.

    Args:
        spec: ``input``, ``name``, ``outdir``, ``format`` (".usda"), ``options``
            (the item's decompose options), ``device``, ``force``, ``threads``
            (Warp CPU threads for this item).

    Returns:
        The item's summary row (:data:`SUMMARY_COLUMNS`). A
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
    row = _row(spec["input"], spec["name"], output)
    row["worker"] = worker
    try:
        options = effective_options(spec.get("options", {}))
        device = str(spec.get("device", "cpu"))
        mark = fingerprint(spec["input"], options, device)
        done = None if spec.get("force") else finished_report(output, report_path, mark["sha256"])
        if done is not None:
            row.update(status=SKIPPED, e_rms=done.get("e_rms"), device=done.get("device"))
        else:
            from .commands.common import write_json
            from .commands.decompose import decompose_file

            args = argparse.Namespace(
                input=spec["input"], output=str(output), report=None, device=device,
                quiet=True, json=False, debug=bool(os.environ.get("WARPSKIN_DEBUG")), **options,
            )  # fmt: skip
            report, _ = decompose_file(args, exclusive=exclusive)
            report["fingerprint"] = {**mark, "output_sha256": file_sha256(output)}
            write_json(report, report_path)  # last: the item counts as done once it is there
            row.update(status=DONE, e_rms=report["e_rms"], device=_device_label(report.get("device")))
    except WarpskinError as exc:
        row.update(status=FAILED, error=_one_line(str(exc)))
    row["seconds"] = round(time.perf_counter() - start, 3)
    return row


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


def _one_line(text: str) -> str:
    return " ".join(text.split()) if text else ""


def _row(source: str, name: str, output: Path) -> dict:
    return dict.fromkeys(SUMMARY_COLUMNS, None) | {
        "input": source, "name": name, "status": PENDING, "error": "", "output": output.name,
    }  # fmt: skip


# ----------------------------------------------------------------- the workers


def cuda_worker_cards(
    ordinals: Sequence[int] | None,
    *,
    device_count: int,
    workers: int | None = None,
    visible: str | None = None,
) -> list[str]:
    """The ``CUDA_VISIBLE_DEVICES`` value of each local GPU worker.

    Args:
        ordinals: the cards to use as this process numbers them (Warp's
            ``cuda:N``); ``None``: all ``device_count`` of them.
        device_count: how many CUDA devices this process sees.
        workers: how many workers; default one per card; more go round-robin
            (two workers per card with ``workers = 2 * cards``).
        visible: this process's ``CUDA_VISIBLE_DEVICES`` (``None``: unset);
            ordinal N is its N-th entry, else the physical card N.

    Returns:
        One entry per worker: the card it alone sees (its Warp ``cuda:0``).

    Raises:
        InputError: no card, an ordinal out of range, fewer than one worker.
    """
    physical = [v.strip() for v in visible.split(",") if v.strip()] if visible else [str(i) for i in range(device_count)]
    physical = physical[:device_count]
    chosen = list(range(len(physical))) if ordinals is None else list(ordinals)
    if not chosen:
        raise InputError("no CUDA device to run on")
    for n in chosen:
        if not 0 <= n < len(physical):
            raise InputError(f"no such CUDA device: cuda:{n} ({len(physical)} available)")
    if len(set(chosen)) != len(chosen):
        raise InputError(f"a GPU is listed twice: {','.join(map(str, chosen))}")
    count = len(chosen) if workers is None else int(workers)
    if count < 1:
        raise InputError(f"--local must be at least 1, got {count}")
    return [physical[chosen[i % len(chosen)]] for i in range(count)]


def gpu_worker_specs(cards: Sequence[str], *, threads: int = 1, memory_limit="auto") -> dict:
    """``distributed.SpecCluster`` worker specs: one Nanny per entry of ``cards``, one
    thread, its process pinned to that card with ``CUDA_VISIBLE_DEVICES``.

    Args:
        cards: per worker, the card it sees (:func:`cuda_worker_cards`).
        threads: Warp CPU threads per item (``WARPSKIN_THREADS``).
        memory_limit: per worker, as Dask takes it; ``"auto"``: host memory / workers.
    """
    from distributed import Nanny

    if memory_limit == "auto":
        from distributed.system import MEMORY_LIMIT

        memory_limit = int(MEMORY_LIMIT // max(1, len(cards)))
    return {
        f"gpu{i}-card{card}": {
            "cls": Nanny,
            "options": {
                "nthreads": 1,
                "host": "127.0.0.1",
                "memory_limit": memory_limit,
                "dashboard": False,
                "preload": [__name__],
                "env": {"CUDA_VISIBLE_DEVICES": str(card), "WARPSKIN_THREADS": str(threads)},
            },
        }
        for i, card in enumerate(cards)
    }


def dask_setup(worker) -> None:
    """Dask's preload hook, run in each local worker process as it starts
    (``preload=["warpskin.batching"]``): Ctrl-C in a terminal reaches every
    process of the group, and it is the client's to handle (cancel, close the
    cluster, clean up), so workers ignore SIGINT instead of dying with a traceback."""
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def gpu_cluster(cards: Sequence[str], *, threads: int = 1, memory_limit="auto", silence_logs: int = logging.ERROR):
    """A local ``distributed.SpecCluster`` of one single-thread worker per entry of
    ``cards``, each process pinned to its card (:func:`gpu_worker_specs`)."""
    from distributed import Scheduler, SpecCluster

    scheduler = {"cls": Scheduler, "options": {"host": "127.0.0.1", "dashboard": False, **_SCHEDULER_HTTP}}
    specs = gpu_worker_specs(cards, threads=threads, memory_limit=memory_limit)
    return SpecCluster(workers=specs, scheduler=scheduler, silence_logs=silence_logs, name="warpskin-batch-gpu")


def local_cluster(
    workers: int | None = None,
    *,
    device: str = "cpu",
    gpus: Sequence[int] | None = None,
    threads: int = 1,
    memory_limit="auto",
    silence_logs: int = logging.ERROR,
):
    """A local Dask cluster for a batch: N single-thread CPU worker processes (default:
    one per usable core), or with ``device="cuda"`` one worker per GPU pinned to it.

    The caller closes it (it is a context manager).
    """
    from distributed import LocalCluster

    if str(device).startswith("cuda"):
        from .device import init_warp

        init_warp("cuda")  # raises a clear error where there is no GPU
        import warp as wp

        if gpus is None and ":" in str(device):
            gpus = [int(str(device).split(":", 1)[1])]
        cards = cuda_worker_cards(
            gpus, device_count=wp.get_cuda_device_count(), workers=workers, visible=os.environ.get("CUDA_VISIBLE_DEVICES")
        )
        return gpu_cluster(cards, threads=threads, memory_limit=memory_limit, silence_logs=silence_logs)
    if workers is None:
        from .kernels.launch import cpu_threads

        workers = max(1, cpu_threads() // max(1, threads))
    # "auto" left to LocalCluster: host memory / workers (a Nanny's own "auto" is per core).
    limit = {} if memory_limit == "auto" else {"memory_limit": memory_limit}
    return LocalCluster(
        n_workers=int(workers),
        threads_per_worker=1,
        processes=True,
        dashboard_address=None,
        scheduler_kwargs=_SCHEDULER_HTTP,
        silence_logs=silence_logs,
        env={"WARPSKIN_THREADS": str(threads)},
        preload=[__name__],
        **limit,
    )


@contextlib.contextmanager
def _connect(client, scheduler, local, device, gpus, threads, memory_limit, quiet_logs) -> Iterator[tuple]:
    """``(client, owns_the_cluster)``: the caller's client, one to ``scheduler``, or a new local cluster."""
    if client is not None:
        yield client, False
        return
    from distributed import Client

    if scheduler:
        import dask

        try:
            own = Client(scheduler, timeout=dask.config.get("distributed.comm.timeouts.connect"))
        except (OSError, TimeoutError, ValueError) as exc:
            raise InputError(f"cannot reach the Dask scheduler: {_one_line(str(exc))}", scheduler) from None
        try:
            yield own, False
        finally:
            own.close()
        return
    silence = logging.CRITICAL if quiet_logs else logging.WARNING
    cluster = local_cluster(
        local, device=device, gpus=gpus, threads=threads, memory_limit=memory_limit, silence_logs=silence
    )
    try:
        own = Client(cluster)
        try:
            yield own, True
        finally:
            own.close()
    finally:
        cluster.close()


# ---------------------------------------------------------------- the summary


class _Summary:
    """OUTDIR/batch_summary.csv and .json, rewritten (atomically) as items finish."""

    def __init__(self, outdir: Path, rows: list[dict], meta: dict):
        self.csv = outdir / f"{SUMMARY_STEM}.csv"
        self.json = outdir / f"{SUMMARY_STEM}.json"
        self.rows = rows
        self.meta = meta
        self.start = time.perf_counter()
        self._written = 0.0

    def counts(self) -> dict:
        counts = dict.fromkeys((DONE, SKIPPED, FAILED, PENDING, INTERRUPTED), 0)
        for row in self.rows:
            counts[row["status"]] += 1
        return counts

    def seconds(self) -> float:
        return time.perf_counter() - self.start

    def update(self, index: int, row: dict) -> None:
        """Record a finished item; rewrite the files unless it was a skip that came within
        a second of the last write (a rerun skips hundreds of items in a burst)."""
        self.rows[index] = row
        if row["status"] != SKIPPED or time.monotonic() - self._written >= _SUMMARY_EVERY_S:
            self.write(finished=False)

    def write(self, *, finished: bool) -> None:
        from .io.atomic import atomic_output

        seconds = self.seconds()
        counts = self.counts()
        data = {
            **self.meta,
            "finished": finished,
            "seconds": round(seconds, 3),
            "items": len(self.rows),
            "counts": counts,
            "items_per_minute": round(60.0 * counts[DONE] / seconds, 3) if seconds > 0 else None,
            "rows": self.rows,
        }
        with atomic_output(self.json) as tmp:
            tmp.write_text(json.dumps(data, indent=2) + "\n")
        with atomic_output(self.csv) as tmp:
            with open(tmp, "w", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=SUMMARY_COLUMNS)
                writer.writeheader()
                writer.writerows({k: ("" if row.get(k) is None else row[k]) for k in SUMMARY_COLUMNS} for row in self.rows)
        self._written = time.monotonic()


@dataclass
class BatchResult:
    """What :func:`batch` did.

    Attributes:
        rows: one summary row per item, in input order (:data:`SUMMARY_COLUMNS`).
        outdir: the output folder.
        summary_csv, summary_json: the summary files.
        seconds: wall time of the batch (cluster start-up included).
        workers: workers the cluster had when the batch started.
    """

    rows: list[dict]
    outdir: Path
    summary_csv: Path
    summary_json: Path
    seconds: float
    workers: int

    @property
    def counts(self) -> dict:
        counts = dict.fromkeys((DONE, SKIPPED, FAILED, PENDING, INTERRUPTED), 0)
        for row in self.rows:
            counts[row["status"]] += 1
        return counts

    @property
    def failed(self) -> list[dict]:
        return [row for row in self.rows if row["status"] == FAILED]

    @property
    def ok(self) -> bool:
        """Every item done or skipped."""
        return all(row["status"] in (DONE, SKIPPED) for row in self.rows)

    @property
    def items_per_minute(self) -> float:
        """Items solved (not skipped) per minute of wall time."""
        return 60.0 * self.counts[DONE] / self.seconds if self.seconds > 0 else 0.0


# ----------------------------------------------------------------- the batch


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
    mesh: str | None = None,
    rest_frame: int | None = None,
    fps: float | None = None,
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
        bones, max_influences, iterations, tolerance, seed, skeleton, mesh,
            rest_frame, fps: ``warpskin decompose``'s options for every item
            (``None``: its defaults); an item's manifest entry overrides them.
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
        raise InputError("--local and --scheduler exclude each other")
    if local is not None and local < 1:
        raise InputError(f"--local must be at least 1, got {local}")
    if threads < 1:
        raise InputError(f"--threads must be at least 1, got {threads}")
    device = str(device)
    if not re.fullmatch(r"cpu|cuda(:\d+)?", device):
        raise InputError(f"unknown device {device!r}: use cpu, cuda or cuda:N")
    if gpus is not None and not device.startswith("cuda"):
        raise InputError("--gpus needs --device cuda")
    fmt = output_format if output_format.startswith(".") else f".{output_format}"
    if fmt.lower() not in OUTPUT_FORMATS:
        raise InputError(f"unsupported output format {output_format!r} (use {', '.join(OUTPUT_FORMATS)})")
    if importlib.util.find_spec("distributed") is None:
        raise InputError("warpskin batch needs Dask distributed: pip install 'warpskin[batch]'")

    common = parse_options(
        {
            "bones": bones, "max_influences": max_influences, "iterations": iterations, "tolerance": tolerance,
            "seed": seed, "skeleton": skeleton, "mesh": mesh, "rest_frame": rest_frame, "fps": fps,
        }  # fmt: skip
    )
    items = collect_inputs(inputs)
    out = _prepare_outdir(Path(outdir), items, fmt)
    _sweep_temporaries(out, items, fmt)

    rows = [_row(item.input, item.name, out / f"{item.name}{fmt}") for item in items]
    meta = {"outdir": str(out), "device": device, "scheduler": scheduler, "workers": None}
    summary = _Summary(out, rows, meta)
    summary.write(finished=False)
    bar = _progress_bar(len(items), progress)
    interrupted = False
    owned = False
    workers = 0
    try:
        with _connect(client, scheduler, local, device, gpus, threads, memory_limit, quiet_logs) as (dask, owned):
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
                    row = _result_row(future, rows[index])
                    summary.update(index, row)
                    _advance(bar, summary)
                    if callback is not None:
                        callback(row)
            except BaseException:
                dask.cancel(list(futures), force=True)
                raise
    except KeyboardInterrupt:
        interrupted = True
        raise
    finally:
        for row in rows:
            if row["status"] == PENDING and interrupted:
                row["status"] = INTERRUPTED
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
        error = f"a worker died each time it ran this item ({_one_line(str(exc))})"
    except CancelledError:
        error = "cancelled: the scheduler dropped the task"
    except MemoryError:
        error = "out of memory"
    except Exception as exc:  # noqa: BLE001 - one item's failure never stops the batch
        error = f"internal error: {type(exc).__name__}: {_one_line(str(exc))}"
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
        source = Path(item.input)
        if not glob.has_magic(item.input) and target in (source.resolve(), source.resolve().parent):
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


def _advance(bar, summary: _Summary) -> None:
    if bar is None:
        return
    counts = summary.counts()
    bar.set_postfix_str(f"{counts[DONE]} done, {counts[SKIPPED]} skipped, {counts[FAILED]} failed", refresh=False)
    bar.update(1)
