"""Warp start-up and device choice, in one place."""

from __future__ import annotations

import os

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
