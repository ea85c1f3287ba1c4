"""Warp functions and kernels shared by every part of warpskin.

* 8-vectors and top-K selection (:data:`vec8d`, :func:`keep_best`): the best
  few bones of a vertex, kept in a thread's registers.
* The simplex QP (:func:`simplex_funcs`): an exact non-negative, affine
  least-squares solve per thread (the weight solve, the two-layer dictionary).
* Normalisation (:func:`normalise_in_place`, :func:`trajectory_norms`).
* LBS playback, one family for float32 and float64 data
  (:func:`skin_point`, :func:`skin_sparse`, :func:`skin_dense`,
  :func:`blend_virtual_bones`) and the error of a skinning against reference
  poses (:func:`skin_errors`).

Kernels here know nothing of USD; the heavy ones take a leading ``offset``
so that :func:`warpskin.kernels.launch.launch` can split them over CPU cores.
"""


import functools
from typing import Any

import numpy as np
import warp as wp

from .binaries import OPTIONS
from .launch import launch

wp.set_module_options(OPTIONS)


# ------------------------------------------------------------ top-K selection

vec8d = wp.types.vector(length=8, dtype=wp.float64)


@wp.func
def keep_best(out: wp.array2d(dtype=wp.int32), i: int, errs: vec8d, b: int, e: wp.float64) -> vec8d:
    """Insert bone b with error e into row i's list of the out.shape[1] best (-1: free slot)."""
    n_out = out.shape[1]
    if n_out == 0:
        return errs
    if out[i, n_out - 1] >= 0 and e >= errs[n_out - 1]:
        # Most calls (30 bones scanned for 4): no better than a full list's last. Answered from
        # one read instead of the list's (the bone screening took 8-14% less on the CPU).
        return errs
    pos = n_out
    for s in range(n_out):
        if pos == n_out and (out[i, s] < 0 or e < errs[s]):
            pos = s
    if pos < n_out:
        for ss in range(n_out - 1 - pos):
            s = n_out - 1 - ss
            out[i, s] = out[i, s - 1]
            errs[s] = errs[s - 1]
        out[i, pos] = b
        errs[pos] = e
    return errs


@wp.func
def quad(m: wp.mat44d, vh: wp.vec4d) -> wp.float64:
    """``vh^T m vh``."""
    return wp.dot(vh, m * vh)


@wp.func
def homogeneous(v: wp.vec3d) -> wp.vec4d:
    """``[v; 1]``."""
    return wp.vec4d(v[0], v[1], v[2], wp.float64(1.0))


# ----------------------------------------------------------------- simplex QP

#: Support size of the swap search's register-held bound (K = 4, the default influences);
#: other sizes take the general solve.
BOUND_SIZE = 4


