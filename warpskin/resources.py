"""Memory a run needs, estimated and checked before anything big is allocated.

A pipeline that runs warpskin on thousands of files must get a clear error
("needs about 12 GiB on cuda:0, 3.1 GiB free"), not an out-of-memory kill
half-way through. :func:`estimate_decompose_memory` adds up what
:func:`warpskin.decompose` allocates (``problem.py``, ``clustering.py``,
``ssdr.py``, ``kernels/``) plus what writing the result takes;
:func:`check_memory` compares it with what the host and the device have free.
:func:`check_host_bytes` is the same check for the loaders, before they
allocate the frames.

The figures are deliberate over-estimates (every buffer counted as if alive
at once, plus a fixed allowance for kernel scratch): a run that passes the
check fits. ``WARPSKIN_SKIP_MEMORY_CHECK=1`` skips every check (to try a run
the estimate refuses).

:func:`cpu_threads` is the other host resource: the threads the CPU work may use
(Warp's CPU launches, the host's split/merge and input checks, through
:func:`thread_map`).

Nothing here imports Warp at module level: the loaders use the host checks.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass
from pathlib import Path

from .errors import SolveError

def cpu_threads() -> int:
    """Threads for CPU work: ``WARPSKIN_THREADS`` or the usable cores."""
    env = os.environ.get("WARPSKIN_THREADS")
    if env:
        return max(1, int(env))
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def thread_map(fn, items: list, workers: int | None = None, name: str = "warpskin") -> list:
    """``[fn(x) for x in items]``, on up to ``workers`` threads (default :func:`cpu_threads`).

    For host work that releases the GIL (numpy reductions and products): one thread
    when there is one item or one worker, else a pool for this call; the order is kept.
    """
    workers = max(1, min(len(items), cpu_threads() if workers is None else int(workers)))
    if workers == 1:
        return [fn(x) for x in items]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix=name) as pool:
        return list(pool.map(fn, items))


#: Set (to anything but "" or "0") to skip every memory check.
SKIP_ENV = "WARPSKIN_SKIP_MEMORY_CHECK"

#: Fixed allowance for what is not a warpskin buffer: kernel local memory and
#: library workspaces on CUDA, interpreter and module overhead on the host.
CUDA_OVERHEAD_BYTES = 512 << 20
HOST_OVERHEAD_BYTES = 64 << 20

_GIB = float(1 << 30)


@dataclass(frozen=True)
class MemoryEstimate:
    """Peak memory of one run, beyond the input animation already in memory.

    Attributes:
        device: the Warp device, e.g. ``"cpu"`` or ``"cuda:0"``.
        device_bytes: the solver's device arrays (on the CPU device these are host memory too).
        host_bytes: host memory the solve allocates (numpy copies, the result).
        write_bytes: host memory writing the result as USD takes (the stage in memory, TRS checks).
    """

    device: str
    device_bytes: int
    host_bytes: int
    write_bytes: int

    @property
    def is_cuda(self) -> bool:
        return self.device.startswith("cuda")

    @property
    def host_peak(self) -> int:
        """Host bytes at the worst moment: the solve (with CPU device arrays), or the write after it."""
        solve = self.host_bytes + (0 if self.is_cuda else self.device_bytes)
        return max(solve, self.write_bytes) + HOST_OVERHEAD_BYTES

    @property
    def device_peak(self) -> int:
        """Device bytes at the worst moment (0 on the CPU device: counted in :attr:`host_peak`)."""
        return self.device_bytes + CUDA_OVERHEAD_BYTES if self.is_cuda else 0


def available_host_memory() -> int | None:
    """Host memory this process can still use, in bytes; ``None`` if unknown.

    The smaller of the kernel's ``MemAvailable`` (``/proc/meminfo``; else
    free physical pages from ``os.sysconf``) and what is left under a cgroup
    memory limit (containers, batch schedulers).
    """
    found = []
    meminfo = _read_meminfo()
    if "MemAvailable" in meminfo:
        found.append(meminfo["MemAvailable"])
    else:
        try:
            found.append(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (AttributeError, ValueError, OSError):
            pass
    left = _cgroup_memory_left()
    if left is not None:
        found.append(left)
    positive = [int(v) for v in found if v is not None and v >= 0]
    return min(positive) if positive else None


def available_device_memory(device) -> int | None:
    """Free memory of a CUDA device in bytes (its total if free is unknown); ``None`` for the CPU.

    Args:
        device: a Warp device or its name (``"cuda:0"``).
    """
    import warp as wp

    dev = wp.get_device(device)
    if not dev.is_cuda:
        return None
    for name in ("free_memory", "total_memory"):
        try:
            value = int(getattr(dev, name))
        except (AttributeError, RuntimeError, TypeError, ValueError):
            continue
        if value > 0:
            return value
    return None


def _read_meminfo(path: str = "/proc/meminfo") -> dict[str, int]:
    """``/proc/meminfo`` as bytes per field (empty where there is none)."""
    values = {}
    try:
        text = Path(path).read_text()
    except OSError:
        return values
    for line in text.splitlines():
        name, _, rest = line.partition(":")
        parts = rest.split()
        if parts and parts[0].isdigit():
            scale = 1024 if len(parts) > 1 and parts[1].lower() == "kb" else 1
            values[name.strip()] = int(parts[0]) * scale
    return values


def _cgroup_memory_left(root: str = "/sys/fs/cgroup") -> int | None:
    """Bytes left under this cgroup's memory limit (v2, else v1); ``None`` without a limit."""
    base = Path(root)
    files = (("memory.max", "memory.current"), ("memory/memory.limit_in_bytes", "memory/memory.usage_in_bytes"))
    for limit_name, usage_name in files:
        try:
            limit_text = (base / limit_name).read_text().strip()
            usage = int((base / usage_name).read_text().strip())
        except (OSError, ValueError):
            continue
        if not limit_text.isdigit() or int(limit_text) >= 1 << 60:
            return None  # "max" or v1's "no limit" (a huge number)
        # Page cache counts as usage but is given back under pressure.
        stat_name = "memory.stat" if limit_name == "memory.max" else "memory/memory.stat"
        cache = 0
        try:
            for line in (base / stat_name).read_text().splitlines():
                key, _, value = line.partition(" ")
                if key in ("inactive_file", "total_inactive_file") and value.strip().isdigit():
                    cache = int(value)
                    break
        except OSError:
            pass
        return max(0, int(limit_text) - usage + cache)
    return None


