"""What the written model plays, measured for the jobs: each frame's bounds and world-space errors.

A thread takes a frame and a block of vertices and skins them in float64 (as
:func:`~warpskin.kernels.common.skin_point` plays them); the host reduces the
blocks in a fixed order, so the results do not depend on the split.

* :func:`frame_bounds`: the skinned mesh's bounds per frame (the SkelRoot's
  extent). The writer (:mod:`warpskin.io.usd_write`) computes them with numpy
  when it is handed none: 5.3 s for a 100k-vertex, 300-frame rig on 2 cores,
  against this pass's 0.6 s (benchmarks/results/cpu_oneoffs_s27/bounds_ab.py).
* :func:`world_errors`: per frame, the squared error of the skinning (with
  corrective shapes, as UsdSkel applies them) against the frames, taken to
  world space by the transforms above the SkelRoot; what
  :func:`warpskin.metrics.world_report` measures of a production solve.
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


def _skinning_arrays(rest, indices, weights, transforms) -> list:
    """A numpy skinning as the passes' first four arguments, on the current device."""
    return [
        wp.array(np.ascontiguousarray(rest, dtype=np.float64), dtype=wp.vec3d),
        wp.array(np.ascontiguousarray(indices, dtype=np.int32), dtype=wp.int32),
        wp.array(np.ascontiguousarray(weights, dtype=np.float64), dtype=wp.float64),
        wp.array(np.ascontiguousarray(transforms, dtype=np.float64), dtype=wp.mat44d),
    ]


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
            *_skinning_arrays(rest, indices, weights, transforms),
            int(block), low, high,
        ]  # fmt: skip
        launch(_bounds_blocks, dim=(t_count, blocks), inputs=inputs, device=wp.get_device(device), min_chunk=1)
        out = np.empty((t_count, 2, 3), np.float32)
        out[:, 0] = low.numpy().min(axis=1)
        out[:, 1] = high.numpy().max(axis=1)
    return out


@wp.kernel
def _world_error_blocks(
    offset: int,
    rest: wp.array(dtype=wp.vec3d),
    indices: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float64),
    transforms: wp.array2d(dtype=wp.mat44d),
    frames: wp.array2d(dtype=wp.vec3),
    to_world: wp.array(dtype=wp.mat33d),
    shape_weights: wp.array2d(dtype=wp.float64),
    shape_offsets: wp.array2d(dtype=wp.vec3d),
    block: int,
    sq_sum: wp.array2d(dtype=wp.float64),
    sq_max: wp.array2d(dtype=wp.float64),
):
    t, blk = wp.tid()
    t += offset
    rotate = to_world[t]
    acc = wp.float64(0.0)
    mx = wp.float64(0.0)
    for i in range(blk * block, wp.min(rest.shape[0], (blk + 1) * block)):
        v = rest[i]
        for s in range(shape_offsets.shape[0]):  # corrective shapes: rest-space offsets, before skinning
            v = v + shape_weights[t, s] * shape_offsets[s, i]
        vh = wp.vec4d(v[0], v[1], v[2], wp.float64(1.0))
        p = wp.vec3d()
        for k in range(indices.shape[1]):
            w = weights[i, k]
            if w != wp.float64(0.0):
                q = transforms[t, indices[i, k]] * vh
                p += w * wp.vec3d(q[0], q[1], q[2])
        d = rotate * (p - wp.vec3d(frames[t, i]))
        e = wp.dot(d, d)
        acc += e
        mx = wp.max(mx, e)
    sq_sum[t, blk] = acc
    sq_max[t, blk] = mx


def world_errors(rest, indices, weights, transforms, frames, to_world=None, shapes=None, device="cpu",
                 block: int = BLOCK) -> tuple[np.ndarray, float]:  # fmt: skip
    """Per frame, the sum of squared vertex errors of the skinning in world space, and the
    largest vertex error (a distance) over all frames.

    Args:
        rest, indices, weights, transforms: the skinning, as :func:`frame_bounds` takes it.
        frames: [T, N, 3] float32, the animation's frames (the space the skinning fits).
        to_world: [T, 4, 4] that space to world (its 3x3 part turns the errors), or None.
        shapes: (weights [T, R], offsets [R, N, 3]) corrective shapes added to the rest
            points before skinning, or None.
        device: where to skin (the job's device).

    Returns:
        (float64 [T], float): what :func:`warpskin.metrics.stats_from_sums` takes.
    """
    t_count, n = int(transforms.shape[0]), int(rest.shape[0])
    if n == 0 or t_count == 0:
        return np.zeros(t_count), 0.0
    blocks = (n + block - 1) // block
    turn = np.tile(np.eye(3), (t_count, 1, 1)) if to_world is None else np.asarray(to_world)[:, :3, :3]
    shape_weights, shape_offsets = (np.zeros((t_count, 0)), np.zeros((0, n, 3))) if shapes is None else shapes
    with wp.ScopedDevice(device):
        sq_sum = wp.empty((t_count, blocks), dtype=wp.float64)
        sq_max = wp.empty((t_count, blocks), dtype=wp.float64)
        inputs = [
            *_skinning_arrays(rest, indices, weights, transforms),
            # float32, as MeshAnimation holds them; on the CPU the array is the animation's own memory
            wp.array(np.ascontiguousarray(frames, dtype=np.float32), dtype=wp.vec3, copy=False),
            wp.array(np.ascontiguousarray(turn, dtype=np.float64), dtype=wp.mat33d),
            wp.array(np.ascontiguousarray(shape_weights, dtype=np.float64).reshape(t_count, -1), dtype=wp.float64),
            wp.array(np.ascontiguousarray(shape_offsets, dtype=np.float64).reshape(-1, n, 3), dtype=wp.vec3d),
            int(block), sq_sum, sq_max,
        ]  # fmt: skip
        launch(_world_error_blocks, dim=(t_count, blocks), inputs=inputs, device=wp.get_device(device), min_chunk=1)
        squared = sq_sum.numpy().sum(axis=1)
        worst = float(np.sqrt(sq_max.numpy().max()))
    return squared, worst


def world_errors_of(result, device="cpu") -> tuple[np.ndarray, float]:
    """:func:`world_errors` of a decomposition: its skinning and corrective shapes against its
    animation's frames, through the animation's ``to_world``."""
    anim, s, shapes = result.animation, result.skinning, getattr(result, "correctives", None)
    return world_errors(s.rest, s.indices, s.weights, s.transforms, anim.frames, to_world=anim.to_world,
                        shapes=None if shapes is None else (shapes.weights, shapes.offsets), device=device)  # fmt: skip