@functools.cache
def simplex_funcs(solve_size: int, module: str | None = None):
    """The solver for at most ``solve_size`` unknowns: ``(simplex_qp, objective, vec, ivec, mat)``.

    ``simplex_qp(gram, rhs, allowed, ridge, tol)`` minimises ``x^T gram x - 2 rhs^T x``
    over ``x >= 0``, ``sum x = 1``, ``x = 0`` where ``allowed`` is 0: Lawson-Hanson
    active set with the affinity constraint carried by a Lagrange multiplier, so the
    KKT conditions hold to round-off.

    ``module``: the Warp module the functions join (``"unique"``: their own, as
    for the per-size kernels that call them): functions added to a module
    after its first load would change its hash and compile it a second time.
    """
    S = solve_size
    vec_s = wp.types.vector(length=S, dtype=wp.float64)
    ivec_s = wp.types.vector(length=S, dtype=wp.int32)
    mat_s = wp.types.matrix(shape=(S, S), dtype=wp.float64)

    @wp.func(module=module)
    def equality_solve(gram: mat_s, rhs: vec_s, passive: ivec_s, ridge: wp.float64):
        # min x^T H x - 2 h^T x  s.t. sum(x) = 1 on the passive set: x = H^-1 (h - lam 1),
        # by a Cholesky factorisation of the passive block; returns (x, lam). The factor's
        # diagonal is kept as reciprocals: one division a column, not one a use (divisions
        # are the long latencies of this chain; the weight solve took 5% less on the CPU).
        idx = ivec_s()
        m = int(0)
        for r in range(S):
            if passive[r] != 0:
                idx[m] = r
                m += 1
        low = mat_s()
        for c in range(m):
            d = gram[idx[c], idx[c]] + ridge
            for k in range(c):
                d -= low[c, k] * low[c, k]
            d = wp.sqrt(wp.max(d, ridge))
            inv = wp.float64(1.0) / d
            low[c, c] = inv
            for r in range(c + 1, m):
                x = gram[idx[r], idx[c]]
                for k in range(c):
                    x -= low[r, k] * low[c, k]
                low[r, c] = x * inv
        y1 = vec_s()
        y2 = vec_s()
        for r in range(m):
            x1 = rhs[idx[r]]
            x2 = wp.float64(1.0)
            for k in range(r):
                x1 -= low[r, k] * y1[k]
                x2 -= low[r, k] * y2[k]
            y1[r] = x1 * low[r, r]
            y2[r] = x2 * low[r, r]
        s1 = wp.float64(0.0)
        s2 = wp.float64(0.0)
        for rr in range(m):
            r = m - 1 - rr
            x1 = y1[r]
            x2 = y2[r]
            for k in range(r + 1, m):
                x1 -= low[k, r] * y1[k]
                x2 -= low[k, r] * y2[k]
            y1[r] = x1 * low[r, r]
            y2[r] = x2 * low[r, r]
            s1 += y1[r]
            s2 += y2[r]
        lam = (s1 - wp.float64(1.0)) / s2
        out = vec_s()
        for r in range(m):
            out[idx[r]] = y1[r] - lam * y2[r]
        return out, lam

    M = BOUND_SIZE
    vec_m = wp.types.vector(length=M, dtype=wp.float64)
    ivec_m = wp.types.vector(length=M, dtype=wp.int32)
    mat_m = wp.types.matrix(shape=(M, M), dtype=wp.float64)

    @wp.func(module=module)
    def support_solve(gram: mat_s, rhs: vec_s, trial: ivec_s, ridge: wp.float64):
        # equality_solve on a support of exactly M unknowns: its operations in its order (the
        # same bits), but over loops of constant length, so that the factor, the support's
        # indices and the two solves sit in registers. equality_solve's loops run to a run-time
        # m over arrays indexed at run time, which a GPU keeps in local memory (every step of
        # the factorisation waited on a load there) and a CPU on the stack. Returns the
        # support's indices, the two solves and lam: z[idx[r]] = y1[r] - lam y2[r].
        idx = ivec_m()
        m = int(0)
        for r in range(S):
            if trial[r] != 0:
                for p in range(M):
                    if m == p:
                        idx[p] = r
                m += 1
        low = mat_m()
        for c in range(M):
            d = gram[idx[c], idx[c]] + ridge
            for k in range(c):
                d -= low[c, k] * low[c, k]
            d = wp.sqrt(wp.max(d, ridge))
            inv = wp.float64(1.0) / d
            low[c, c] = inv
            for r in range(c + 1, M):
                x = gram[idx[r], idx[c]]
                for k in range(c):
                    x -= low[r, k] * low[c, k]
                low[r, c] = x * inv
        y1 = vec_m()
        y2 = vec_m()
        for r in range(M):
            x1 = rhs[idx[r]]
            x2 = wp.float64(1.0)
            for k in range(r):
                x1 -= low[r, k] * y1[k]
                x2 -= low[r, k] * y2[k]
            y1[r] = x1 * low[r, r]
            y2[r] = x2 * low[r, r]
        s1 = wp.float64(0.0)
        s2 = wp.float64(0.0)
        for rr in range(M):
            r = M - 1 - rr
            x1 = y1[r]
            x2 = y2[r]
            for k in range(r + 1, M):
                x1 -= low[k, r] * y1[k]
                x2 -= low[k, r] * y2[k]
            y1[r] = x1 * low[r, r]
            y2[r] = x2 * low[r, r]
            s1 += y1[r]
            s2 += y2[r]
        lam = (s1 - wp.float64(1.0)) / s2
        return idx, y1, y2, lam

    @wp.func(module=module)
    def active_set(gram: mat_s, rhs: vec_s, allowed: ivec_s, x: vec_s, passive: ivec_s, ridge: wp.float64,
                   tol: wp.float64, settled: int) -> vec_s:  # fmt: skip
        # Lawson-Hanson on {x >= 0, sum x = 1} from a feasible x on ``passive``: move to the
        # optimum on the passive set (dropping entries that reach 0 on the way), let in the
        # entry whose multiplier is most negative, repeat. ``settled``: x is already optimal
        # on its passive set (one entry), so the first move is skipped.
        for outer in range(2 * S + 2):
            if settled == 0:
                for inner in range(S + 1):
                    z = vec_s()
                    m = int(0)
                    for c in range(S):
                        m += passive[c]
                    if m == M:
                        # K = 4's supports, the truncation's and most of the first QP's last
                        # solves: in registers, the same bits (see support_solve).
                        idx, y1, y2, lam_m = support_solve(gram, rhs, passive, ridge)
                        for r in range(M):
                            zr = y1[r] - lam_m * y2[r]
                            for c in range(S):
                                if idx[r] == c:
                                    z[c] = zr
                    else:
                        z, _ = equality_solve(gram, rhs, passive, ridge)
                    feasible = int(1)
                    alpha = wp.float64(1.0)
                    for c in range(S):
                        if passive[c] != 0 and z[c] <= wp.float64(0.0):
                            feasible = 0
                            alpha = wp.min(alpha, x[c] / (x[c] - z[c]))
                    if feasible != 0:
                        x = z
                        break
                    for c in range(S):
                        if passive[c] != 0:
                            x[c] = x[c] + alpha * (z[c] - x[c])
                            if x[c] <= wp.float64(1e-14):
                                x[c] = wp.float64(0.0)
                                passive[c] = 0
            settled = 0
            grad = gram * x - rhs
            lam = wp.float64(0.0)
            n_passive = wp.float64(0.0)
            for c in range(S):
                if passive[c] != 0:
                    lam -= grad[c]
                    n_passive += wp.float64(1.0)
            lam = lam / n_passive
            enter = int(-1)
            worst = -tol
            for c in range(S):
                if allowed[c] != 0 and passive[c] == 0:
                    mu = grad[c] + lam
                    if mu < worst:
                        worst = mu
                        enter = c
            if enter < 0:
                break
            passive[enter] = 1
        return x

    @wp.func(module=module)
    def simplex_qp(gram: mat_s, rhs: vec_s, allowed: ivec_s, ridge: wp.float64, tol: wp.float64) -> vec_s:
        # The active set from the best single entry.
        best = int(-1)
        best_val = wp.float64(0.0)
        for c in range(S):
            if allowed[c] != 0:
                val = gram[c, c] - wp.float64(2.0) * rhs[c]
                if best < 0 or val < best_val:
                    best = c
                    best_val = val
        x = vec_s()
        passive = ivec_s()
        if best < 0:
            return x
        x[best] = wp.float64(1.0)
        passive[best] = 1
        return active_set(gram, rhs, allowed, x, passive, ridge, tol, 1)

    @wp.func(module=module)
    def simplex_qp_from(gram: mat_s, rhs: vec_s, allowed: ivec_s, x: vec_s, ridge: wp.float64,
                        tol: wp.float64) -> vec_s:  # fmt: skip
        # The active set from a feasible x (x >= 0, sum 1, 0 where not allowed). From last
        # round's weights a vertex's support rarely changes, so this takes one or two
        # solves, not one per bone.
        passive = ivec_s()
        for c in range(S):
            if x[c] > wp.float64(0.0):
                passive[c] = 1
        return active_set(gram, rhs, allowed, x, passive, ridge, tol, 0)

    @wp.func(module=module)
    def objective(gram: mat_s, rhs: vec_s, x: vec_s) -> wp.float64:
        return wp.dot(x, gram * x) - wp.float64(2.0) * wp.dot(rhs, x)

    @wp.func(module=module)
    def equality_bound(gram: mat_s, rhs: vec_s, trial: ivec_s, ridge: wp.float64) -> wp.float64:
        # The QP's lower bound on the support ``trial``: its affine-only optimum z (x >= 0
        # dropped). At z, (gram + ridge) z = rhs - lam 1 and sum z = 1, so z^T gram z -
        # 2 rhs^T z = -rhs^T z - lam - ridge |z|^2: no product by the Gram (the swaps took a
        # quarter less time on the CPU).
        z, lam = equality_solve(gram, rhs, trial, ridge)
        return -wp.dot(rhs, z) - lam - ridge * wp.dot(z, z)

    @wp.func(module=module)
    def support_bound(gram: mat_s, rhs: vec_s, trial: ivec_s, ridge: wp.float64) -> wp.float64:
        # The swap search's bound for a support of exactly M unknowns, by support_solve.
        idx, y1, y2, lam = support_solve(gram, rhs, trial, ridge)
        # equality_bound's -rhs^T z - lam - ridge |z|^2 (z is zero outside the support:
        # those terms of its dot products add nothing).
        rz = wp.float64(0.0)
        zz = wp.float64(0.0)
        for r in range(M):
            z = y1[r] - lam * y2[r]
            rz += rhs[idx[r]] * z
            zz += z * z
        return -rz - lam - ridge * zz

    @wp.func(module=module)
    def swap_search(
        gram: mat_s, rhs: vec_s, keep: ivec_s, allowed: ivec_s, x: vec_s, ridge: wp.float64, tol: wp.float64,
        passes: int,
        size: int,
    ) -> vec_s:
        # Local search over supports of |keep| unknowns: swap one kept unknown for one
        # allowed outside, keep the swap when the simplex QP on the new support is lower.
        # The affine-only solve on a support bounds its QP from below (it drops x >= 0),
        # so a swap whose bound is no better is skipped without the QP: exact pruning.
        # ``size`` (= S) is a run-time bound on purpose: loops over a constant are
        # unrolled, and S x S inlined QP solves took minutes to compile.
        best = objective(gram, rhs, x)
        margin = wp.float64(1e-12) * wp.abs(best) + tol * wp.float64(1e-3)
        kept = int(0)
        for a in range(size):
            kept += keep[a]
        for it in range(passes):
            improved = int(0)
            for a in range(size):
                if keep[a] != 0:
                    for c in range(size):
                        if keep[a] != 0 and keep[c] == 0 and allowed[c] != 0:
                            trial = ivec_s()
                            for r in range(size):
                                trial[r] = keep[r]
                            trial[a] = 0
                            trial[c] = 1
                            # A lower bound first (the kept swaps are checked exactly below).
                            bound = wp.float64(0.0)
                            if kept == M:
                                bound = support_bound(gram, rhs, trial, ridge)
                            else:
                                bound = equality_bound(gram, rhs, trial, ridge)
                            if bound < best - margin:
                                # From x with a's weight handed to c: feasible on the trial support.
                                y0 = x
                                y0[c] = x[a]
                                y0[a] = wp.float64(0.0)
                                y = simplex_qp_from(gram, rhs, trial, y0, ridge, tol)
                                val = objective(gram, rhs, y)
                                if val < best - margin:
                                    best = val
                                    x = y
                                    keep = trial
                                    improved = 1
            if improved == 0:
                break
        return x

    _SWAP_SEARCH[(S, module)] = swap_search
    _BOUNDS[(S, module)] = (equality_bound, support_bound)
    _SOLVES[(S, module)] = (equality_solve, support_solve)
    _WARM_START[(S, module)] = simplex_qp_from
    return simplex_qp, objective, vec_s, ivec_s, mat_s


