"""Launching big kernels on every CPU core.

Warp runs a CPU launch on one thread. The heavy per-vertex and per-frame
kernels take a leading ``offset`` argument (added to their first thread
index), so a launch can be cut into contiguous chunks that run at the same
time on a thread pool (Warp releases the GIL while a kernel runs). Chunks
write disjoint outputs, so results do not depend on the split, and the cuts
of a kernel's next launch on the same sizes move towards chunks that end
together (rows do not all cost the same). On CUDA it is
one ordinary launch with offset 0, in blocks of the kernel module's
``block_dim`` (smaller for the small, latency-bound launches of kernels that
have a module of their own for it: the weight solve, the transform update, the
transform Gram), and so is a launch inside a graph capture.

Handing a chunk to a pool thread costs about 0.1 ms on the 2-core machine
(a wake-up, and the arguments packed again), so the calling thread runs the
first chunk itself rather than wait, and launches whose whole work is about
that small are not split (callers size ``min_chunk`` from their work).
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

import warp as wp

from ..resources import cpu_threads
from .binaries import module_of

__all__ = ["cpu_threads", "launch", "min_rows", "preload"]

_pool: ThreadPoolExecutor | None = None
_loaded: set = set()
_MIN_CHUNK = 64


def preload(modules, device) -> None:
    """Load these Warp modules on ``device`` now, compiling those the kernel cache lacks side by side.

    Otherwise each module compiles when its first kernel launches, one after the other:
    a fresh machine's first CPU solve spent about 15 s that way, 8 s of it on the
    per-size weight solve alone. Warp compiles outside the GIL, so threads overlap the compiles
    (the longest one then sets the time); modules already in the cache just load.
    ``modules``: Python modules holding Warp code, or kernels (for a per-size kernel
    that has a module of its own). Safe to call from a thread while no other thread
    launches kernels (the command line loads them beside the CUDA context's creation).
    """
    device = wp.get_device(device)
    targets = []
    for item in modules:
        module = module_of(item)
        if (module.name, device.alias) not in _loaded and module not in targets:
            targets.append(module)
    if targets:
        # One module alone first: Warp names a CPU object after a target hash it caches on first
        # use, and when that first use fell in parallel loads, some loads took an object name
        # without the hash (a recompile in the next process, on a warm cache).
        wp.force_load(device=device, modules=targets[-1:], max_workers=0)
        if len(targets) > 1:
            wp.force_load(device=device, modules=targets[:-1], max_workers=min(len(targets) - 1, cpu_threads()))
        _loaded.update((m.name, device.alias) for m in targets)


def min_rows(row_work: int, chunk_work: int) -> int:
    """A ``min_chunk`` for :func:`launch` from the work: the rows (entries of the first
    dimension) that hold at least ``chunk_work`` units when each holds ``row_work``."""
    return max(1, -(-int(chunk_work) // max(int(row_work), 1)))


def launch(kernel, dim, inputs, device, min_chunk: int | None = None) -> None:
    """``wp.launch(kernel, dim, [offset] + inputs)``, split over CPU threads on the CPU.

    A launch is split only into chunks of at least ``min_chunk`` entries of its first
    dimension (default: 64 threads of a 1-D launch, where cheap per-vertex threads are not
    worth a pool hand-off; any row of a 2-D or 3-D one); kernels whose every thread is
    heavy (a frame's whole transform update) pass a small one, kernels with little work
    in all a larger one.
    """
    dims = (dim,) if isinstance(dim, int) else tuple(dim)
    first = dims[0]
    threads = cpu_threads()
    device = wp.get_device(device)
    if first == 0:
        return
    if min_chunk is None:
        min_chunk = _MIN_CHUNK if len(dims) == 1 else 1
    small = first < 2 * min_chunk
    # A CPU graph capture records this thread's launches only: no pool then.
    if device.is_cuda:
        # The kernel's module may set its block size (wp.launch would take the default 256).
        wp.launch(kernel, dim=dims, inputs=[0, *inputs], device=device, block_dim=kernel.module.options["block_dim"])
        return
    if threads == 1 or small or first < threads or device.is_capturing:
        wp.launch(kernel, dim=dims, inputs=[0, *inputs], device=device)
        return
    global _pool
    if _pool is None or _pool._max_workers != threads - 1:
        _pool = ThreadPoolExecutor(max_workers=threads - 1, thread_name_prefix="warpskin")
    # Compile/load once here: module loading is not something to race on.
    key = (kernel.module.name, device.alias)
    if key not in _loaded:
        wp.load_module(kernel.module, device=device)
        _loaded.add(key)
    split = (kernel.module.name, kernel.key, dims, threads)
    bounds = _bounds.get(split) or [first * c // threads for c in range(threads + 1)]
    start = time.perf_counter()
    # The pool runs all chunks but the first; this thread runs that one meanwhile.
    futures = [
        _pool.submit(_timed_launch, kernel, (bounds[c + 1] - bounds[c], *dims[1:]), [bounds[c], *inputs], device)
        for c in range(1, threads)
    ]
    try:
        first_end = _timed_launch(kernel, (bounds[1], *dims[1:]), [0, *inputs], device)
    finally:
        # Also when this thread's chunk raised (Ctrl-C lands here): the others finish first.
        other_ends = [f.result() for f in futures]
    _rebalance(split, bounds, [end - start for end in (first_end, *other_ends)])


#: Each split launch's chunk bounds, moved after every launch towards chunks that end together
#: (see :func:`_rebalance`). Keyed by kernel, dimensions and thread count; forgotten wholesale
#: beyond ``_BOUNDS_KEPT`` entries (a long batch meets many sizes).
_bounds: dict[tuple, list[int]] = {}
_BOUNDS_KEPT = 512
#: How far a launch moves its cuts towards the measured balance: half way damps one launch's
#: timing noise; in two samba solves each, a quarter left the chunks waiting longer than a half.
_DAMPING = 0.5


def _timed_launch(kernel, dim, inputs, device) -> float:
    """One chunk's launch; returns when it ended (``time.perf_counter``)."""
    wp.launch(kernel, dim=dim, inputs=inputs, device=device)
    return time.perf_counter()


def _rebalance(split: tuple, bounds: list[int], ends: list[float]) -> None:
    """Move the bounds of the next launch of ``split`` towards chunks that end at once.

    The same kernel on the same sizes costs much the same per row from one launch to the
    next (a round's weight solve, a clustering round's moments), but not the same along the
    rows: the horse's first half of vertices took 10-20% longer than its second, and its
    calling thread, which also starts first and waits on no wake-up, ended later in 36 of
    39 weight solves. Each chunk's rows move half way to the share that would have ended with
    the others at its measured rows a second (the half damps the timing noise), and chunks
    keep at least an eighth of an even share. The chunks write disjoint outputs and a thread's
    work depends only on its index, so where the bounds lie changes no result.
    """
    first, threads = bounds[-1], len(bounds) - 1
    sizes = [bounds[c + 1] - bounds[c] for c in range(threads)]
    if min(ends) <= 0.0:
        return
    speed = [sizes[c] / ends[c] for c in range(threads)]  # rows a second, the chunk's start-up included
    least = max(1, first // (8 * threads))
    for c in range(threads):
        even = first * speed[c] / sum(speed)  # the rows that would end with the others
        sizes[c] = max(least, round(sizes[c] + _DAMPING * (even - sizes[c])))
    largest = max(range(threads), key=sizes.__getitem__)
    sizes[largest] += first - sum(sizes)  # the rows there are: the largest chunk takes the rounding
    if sizes[largest] < least:
        return
    if len(_bounds) >= _BOUNDS_KEPT:
        _bounds.clear()
    cuts = [0]
    for s in sizes:
        cuts.append(cuts[-1] + s)
    _bounds[split] = cuts
