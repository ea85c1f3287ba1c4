"""The Dask cluster a batch runs on: local CPU workers, local GPU workers, or a farm's.

* :func:`local_cluster`: N single-thread worker processes (one Warp CPU thread
  per item), or with ``device="cuda"`` one worker per GPU;
* :func:`cuda_worker_cards`, :func:`gpu_worker_specs`, :func:`gpu_cluster`:
  each GPU worker pinned to its card through its own ``CUDA_VISIBLE_DEVICES``
  (so Warp's ``cuda:0`` is that card), the way dask-cuda's LocalCUDACluster
  does it;
* :func:`dask_setup`: the preload hook of the local workers
  (``preload=["warpskin.batching.cluster"]``);
* :func:`connect`: the client a batch runs through (the caller's, one to a
  scheduler's address, or a new local cluster's).

``distributed`` is imported only inside these functions.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Iterator, Sequence

from ..errors import InputError
from .summary import one_line

#: The scheduler's small HTTP server (health, metrics) on any free port, not on 8787.
_SCHEDULER_HTTP = {"dashboard_address": ":0"}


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
        raise InputError(f"`local` must be at least 1, got {count}")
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
    (``preload=["warpskin.batching.cluster"]``): Ctrl-C in a terminal reaches every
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
        from ..device import init_warp

        init_warp("cuda")  # raises a clear error where there is no GPU
        import warp as wp

        if gpus is None and ":" in str(device):
            gpus = [int(str(device).split(":", 1)[1])]
        cards = cuda_worker_cards(
            gpus, device_count=wp.get_cuda_device_count(), workers=workers, visible=os.environ.get("CUDA_VISIBLE_DEVICES")
        )
        return gpu_cluster(cards, threads=threads, memory_limit=memory_limit, silence_logs=silence_logs)
    if workers is None:
        from ..kernels.launch import cpu_threads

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
def connect(
    client, scheduler: str | None, local: int | None, *, device: str, gpus: Sequence[int] | None, threads: int,
    memory_limit, quiet_logs: bool,
) -> Iterator[tuple]:  # fmt: skip
    """``(client, owns_the_cluster)``: the caller's client, one to ``scheduler``, or a new local
    cluster (:func:`local_cluster`, closed on the way out).

    Raises:
        InputError: no scheduler at ``scheduler``; no GPU for ``device="cuda"``.
    """
    if client is not None:
        yield client, False
        return
    from distributed import Client

    if scheduler:
        import dask

        try:
            own = Client(scheduler, timeout=dask.config.get("distributed.comm.timeouts.connect"))
        except (OSError, TimeoutError, ValueError) as exc:
            raise InputError(f"cannot reach the Dask scheduler: {one_line(str(exc))}", scheduler) from None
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