_SWAP_SEARCH: dict = {}


_WARM_START: dict = {}


_BOUNDS: dict = {}


_SOLVES: dict = {}


def bound_funcs(solve_size: int, module: str | None = None):
    """``(equality_bound, support_bound)``, each ``(gram, rhs, trial, ridge) -> bound``: the
    swap search's lower bound on the simplex QP over the support ``trial``, by the general
    solve and by the register-held one for supports of exactly :data:`BOUND_SIZE` unknowns
    (the same operations in the same order: the same bound bit for bit)."""
    simplex_funcs(solve_size, module)
    return _BOUNDS[(solve_size, module)]


def solve_funcs(solve_size: int, module: str | None = None):
    """``(equality_solve, support_solve)``: the active set's solve on its passive set, ``(gram,
    rhs, passive, ridge) -> (x, lam)`` for any support, and the register-held one it takes
    for supports of exactly :data:`BOUND_SIZE` unknowns, ``-> (idx, y1, y2, lam)`` with
    ``x[idx[r]] = y1[r] - lam y2[r]`` (the same bits)."""
    simplex_funcs(solve_size, module)
    return _SOLVES[(solve_size, module)]


def simplex_qp_from_func(solve_size: int, module: str | None = None):
    """``simplex_qp_from(gram, rhs, allowed, x, ridge, tol) -> x``: :func:`simplex_funcs`'
    ``simplex_qp`` started from a feasible ``x`` (``x >= 0``, ``sum x = 1``, 0 where not
    ``allowed``) instead of the best single unknown; the same optimum, in fewer steps
    when ``x``'s support is close to the optimum's."""
    simplex_funcs(solve_size, module)
    return _WARM_START[(solve_size, module)]


