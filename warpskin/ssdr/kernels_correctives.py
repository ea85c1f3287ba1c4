"""Rest-space offsets: corrective blend shapes, and the fitted rest pose.

UsdSkel applies blend shape offsets to the rest points before skinning, so a
rest-space offset ``delta`` of vertex i moves its skinned point by
``A_ti delta`` with ``A_ti = sum_j w_ij R_tj`` (the blended linear part).
:func:`pull_back` gives, per frame and vertex, the LBS residual
``r_ti = v'_ti - LBS_ti`` and the rest-space offset that removes it,
``e_ti = A_ti^-1 r_ti``; :func:`corrected_errors` gives the squared error of
the skinning with per-frame rest offsets. One thread per (frame, vertex).

:func:`fit_rest` is the one offset shared by every frame: the rest point that
the vertex's blended bones carry closest to its trajectory, ``min_p sum_t
|A_ti p + b_ti - v'_ti|^2`` (``b_ti`` the blended translation), pulled gently
towards the input's rest point. One thread per vertex, over its frames.
"""

from __future__ import annotations

import warp as wp

from ..kernels.binaries import OPTIONS
from ..kernels.common import skin_point
from ..kernels.launch import launch
from .kernels_moments import transform_gram
from .kernels_transforms import linear_part

wp.set_module_options(OPTIONS)


@wp.func
def blended_linear(
    indices: wp.array2d(dtype=wp.int32), weights: wp.array2d(dtype=wp.float64),
    transforms: wp.array2d(dtype=wp.mat44d), t: int, i: int,
) -> wp.mat33d:  # fmt: skip
    """``sum_s w_is L_t,idx_is``: the blended linear part of vertex i's bones at frame t."""
    a = wp.mat33d()
    for s in range(indices.shape[1]):
        w = weights[i, s]
        if w != wp.float64(0.0):
            a += w * linear_part(transforms[t, indices[i, s]])
    return a


@wp.kernel
def _pull_back(
    offset: int,
    frames: wp.array2d(dtype=wp.vec3),
    rest: wp.array(dtype=wp.vec3d),
    indices: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float64),
    transforms: wp.array2d(dtype=wp.mat44d),
    ridge: wp.float64,
    residual: wp.array2d(dtype=wp.vec3d),
    pulled: wp.array2d(dtype=wp.vec3d),
):
    t, i = wp.tid()
    t += offset
    r = wp.vec3d(frames[t, i]) - skin_point(rest, indices, weights, transforms, t, i)
    residual[t, i] = r
    a = blended_linear(indices, weights, transforms, t, i)
    # Blended rotations that nearly cancel (opposite twists at 50/50) make A
    # singular: there the least-squares offset (A^T A + ridge I)^-1 A^T r.
    if wp.abs(wp.determinant(a)) > wp.float64(1e-6):
        pulled[t, i] = wp.inverse(a) * r
    else:
        at = wp.transpose(a)
        pulled[t, i] = wp.inverse(at * a + ridge * wp.identity(n=3, dtype=wp.float64)) * (at * r)


@wp.kernel
def _corrected_errors(
    offset: int,
    frames: wp.array2d(dtype=wp.vec3),
    rest: wp.array(dtype=wp.vec3d),
    indices: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float64),
    transforms: wp.array2d(dtype=wp.mat44d),
    deltas: wp.array2d(dtype=wp.vec3d),
    squared: wp.array2d(dtype=wp.float64),
):
    t, i = wp.tid()
    t += offset
    v = rest[i] + deltas[t, i]
    p = wp.vec3d()
    for s in range(indices.shape[1]):
        w = weights[i, s]
        if w != wp.float64(0.0):
            p += w * wp.transform_point(transforms[t, indices[i, s]], v)
    d = wp.vec3d(frames[t, i]) - p
    squared[t, i] = wp.dot(d, d)


