"""Per-frame bounds of a skinned mesh: what the SkelRoot's time-sampled extent holds.

A thread takes a frame and a block of vertices, skins them in float64 (as
:func:`~warpskin.kernels.common.skin_point` plays them) and keeps their
componentwise min and max; the host reduces the blocks. Min and max do not
depend on the order, so the bounds do not depend on the split either.

The writer (:mod:`warpskin.io.usd_write`) computes the same bounds with numpy
when it is handed none: 5.3 s for a 100k-vertex, 300-frame rig on 2 cores,
against this pass's 0.6 s (benchmarks/results/cpu_oneoffs_s27/bounds_ab.py).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .binaries import OPTIONS
from .common import skin_point
from .launch import launch

wp.set_module_options(OPTIONS)

#: Vertices a thread reduces (a frame's blocks are a launch's second dimension).
BLOCK = 4096


@wp.kernel
def _bounds_blocks(
    offset: int,
    rest: wp.array(dtype=wp.vec3d),
    indices: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float64),
    transforms: wp.array2d(dtype=wp.mat44d),
    block: int,
    low: wp.array2d(dtype=wp.vec3d),
    high: wp.array2d(dtype=wp.vec3d),
):
    t, blk = wp.tid()
    t += offset
    first = blk * block
    last = wp.min(rest.shape[0], first + block)
    p = skin_point(rest, indices, weights, transforms, t, first)
    lo = p
    hi = p
    for i in range(first + 1, last):
        p = skin_point(rest, indices, weights, transforms, t, i)
        lo = wp.min(lo, p)
        hi = wp.max(hi, p)
    low[t, blk] = lo
    high[t, blk] = hi


def frame_bounds(rest, indices, weights, transforms, device="cpu", block: int = BLOCK) -> np.ndarray:
    """Axis-aligned bounds [(min), (max)] of every frame's K-sparse LBS, float32 [T, 2, 3].

    Args:
        rest: rest points [N, 3], float64 (numpy).
        indices: [N, K] int32; a slot with weight 0 may hold any bone.
        weights: [N, K] float64.
        transforms: [T, B, 4, 4] float64 skinning transforms.
        device: where to skin (the job's device).
    """
    t_count, n = int(transforms.shape[0]), int(rest.shape[0])
    if n == 0 or t_count == 0:
        return np.zeros((t_count, 2, 3), np.float32)
    blocks = (n + block - 1) // block
    with wp.ScopedDevice(device):
        low = wp.empty((t_count, blocks), dtype=wp.vec3d)
        high = wp.empty((t_count, blocks), dtype=wp.vec3d)
        inputs = [
            wp.array(np.ascontiguousarray(rest, dtype=np.float64), dtype=wp.vec3d),
            wp.array(np.ascontiguousarray(indices, dtype=np.int32), dtype=wp.int32),
            wp.array(np.ascontiguousarray(weights, dtype=np.float64), dtype=wp.float64),
            wp.array(np.ascontiguousarray(transforms, dtype=np.float64), dtype=wp.mat44d),
            int(block), low, high,
        ]  # fmt: skip
        launch(_bounds_blocks, dim=(t_count, blocks), inputs=inputs, device=wp.get_device(device), min_chunk=1)
        out = np.empty((t_count, 2, 3), np.float32)
        out[:, 0] = low.numpy().min(axis=1)
        out[:, 1] = high.numpy().max(axis=1)
    return out
