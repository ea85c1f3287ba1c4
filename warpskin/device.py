"""Warp start-up and device choice, in one place."""

from __future__ import annotations

import contextlib
import os
import queue
import threading

from .errors import InputError
from .stderr import silenced_stderr


def init_warp(device: str = "cpu"):
    """Initialise Warp quietly and return the device, or raise :class:`InputError`.

    Args:
        device: ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.
    """
    import warp as wp

    from .kernels.binaries import seed_cache

    debug = bool(os.environ.get("WARPSKIN_DEBUG"))
    if not debug:
        wp.config.log_level = wp.LOG_ERROR
    with silenced_stderr(not debug):
        wp.init()
    seed_cache()  # the shipped kernels, where Warp's cache lacks them
    name = str(device)
    if name.startswith("cuda"):
        if not wp.is_cuda_available():
            raise InputError(f"--device {name} asked for, but no CUDA GPU is available; use --device cpu")
        if name == "cuda":
            name = "cuda:0"
        try:
            return wp.get_device(name)
        except (RuntimeError, ValueError):
            raise InputError(f"no such CUDA device: {name} ({wp.get_cuda_device_count()} available)") from None
    if name != "cpu":
        raise InputError(f"unknown device {name!r}: use cpu or cuda:N")
    return wp.get_device("cpu")


@contextlib.contextmanager
def context_beside(device, modules=None):
    """Get ``device`` ready on a thread while the block runs: its CUDA context, then the
    kernel modules loaded on it (see :func:`warpskin.kernels.launch.preload`); waits for both at exit.

    Warp creates a device's context at its first use, which on the H100 is the solve's
    first allocation: 0.23-0.33 s of driver start-up (benchmarks/first_solve.py) inside the
    solve; a module then loads at its first launch (hashing its kernels, Python work, and
    loading its binary, the driver's). The driver calls run outside the GIL, so imports in
    the block go on meanwhile. ``modules``: a callable returning what to load, called here
    once the thread has started (building a per-size kernel is Python work too, which then
    overlaps the driver's). A failure on the thread is left to the first use, which raises
    it. On the CPU only the modules (compiled outside the GIL where the cache lacks them).
    """
    if not getattr(device, "is_cuda", False) and modules is None:
        yield
        return
    handoff: queue.SimpleQueue = queue.SimpleQueue()

    def ready():
        with contextlib.suppress(Exception):
            if device.is_cuda:
                device.context
        wanted = handoff.get()
        if wanted:
            with contextlib.suppress(Exception):
                from .kernels.launch import preload

                preload(wanted, device)

    thread = threading.Thread(target=ready, name="warpskin-device", daemon=True)
    thread.start()
    try:
        wanted = modules() if modules is not None else ()
    except BaseException:
        handoff.put(())
        thread.join()
        raise
    handoff.put(wanted)
    try:
        yield
    finally:
        thread.join()