def swap_search_func(solve_size: int, module: str | None = None):
    """``swap_search(gram, rhs, keep, allowed, x, ridge, tol, passes, size) -> x`` (size = ``solve_size``) for ``solve_size`` unknowns.

    From ``x``, the simplex-QP optimum on the support ``keep``, swaps one kept
    unknown for one ``allowed`` outside while that lowers the objective (at
    most ``passes`` sweeps over all swaps): a K-sparse subset choice that ends
    no worse than where it starts, usually at the best K-subset.
    """
    simplex_funcs(solve_size, module)
    return _SWAP_SEARCH[(solve_size, module)]


# -------------------------------------------------------------- normalisation


@wp.kernel
def _normalise(points: wp.array2d(dtype=wp.vec3), center: wp.vec3, inv_scale: float, bad: wp.array(dtype=wp.int32)):
    t, i = wp.tid()
    p = points[t, i]
    # The frames' finiteness check rides on this pass (every point is read here anyway):
    # on the host it was a pass of its own over the frames, 0.3 s at 1M x 1000 on 16 cores.
    # x * 0 is 0 for finite x and NaN for NaN or +-inf, so z is NaN exactly when p is not
    # finite: three multiplies where wp.isfinite made this kernel 4x slower on the CPU.
    z = p[0] * 0.0 + p[1] * 0.0 + p[2] * 0.0
    if z != z:
        bad[t] = 1
    points[t, i] = (p - center) * inv_scale


