"""Linear blend skinning and its error against reference poses."""

from __future__ import annotations

import numpy as np
import warp as wp

from .launch import launch

wp.set_module_options({"enable_backward": False})


@wp.func
def skin_point(
    rest: wp.array(dtype=wp.vec3d),
    indices: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float64),
    transforms: wp.array2d(dtype=wp.mat44d),
    t: int,
    i: int,
) -> wp.vec3d:
    v = rest[i]
    p = wp.vec3d()
    for s in range(indices.shape[1]):
        w = weights[i, s]
        if w != wp.float64(0.0):
            p += w * wp.transform_point(transforms[t, indices[i, s]], v)
    return p


@wp.kernel
def _skin_sparse(
    offset: int,
    rest: wp.array(dtype=wp.vec3d),
    indices: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float64),
    transforms: wp.array2d(dtype=wp.mat44d),
    out: wp.array2d(dtype=wp.vec3),
):
    t, i = wp.tid()
    t += offset
    out[t, i] = wp.vec3(skin_point(rest, indices, weights, transforms, t, i))


@wp.kernel
def _skin_error_blocks(
    offset: int,
    frames: wp.array2d(dtype=wp.vec3),
    rest: wp.array(dtype=wp.vec3d),
    indices: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float64),
    transforms: wp.array2d(dtype=wp.mat44d),
    block: int,
    sq_sum: wp.array2d(dtype=wp.float64),
    sq_max: wp.array2d(dtype=wp.float64),
):
    # Partial sums over fixed vertex blocks: deterministic, no atomics.
    t, blk = wp.tid()
    t += offset
    n = rest.shape[0]
    acc = wp.float64(0.0)
    mx = wp.float64(0.0)
    for i in range(blk * block, wp.min(n, (blk + 1) * block)):
        d = wp.vec3d(frames[t, i]) - skin_point(rest, indices, weights, transforms, t, i)
        e = wp.dot(d, d)
        acc += e
        mx = wp.max(mx, e)
    sq_sum[t, blk] = acc
    sq_max[t, blk] = mx


def skin_sparse(rest, indices, weights, transforms, out=None):
    """K-sparse LBS of every frame: out [T, N] vec3 (float32)."""
    t_count = transforms.shape[0]
    n = rest.shape[0]
    if out is None:
        out = wp.empty((t_count, n), dtype=wp.vec3, device=rest.device)
    launch(_skin_sparse, dim=(t_count, n), inputs=[rest, indices, weights, transforms, out], device=rest.device)
    return out


def skin_errors(frames, rest, indices, weights, transforms, block: int = 4096):
    """Per-frame sum and max of squared vertex errors, as numpy arrays [T]."""
    t_count = frames.shape[0]
    n = rest.shape[0]
    if n == 0:
        return np.zeros(t_count), np.zeros(t_count)
    blocks = (n + block - 1) // block
    sq_sum = wp.empty((t_count, blocks), dtype=wp.float64, device=rest.device)
    sq_max = wp.empty((t_count, blocks), dtype=wp.float64, device=rest.device)
    launch(
        _skin_error_blocks,
        dim=(t_count, blocks),
        inputs=[frames, rest, indices, weights, transforms, block, sq_sum, sq_max],
        device=rest.device,
    )
    return sq_sum.numpy().sum(axis=1), sq_max.numpy().max(axis=1)
