"""Compile every kernel ahead of time: :func:`warmup`.

Warp compiles a module's kernels the first time they run on a device and
keeps the binaries in its kernel cache (``~/.cache/warp``, or
``WARP_CACHE_PATH``). A fresh machine or container pays those compiles in its
first solve. ``warpskin warmup`` pays them ahead, once, at install or image
build time: it runs every part of warpskin on a tiny synthetic rig, on each
device asked for, so that every module (and every per-size kernel the usual
options need) is built into the cache. A later process on a machine with the
same cache compiles nothing; anything new still compiles as usual.
"""

from __future__ import annotations

import time
from collections.abc import Sequence


def warmup(devices: Sequence[str] = ("cpu",), *, max_influences: Sequence[int] = (4,)) -> dict:
    """Build the kernels of every solver into Warp's kernel cache.

    Args:
        devices: Warp devices to build for (``"cpu"``, ``"cuda:0"``, ...).
        max_influences: the K values to build the weight solve for (its
            kernels are made per size).

    Returns:
        ``{device: seconds}`` spent on each device.
    """
    from . import synthetic
    from .compression import compress, kernels_reduce, kernels_twolayer, reduce_weights
    from .device import init_warp
    from .kernels import common
    from .kernels.launch import preload
    from .skeleton import extract_skeleton
    from .ssdr import decompose
    from .ssdr import (kernels_bonemodels, kernels_clustering, kernels_correctives, kernels_moments,
                       kernels_smoothness, kernels_subspace, kernels_transforms, kernels_weights)  # fmt: skip

    anim, truth, _ = synthetic.tube(frames=8, seed=0)
    seconds = {}
    for device in devices:
        dev = init_warp(device)
        start = time.perf_counter()
        # Every module at once (side by side on the CPU); the runs below add the per-size kernels.
        preload([*(kernels_weights.weight_kernel(k) for k in max_influences), kernels_transforms, kernels_subspace,
                 kernels_bonemodels, common, kernels_moments, kernels_twolayer, kernels_clustering, kernels_correctives,
                 kernels_smoothness, kernels_reduce], dev)  # fmt: skip
        for k in max_influences:
            # Sizes that take both the one-thread-per-bone and the chunked paths of the moments.
            decompose(anim, 4, max_influences=k, iterations=2, device=device)
            decompose(anim, 4, max_influences=k, iterations=2, device=device, fast_init=True)
            extract_skeleton(anim, 6, max_influences=k, iterations=3, device=device)
        reduce_weights(truth, 1, device=device)  # the reduction's solve and subset search
        faces = (anim.face_counts, anim.face_indices)
        compress(truth, 2, faces=faces, iterations=2, device=device)
        seconds[str(dev)] = time.perf_counter() - start
    return seconds