@wp.kernel
def _fit_rest(
    offset: int,
    frames: wp.array2d(dtype=wp.vec3),
    prior: wp.array(dtype=wp.vec3d),
    indices: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float64),
    transforms: wp.array2d(dtype=wp.mat44d),
    gram: wp.array2d(dtype=wp.mat44d),
    pull: wp.float64,
    rhs: wp.array(dtype=wp.vec3d),
    use_rhs: int,
    rest: wp.array(dtype=wp.vec3d),
):
    i = wp.tid() + offset
    k_count = indices.shape[1]
    # sum_t A^T A and sum_t A^T b from the transform Gram (Q_jk = sum_t M_tj^T M_tk): only
    # sum_t A^T v' needs the frames, 9 multiply-adds a frame and bone (or comes as ``rhs``).
    ata = wp.mat33d()
    atb = wp.vec3d()
    for s in range(k_count):
        ws = weights[i, s]
        if ws != wp.float64(0.0):
            for u in range(k_count):
                wu = weights[i, u]
                if wu != wp.float64(0.0):
                    q = gram[indices[i, s], indices[i, u]]
                    c = ws * wu
                    ata += c * linear_part(q)
                    atb += c * wp.vec3d(q[0, 3], q[1, 3], q[2, 3])
    atv = wp.vec3d()
    frame_count = frames.shape[0]
    if use_rhs != 0:
        atv = rhs[i]
        frame_count = 0
    for t in range(frame_count):
        v = wp.vec3d(frames[t, i])
        for s in range(k_count):
            ws = weights[i, s]
            if ws != wp.float64(0.0):
                m = transforms[t, indices[i, s]]
                atv += ws * wp.vec3d(
                    m[0, 0] * v[0] + m[1, 0] * v[1] + m[2, 0] * v[2],
                    m[0, 1] * v[0] + m[1, 1] * v[1] + m[2, 1] * v[2],
                    m[0, 2] * v[0] + m[1, 2] * v[1] + m[2, 2] * v[2],
                )
    # The pull (a fraction of the frames' own weight, as A^T A ~ I per frame for rigid
    # bones) pins the one motion the data cannot see, all bones and the rest moving together,
    # and keeps a vertex whose blended bones collapse (A ~ 0) where it was.
    lam = pull * wp.float64(frames.shape[0])
    rest[i] = wp.inverse(ata + lam * wp.identity(n=3, dtype=wp.float64)) * (atv - atb + lam * prior[i])


def fit_rest(frames, prior, indices, weights, transforms, rest, pull: float = 1e-2, gram=None, rhs=None):
    """Rest points [N] vec3d (written to ``rest``) that best fit the frames for these weights and
    transforms, pulled towards ``prior`` by ``pull`` (a fraction of the frames' weight).

    ``gram``: a [B, B] mat44d buffer for the transform Gram (made if None).
    ``rhs``: [N] vec3d ``sum_t A_t^T v'_t`` for these weights and transforms, as the weight
    solve that made them leaves it (:class:`~warpskin.ssdr.steps.WeightStep`); None: summed
    here from the frames."""
    gram = transform_gram(transforms, out=gram)
    use_rhs = rhs is not None
    rhs = rhs if use_rhs else prior  # any [N] vec3d: not read
    launch(_fit_rest, dim=rest.shape[0], inputs=[frames, prior, indices, weights, transforms, gram, float(pull), rhs,
                                                  int(use_rhs), rest], device=rest.device)  # fmt: skip
    return rest


def pull_back(frames, rest, indices, weights, transforms, ridge: float = 1e-6):
    """Residuals of the skinning and their rest-space pull-backs, both [T, N] vec3d (device arrays)."""
    shape = frames.shape
    residual = wp.empty(shape, dtype=wp.vec3d, device=rest.device)
    pulled = wp.empty(shape, dtype=wp.vec3d, device=rest.device)
    launch(_pull_back, dim=shape, inputs=[frames, rest, indices, weights, transforms, float(ridge), residual, pulled],
           device=rest.device)  # fmt: skip
    return residual, pulled


def corrected_errors(frames, rest, indices, weights, transforms, deltas):
    """Squared vertex errors [T, N] float64 of LBS applied to ``rest + deltas[t]`` (device array)."""
    squared = wp.empty(frames.shape, dtype=wp.float64, device=rest.device)
    launch(_corrected_errors, dim=frames.shape, inputs=[frames, rest, indices, weights, transforms, deltas, squared],
           device=rest.device)  # fmt: skip
    return squared