@wp.kernel
def _trajectory_norms(offset: int, frames: wp.array2d(dtype=wp.vec3), out: wp.array(dtype=wp.float64)):
    i = wp.tid() + offset
    acc = wp.float64(0.0)
    for t in range(frames.shape[0]):
        p = wp.vec3d(frames[t, i])
        acc += wp.dot(p, p)
    out[i] = acc


def normalise_in_place(points, center, inv_scale: float) -> np.ndarray:
    """``points <- (points - center) * inv_scale`` for a [T, N] vec3 array.

    Returns:
        bool [T]: the frames that held a NaN or infinite point (before normalising).
    """
    bad = wp.zeros(points.shape[0], dtype=wp.int32, device=points.device)
    wp.launch(_normalise, dim=points.shape, inputs=[points, wp.vec3(*center), float(inv_scale), bad],
              device=points.device)  # fmt: skip
    return bad.numpy() != 0


def trajectory_norms(frames, out=None):
    """``sum_t |v'_ti|^2`` per vertex, float64 [N]."""
    if out is None:
        out = wp.empty(frames.shape[1], dtype=wp.float64, device=frames.device)
    launch(_trajectory_norms, dim=frames.shape[1], inputs=[frames, out], device=frames.device)
    return out


# -------------------------------------------------------------- LBS playback
#
# One family for both precisions: generic in the point, weight and transform
# types (vec3 / float32 / mat44 as an engine plays it, vec3d / float64 /
# mat44d where the solvers measure), with both overloads declared so that a
# module load compiles them before any multi-threaded launch.


@wp.func
def skin_point(
    rest: wp.array(dtype=Any),
    indices: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=Any),
    transforms: wp.array2d(dtype=Any),
    t: int,
    i: int,
):
    """``sum_s w_is M_t,idx_is [v_i; 1]`` over vertex i's K slots (zero weights skipped)."""
    v = rest[i]
    p = type(v)()
    for s in range(indices.shape[1]):
        w = weights[i, s]
        if w != type(w)(0.0):
            p += w * wp.transform_point(transforms[t, indices[i, s]], v)
    return p


@wp.kernel
def _skin_sparse(
    offset: int,
    rest: wp.array(dtype=Any),
    indices: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=Any),
    transforms: wp.array2d(dtype=Any),
    out: wp.array2d(dtype=wp.vec3),
):
    t, i = wp.tid()
    t += offset
    out[t, i] = wp.vec3(skin_point(rest, indices, weights, transforms, t, i))


