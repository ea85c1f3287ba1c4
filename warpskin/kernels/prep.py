"""Put an animation on the device in normalised units."""

from __future__ import annotations

import warp as wp

from .launch import launch

wp.set_module_options({"enable_backward": False})


@wp.kernel
def _normalise(points: wp.array2d(dtype=wp.vec3), center: wp.vec3, inv_scale: float):
    t, i = wp.tid()
    points[t, i] = (points[t, i] - center) * inv_scale


@wp.kernel
def _trajectory_norms(offset: int, frames: wp.array2d(dtype=wp.vec3), out: wp.array(dtype=wp.float64)):
    i = wp.tid() + offset
    acc = wp.float64(0.0)
    for t in range(frames.shape[0]):
        p = wp.vec3d(frames[t, i])
        acc += wp.dot(p, p)
    out[i] = acc


def normalise_in_place(points, center, inv_scale: float):
    """``points <- (points - center) * inv_scale`` for a [T, N] vec3 array."""
    wp.launch(_normalise, dim=points.shape, inputs=[points, wp.vec3(*center), float(inv_scale)], device=points.device)


def trajectory_norms(frames, out=None):
    """``sum_t |v'_ti|^2`` per vertex, float64 [N]."""
    if out is None:
        out = wp.empty(frames.shape[1], dtype=wp.float64, device=frames.device)
    launch(_trajectory_norms, dim=frames.shape[1], inputs=[frames, out], device=frames.device)
    return out
