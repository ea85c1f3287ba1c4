"""Scaled and affine bone transforms per frame, from the same moments as the rigid ones.

The Gauss-Seidel pass of :mod:`.kernels_transforms` with another per-bone
fit. For bone j with the others fixed, the cross moment ``x`` (of the
residual ``q``) and the self moment ``P[j, j]`` give the weighted centroids
``p̄``, ``q̄``, the rest covariance ``C = sum w^2 (v - p̄)(v - p̄)^T`` and the
cross covariance ``K = sum w (q - w q̄)(v - p̄)^T``; with ``T = q̄ - L p̄``
the error of a linear part L is ``-2 tr(L^T K) + tr(L C L^T)`` + const.

* Scaled (mode 1): ``L = R S B^T`` with B the bone's fixed frame (its bind
  rotation) and S a positive diagonal scale in it. Alternately R by Kabsch
  on the scaled points (``R = polar(K B S)``) and the closed-form per-axis
  scale ``s_a = (R^T K B)_aa / (B^T C B)_aa``; the scales are then rounded
  to float16 (what a SkelAnimation's ``scales`` hold), R refitted for the
  rounded scales and T for both, so the file reproduces the fit exactly.
* Affine (mode 2): ``L = K C^-1`` (a flex bone: any 3x4).

Both are pulled slightly towards the previous transform where the bone's
points do not determine them (a bone on a line or a single vertex).
"""

from __future__ import annotations

import warp as wp

from ..kernels.binaries import OPTIONS
from ..kernels.launch import launch
from .kernels_transforms import closest_rotation, compose, linear_part

wp.set_module_options(OPTIONS)

SCALED = 1
AFFINE = 2


@wp.func
def half(x: wp.float64) -> wp.float64:
    """``x`` rounded to the nearest float16 (UsdSkel's half-precision scales)."""
    return wp.float64(wp.float32(wp.float16(wp.float32(x))))


@wp.func
def bone_fit(
    x: wp.mat44d, pjj: wp.mat44d, axes: wp.mat33d, previous: wp.mat44d, mode: int, inner: int,
    proximal: wp.float64, min_scale: wp.float64, max_scale: wp.float64,
) -> wp.mat44d:  # fmt: skip
    s = pjj[3, 3]
    p_bar = wp.vec3d(pjj[0, 3], pjj[1, 3], pjj[2, 3]) / s
    q_bar = wp.vec3d(x[0, 3], x[1, 3], x[2, 3]) / s
    c = linear_part(pjj) - s * wp.outer(p_bar, p_bar)
    k = linear_part(x) - s * wp.outer(q_bar, p_bar)
    l_prev = linear_part(previous)
    mu = proximal * s
    l = wp.mat33d()
    if mode == AFFINE:
        l = (k + mu * l_prev) * wp.inverse(c + mu * wp.identity(n=3, dtype=wp.float64))
    else:
        cb = wp.transpose(axes) * c * axes
        kb = k * axes
        lb = l_prev * axes  # = R S: the columns' lengths are the previous scales
        scale = wp.vec3d()
        for a in range(3):
            scale[a] = wp.clamp(wp.length(wp.vec3d(lb[0, a], lb[1, a], lb[2, a])), min_scale, max_scale)
        r_prev = lb * wp.diag(wp.cw_div(wp.vec3d(1.0, 1.0, 1.0), scale))
        r = r_prev
        for it in range(inner):
            r = closest_rotation(kb * wp.diag(scale) + mu * r_prev)
            rk = wp.transpose(r) * kb
            for a in range(3):
                scale[a] = wp.clamp((rk[a, a] + mu * scale[a]) / (cb[a, a] + mu), min_scale, max_scale)
        for a in range(3):
            scale[a] = half(scale[a])
        r = closest_rotation(kb * wp.diag(scale) + mu * r_prev)
        l = r * wp.diag(scale) * wp.transpose(axes)
    return compose(l, q_bar - l * p_bar)


@wp.kernel
def _update_bones(
    offset: int,
    frame_mom: wp.array2d(dtype=wp.mat44d),
    pair_mom: wp.array2d(dtype=wp.mat44d),
    neighbour_counts: wp.array(dtype=wp.int32),
    neighbours: wp.array2d(dtype=wp.int32),
    axes: wp.array(dtype=wp.mat33d),
    mode: int,
    sweeps: int,
    inner: int,
    proximal: wp.float64,
    min_mass: wp.float64,
    min_scale: wp.float64,
    max_scale: wp.float64,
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
                    kk = neighbours[j, n]
                    x = x - transforms[t, kk] * pair_mom[kk, j]
                transforms[t, j] = bone_fit(x, pjj, axes[j], transforms[t, j], mode, inner, proximal, min_scale,
                                            max_scale)  # fmt: skip


def update_bones(
    frame_mom, pair_mom, neighbour_counts, neighbours, axes, transforms, *, mode: int, sweeps: int = 2,
    inner: int = 4, proximal: float = 1e-6, min_mass: float = 1e-12, min_scale: float = 0.01, max_scale: float = 100.0,
) -> None:  # fmt: skip
    """Update ``transforms`` [T, B] in place: scaled (``mode=SCALED``, frames ``axes`` [B] mat33d)
    or affine (``mode=AFFINE``) bones; bones with ``sum w^2 <= min_mass`` keep theirs."""
    launch(
        _update_bones,
        dim=transforms.shape[0],
        inputs=[frame_mom, pair_mom, neighbour_counts, neighbours, axes, int(mode), int(sweeps), int(inner),
                float(proximal), float(min_mass), float(min_scale), float(max_scale), transforms],  # fmt: skip
        device=transforms.device,
        min_chunk=1,
    )
