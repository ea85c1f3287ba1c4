"""Many animated meshes, one output folder, on Dask distributed: :func:`batch`.

``warpskin batch`` and ``warpskin.batch(...)`` run what ``warpskin decompose``
does to one file (:func:`warpskin.pipeline.decompose_file`) once per item, as
tasks of a `Dask distributed <https://distributed.dask.org>`_ cluster:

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

The modules, by concern: :mod:`.inputs` (items, manifests, options),
:mod:`.fingerprint` (what a result depends on), :mod:`.cluster` (local CPU and
GPU workers, a farm's scheduler, the workers' preload hook), :mod:`.summary`
(rows, summary files, :class:`BatchResult`) and :mod:`.loop` (:func:`batch`
and its Dask task :func:`run_item`).

The package is ``batching``, not ``batch``: a submodule ``warpskin.batch`` would
replace the package attribute ``warpskin.batch`` once imported, and
``warpskin.batch`` must stay the function. ``distributed`` is imported only when
a batch runs (``pip install "warpskin[batch]"``).
"""

from __future__ import annotations

from .cluster import connect, cuda_worker_cards, dask_setup, gpu_cluster, gpu_worker_specs, local_cluster
from .fingerprint import file_sha256, finished_report, fingerprint, input_sha256
from .inputs import OPTION_TYPES, BatchItem, check_names, collect_inputs, default_name, parse_options, read_manifest
from .loop import OUTPUT_FORMATS, batch, run_item
from .summary import (
    DONE, FAILED, INTERRUPTED, PENDING, SKIPPED, SUMMARY_COLUMNS, SUMMARY_STEM, BatchResult, Summary,
)  # fmt: skip

__all__ = [
    "DONE",
    "FAILED",
    "INTERRUPTED",
    "OPTION_TYPES",
    "OUTPUT_FORMATS",
    "PENDING",
    "SKIPPED",
    "SUMMARY_COLUMNS",
    "SUMMARY_STEM",
    "BatchItem",
    "BatchResult",
    "Summary",
    "batch",
    "check_names",
    "collect_inputs",
    "connect",
    "cuda_worker_cards",
    "dask_setup",
    "default_name",
    "file_sha256",
    "finished_report",
    "fingerprint",
    "gpu_cluster",
    "gpu_worker_specs",
    "input_sha256",
    "local_cluster",
    "parse_options",
    "read_manifest",
    "run_item",
]