@wp.kernel
def _skin_dense(
    offset: int,
    rest: wp.array(dtype=Any),
    weights: wp.array2d(dtype=Any),
    transforms: wp.array2d(dtype=Any),
    out: wp.array2d(dtype=wp.vec3),
):
    t, i = wp.tid()
    t += offset
    v = rest[i]
    p = type(v)()
    for j in range(weights.shape[1]):
        p += weights[i, j] * wp.transform_point(transforms[t, j], v)
    out[t, i] = wp.vec3(p)


@wp.kernel
def _blend_virtual(
    offset: int,
    joints: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=Any),
    transforms: wp.array2d(dtype=Any),
    out: wp.array2d(dtype=Any),
):
    t, v = wp.tid()
    t += offset
    m = type(transforms[t, 0])()
    for s in range(joints.shape[1]):
        w = weights[v, s]
        if w != type(w)(0.0):
            m += w * transforms[t, joints[v, s]]
    out[t, v] = m


_PRECISIONS = ((wp.vec3, wp.float32, wp.mat44), (wp.vec3d, wp.float64, wp.mat44d))
for _point, _scalar, _matrix in _PRECISIONS:
    wp.overload(_skin_sparse, [int, wp.array(dtype=_point), wp.array2d(dtype=wp.int32), wp.array2d(dtype=_scalar),
                               wp.array2d(dtype=_matrix), wp.array2d(dtype=wp.vec3)])  # fmt: skip
    wp.overload(_skin_dense, [int, wp.array(dtype=_point), wp.array2d(dtype=_scalar), wp.array2d(dtype=_matrix),
                              wp.array2d(dtype=wp.vec3)])  # fmt: skip
    wp.overload(_blend_virtual, [int, wp.array2d(dtype=wp.int32), wp.array2d(dtype=_scalar),
                                 wp.array2d(dtype=_matrix), wp.array2d(dtype=_matrix)])  # fmt: skip


def _frames_out(transforms, vertex_count: int, out):
    if out is None:
        out = wp.empty((transforms.shape[0], vertex_count), dtype=wp.vec3, device=transforms.device)
    return out


def skin_sparse(rest, indices, weights, transforms, out=None):
    """K-sparse LBS of every frame, in the precision of the inputs.

    Args:
        rest: rest points, [N] vec3 or vec3d.
        indices: [N, K] int32 (a slot with weight 0 may hold any bone).
        weights: [N, K] float32 or float64.
        transforms: [T, B] mat44 or mat44d. Two-layer playback is this call
            with the virtual bones' transforms and the two coefficients per vertex.
        out: [T, N] vec3 (float32), allocated when not given.
    """
    out = _frames_out(transforms, rest.shape[0], out)
    if rest.shape[0]:
        launch(_skin_sparse, dim=out.shape, inputs=[rest, indices, weights, transforms, out], device=rest.device)
    return out


def skin_dense(rest, weights, transforms, out=None):
    """Dense LBS of every frame over all B bones: weights [N, B]; out [T, N] vec3."""
    out = _frames_out(transforms, rest.shape[0], out)
    if rest.shape[0]:
        launch(_skin_dense, dim=out.shape, inputs=[rest, weights, transforms, out], device=rest.device)
    return out


def blend_virtual_bones(joints, weights, transforms, out=None):
    """Virtual bone transforms ``N_tv = sum_s weights[v, s] M_t,joints[v, s]`` (two-layer playback).

    Args:
        joints: [V, c] int32, master bone of each slot of each virtual bone.
        weights: [V, c] float32 or float64.
        transforms: master bones, [T, B] mat44 or mat44d.
        out: [T, V], the transforms' dtype, allocated when not given.
    """
    if out is None:
        out = wp.empty((transforms.shape[0], joints.shape[0]), dtype=transforms.dtype, device=transforms.device)
    if joints.shape[0]:
        launch(_blend_virtual, dim=out.shape, inputs=[joints, weights, transforms, out], device=transforms.device)
    return out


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


def skin_errors(frames, rest, indices, weights, transforms, block: int = 4096):
    """Per-frame sum and max of squared vertex errors of a float64 skinning, as numpy arrays [T]."""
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