# ---------------------------------------------------------------------- checks


def format_bytes(count: float) -> str:
    """``"12.3 GiB"``, ``"850 MiB"``: a size for a message."""
    if count >= 0.1 * _GIB:
        return f"{count / _GIB:.1f} GiB"
    return f"{max(count, 0) / (1 << 20):.0f} MiB"


def checks_enabled() -> bool:
    """False when ``WARPSKIN_SKIP_MEMORY_CHECK`` is set."""
    return os.environ.get(SKIP_ENV, "") in ("", "0")


def check_host_bytes(needed: int, what: str, where: str | None = None, available: int | None = None) -> None:
    """Raise :class:`SolveError` if ``needed`` bytes of host memory are not available.

    Args:
        needed: bytes about to be allocated.
        what: what they are for, e.g. ``"reading 48 frames of 8431 points"``.
        where: file or prim for the message.
        available: bytes free (default: :func:`available_host_memory`; tests pass a fake).
    """
    if not checks_enabled():
        return
    free = available_host_memory() if available is None else available
    if free is not None and needed > free:
        raise SolveError(
            f"{what} needs about {format_bytes(needed)} of host memory, {format_bytes(free)} available "
            f"(set {SKIP_ENV}=1 to try anyway)",
            where,
        )


def check_memory(
    estimate: MemoryEstimate,
    where: str | None = None,
    *,
    host_available: int | None = None,
    device_available: int | None = None,
) -> None:
    """Raise :class:`SolveError` when a run will not fit, before it allocates anything.

    Args:
        estimate: from :func:`estimate_decompose_memory`.
        where: file or prim for the message.
        host_available: bytes free on the host (default: :func:`available_host_memory`).
        device_available: bytes free on the CUDA device (default: :func:`available_device_memory`).

    Raises:
        SolveError: "the decomposition needs about X GiB on cuda:0, Y GiB free (where)".
    """
    if not checks_enabled():
        return
    if estimate.is_cuda:
        free = available_device_memory(estimate.device) if device_available is None else device_available
        if free is not None and estimate.device_peak > free:
            raise SolveError(
                f"the decomposition needs about {format_bytes(estimate.device_peak)} on {estimate.device}, "
                f"{format_bytes(free)} free (use fewer frames or vertices, or another GPU)",
                where,
            )
    free = available_host_memory() if host_available is None else host_available
    if free is not None and estimate.host_peak > free:
        on = "on the host" if estimate.is_cuda else "on the host (cpu device)"
        raise SolveError(
            f"the decomposition needs about {format_bytes(estimate.host_peak)} {on}, "
            f"{format_bytes(free)} available (use fewer frames or vertices, or set {SKIP_ENV}=1 to try anyway)",
            where,
        )


@contextlib.contextmanager
def address_space_limit(extra_bytes: int | None = None):
    """Cap this process's virtual memory inside the block (POSIX ``RLIMIT_AS``).

    A damaged file can make a reader allocate far more than the machine has
    (a crate ``.usdc`` whose field count is garbage asks OpenUSD for tens of
    GiB, value-initialised, so the kernel's OOM killer ends the process
    without a word). Under the cap such an allocation fails at once instead
    (``std::bad_alloc``, which OpenUSD reports as an error, or
    :class:`MemoryError`), and the loader's error says so.

    The cap applies to every thread of the process: use it only in a process
    warpskin owns (the CLI), around work that runs nothing else. It is
    restored on exit; it is skipped where ``resource`` or ``/proc`` is
    missing, or when ``WARPSKIN_SKIP_MEMORY_CHECK`` is set.

    Args:
        extra_bytes: address space allowed on top of what is mapped now.
            Default: 90% of :func:`available_host_memory` (at least 1 GiB,
            which imports and thread stacks need): everything under the cap
            can be touched without the OOM killer stepping in.
    """
    try:
        import resource
    except ImportError:  # not POSIX
        yield
        return
    used = _mapped_bytes()
    if extra_bytes is None:
        free = available_host_memory()
        extra_bytes = None if free is None else max(int(0.9 * free), 1 << 30)
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    if used is None or extra_bytes is None or not checks_enabled():
        yield
        return
    limit = used + int(extra_bytes)
    if hard != resource.RLIM_INFINITY:
        limit = min(limit, hard)
    if soft != resource.RLIM_INFINITY and soft <= limit:
        yield  # already capped at least as tightly
        return
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


def _mapped_bytes() -> int | None:
    """This process's virtual memory size (``/proc/self/statm``), or ``None``."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[0])
        return pages * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError, AttributeError):
        return None
