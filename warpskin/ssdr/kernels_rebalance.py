"""Kernels of a split/merge event's splits: every split's rigid 2-means at once.

A split works on ``M`` member slots, split ``s`` owning slots
``starts[s] .. starts[s+1]``; slot ``m`` is vertex ``members[m]`` with rest
point ``points[m]``. Each split has two bones over the frames, ``keep[s, t]``
and ``fresh[s, t]`` (the freed bone's), and a 0/1 ``group`` per slot (1: the split-off half).
A thread reads only its own split's slots, so a split's result does not
depend on the other splits of the launch.
"""

import warp as wp

from ..kernels.binaries import OPTIONS
from .kernels_transforms import rigid_from_moments

wp.set_module_options(OPTIONS)


@wp.func
def _half_moments(
    t: int, lo: int, hi: int, side: int,
    members: wp.array(dtype=wp.int32), points: wp.array(dtype=wp.vec3d), group: wp.array(dtype=wp.int32),
    frames: wp.array2d(dtype=wp.vec3),
):  # fmt: skip
    """Frame t's moments of the slots ``lo..hi`` whose group is ``side``, in the form
    :func:`~warpskin.ssdr.kernels_transforms.rigid_from_moments` takes: the cross
    moment ``sum q [p; 1]^T`` (rows 0-2) and the self moment ``sum [p; 1][p; 1]^T``."""
    x = wp.mat44d()
    pp = wp.mat44d()
    for m in range(lo, hi):
        if group[m] == side:
            p = points[m]
            q = wp.vec3d(frames[t, members[m]])
            ph = wp.vec4d(p[0], p[1], p[2], wp.float64(1.0))
            x += wp.outer(wp.vec4d(q[0], q[1], q[2], wp.float64(0.0)), ph)
            pp += wp.outer(ph, ph)
    return x, pp


@wp.kernel
def _fit_halves(
    offset: int,
    starts: wp.array(dtype=wp.int32),
    members: wp.array(dtype=wp.int32),
    points: wp.array(dtype=wp.vec3d),
    group: wp.array(dtype=wp.int32),
    frames: wp.array2d(dtype=wp.vec3),
    refit: wp.array(dtype=wp.int32),
    keep: wp.array2d(dtype=wp.mat44d),
    fresh: wp.array2d(dtype=wp.mat44d),
):
    """Kabsch at frame t for split s: ``fresh`` on its group-1 slots; ``keep`` on its group-0
    slots too where ``refit[s]`` is 2 (1: ``fresh`` only; 0: the split is settled)."""
    t, s = wp.tid()
    t += offset
    mode = refit[s]
    if mode == 0:
        return
    lo, hi = starts[s], starts[s + 1]
    x, pp = _half_moments(t, lo, hi, 1, members, points, group, frames)
    if pp[3, 3] > wp.float64(0.0):
        fresh[s, t] = rigid_from_moments(x, pp, fresh[s, t], wp.float64(0.0))
    if mode == 2:
        x, pp = _half_moments(t, lo, hi, 0, members, points, group, frames)
        if pp[3, 3] > wp.float64(0.0):
            keep[s, t] = rigid_from_moments(x, pp, keep[s, t], wp.float64(0.0))


@wp.kernel
def _slot_errors(
    offset: int,
    split_of: wp.array(dtype=wp.int32),
    members: wp.array(dtype=wp.int32),
    points: wp.array(dtype=wp.vec3d),
    frames: wp.array2d(dtype=wp.vec3),
    keep: wp.array2d(dtype=wp.mat44d),
    fresh: wp.array2d(dtype=wp.mat44d),
    keep_err: wp.array(dtype=wp.float64),
    fresh_err: wp.array(dtype=wp.float64),
):
    """Slot m's squared error over all frames under its split's two bones."""
    m = wp.tid() + offset
    s = split_of[m]
    v = members[m]
    ph = wp.vec4d(points[m][0], points[m][1], points[m][2], wp.float64(1.0))
    ek = wp.float64(0.0)
    en = wp.float64(0.0)
    for t in range(frames.shape[0]):
        f = wp.vec3d(frames[t, v])
        q = wp.vec4d(f[0], f[1], f[2], wp.float64(1.0))
        dk = keep[s, t] * ph - q
        dn = fresh[s, t] * ph - q
        ek += wp.dot(dk, dk)
        en += wp.dot(dn, dn)
    keep_err[m] = ek
    fresh_err[m] = en
