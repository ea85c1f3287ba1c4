"""Rigid bone transforms per frame: Gauss-Seidel weighted absolute orientation.

For frame t and bone j, with the other bones fixed, the best rigid ``[R | T]``
fits ``w_ij M ṽ_i`` to the residual ``q_i = v'_ti - sum_{k != j} w_ik M_tk ṽ_i``
(Kabsch on weighted points). Its sums come from the moment tables:
``sum_i w_ij q_i ṽ_i^T = Y[t, j] - sum_{k != j} M_tk P[k, j]`` and ``P[j, j]``,
so the update costs O(B * neighbours) per frame, whatever the vertex count.
Frames are independent: one thread each.
"""

from __future__ import annotations

import warp as wp

from .launch import launch

wp.set_module_options({"enable_backward": False})


@wp.func
def rigid_from_moments(x: wp.mat44d, pjj: wp.mat44d, previous: wp.mat44d, proximal: wp.float64) -> wp.mat44d:
    """Best rigid transform from the cross moment ``x`` (3x4 in rows 0-2) and self moment ``pjj``."""
    s = pjj[3, 3]
    p_bar = wp.vec3d(pjj[0, 3], pjj[1, 3], pjj[2, 3]) / s
    q_bar = wp.vec3d(x[0, 3], x[1, 3], x[2, 3]) / s
    r_prev = wp.mat33d(
        previous[0, 0], previous[0, 1], previous[0, 2],
        previous[1, 0], previous[1, 1], previous[1, 2],
        previous[2, 0], previous[2, 1], previous[2, 2],
    )
    h = wp.mat33d(
        x[0, 0], x[0, 1], x[0, 2],
        x[1, 0], x[1, 1], x[1, 2],
        x[2, 0], x[2, 1], x[2, 2],
    ) - s * wp.outer(q_bar, p_bar)
    # A small pull towards the previous rotation picks it among the equally good
    # ones when the points are degenerate (one vertex, or all on a line).
    h = h + (proximal * s) * r_prev
    u = wp.mat33d()
    sigma = wp.vec3d()
    v = wp.mat33d()
    wp.svd3(h, u, sigma, v)
    r = u * wp.transpose(v)
    if wp.determinant(r) < wp.float64(0.0):
        # Reflection: flip the axis of the smallest singular value.
        m = int(0)
        if sigma[1] < sigma[m]:
            m = 1
        if sigma[2] < sigma[m]:
            m = 2
        for row in range(3):
            u[row, m] = -u[row, m]
        r = u * wp.transpose(v)
    tr = q_bar - r * p_bar
    return wp.mat44d(
        r[0, 0], r[0, 1], r[0, 2], tr[0],
        r[1, 0], r[1, 1], r[1, 2], tr[1],
        r[2, 0], r[2, 1], r[2, 2], tr[2],
        wp.float64(0.0), wp.float64(0.0), wp.float64(0.0), wp.float64(1.0),
    )


@wp.kernel
def _update_transforms(
    offset: int,
    frame_mom: wp.array2d(dtype=wp.mat44d),
    pair_mom: wp.array2d(dtype=wp.mat44d),
    neighbour_counts: wp.array(dtype=wp.int32),
    neighbours: wp.array2d(dtype=wp.int32),
    sweeps: int,
    proximal: wp.float64,
    min_mass: wp.float64,
    transforms: wp.array2d(dtype=wp.mat44d),
):
    t = wp.tid() + offset
    bone_count = frame_mom.shape[1]
    for sweep in range(sweeps):
        for j in range(bone_count):
            pjj = pair_mom[j, j]
            if pjj[3, 3] > min_mass:
                x = frame_mom[t, j]
                for n in range(neighbour_counts[j]):
                    k = neighbours[j, n]
                    x = x - transforms[t, k] * pair_mom[k, j]
                transforms[t, j] = rigid_from_moments(x, pjj, transforms[t, j], proximal)


def update_transforms(
    frame_mom: wp.array,
    pair_mom: wp.array,
    neighbour_counts: wp.array,
    neighbours: wp.array,
    transforms: wp.array,
    sweeps: int = 1,
    proximal: float = 1e-7,
    min_mass: float = 1e-12,
) -> wp.array:
    """Update ``transforms`` [T, B] in place; bones with ``sum w^2 <= min_mass`` keep theirs."""
    launch(
        _update_transforms,
        dim=transforms.shape[0],
        inputs=[frame_mom, pair_mom, neighbour_counts, neighbours, sweeps, proximal, min_mass, transforms],
        device=transforms.device,
    )
    return transforms
