"""Kernels of the two-layer solver (Le & Deng 2013), float64.

Playback of the result (dense, K-sparse, two-layer) lives in
:mod:`warpskin.kernels.common`:

* :func:`dense_lbs` - ``v'_ti = sum_j W_ij M_tj ṽ_i`` over all B bones.
* :func:`sparse_lbs` - the same over K (index, weight) slots per vertex.
* :func:`blend_virtual_bones` then :func:`two_layer_lbs` - per frame the
  virtual bone transforms ``N_tv = sum_j D_jv M_tj`` (one thread per (t, v),
  D stored as c (joint, weight) slots per virtual bone), then two transforms
  per vertex: ``v'_ti = a_i0 N_t,u_i0 ṽ_i + a_i1 N_t,u_i1 ṽ_i``.

Two-layer solver (float64). The fit of ``W ≈ D A`` is measured per vertex in
a metric G_i (B x B): ``e_i = (w_i - D a_i)^T G_i (w_i - D a_i)``. With
``G_i[j, k] = ṽ_i^T Q_jk ṽ_i`` and ``Q_jk = sum_t M_tj^T M_tk`` this is the
squared deformation error of the vertex over the animation; with
``Q_jk = δ_jk e_33`` it is the plain weight error ``|w_i - D a_i|^2``. Nothing
here touches the frames:

* :func:`rig_products` - ``y_i = G_i w_i`` [N, B] and ``w_i^T G_i w_i`` [N], once.
* :func:`virtual_gram` - ``Qv_ab = sum_jk D_ja D_kb Q_jk`` [V, V], so that
  ``d_a^T G_i d_b = ṽ_i^T Qv_ab ṽ_i`` and ``d_a^T G_i w_i = d_a . y_i``.
* :func:`solve_coefficients` - A, one thread per vertex: over pairs of
  candidate virtual bones (its own, its mesh neighbours', the best single
  ones), the exact minimiser of the 2-unknown affine problem
  ``a = (s, 1 - s)``: a 1-D quadratic, clamped to the interval where
  ``s d_a + (1 - s) d_b >= 0`` (or to [0, 1]).
* :func:`dictionary_sums` then :func:`dictionary_step` - D, the online
  dictionary update generalised to the metric: with
  ``Φ_ab = sum_i a_ia a_ib ṽ_i ṽ_i^T`` (4x4, the paper's Φ per pair) and
  ``γ_a = sum_i a_ia y_i`` (its Γ), column a minimises
  ``d^T H_a d - 2 h_a^T d`` with ``H_a[p, q] = <Q_pq, Φ_aa>`` and
  ``h_a[p] = γ_a[p] - sum_{b != a} sum_q D_qb <Q_pq, Φ_ab>``, exactly, over
  the simplex (non-negative, sums to 1: affine), at most c nonzeros. All
  columns are solved at once from the same D (Jacobi); the joint step
  ``D + α Δ`` takes the exact minimiser ``α`` of the (quadratic) objective
  along Δ, in [0, 1], so the objective never rises and D stays feasible.

Sums over vertices go through the slots grouped by virtual bone (segments),
one thread per virtual bone: deterministic, no atomics.

The weight reduction's subset search (same metric) is in ``kernels_reduce.py``.
"""


import functools

import warp as wp

from ..kernels.binaries import OPTIONS
from ..kernels.common import homogeneous, keep_best, quad, simplex_funcs, vec8d
from ..kernels.launch import launch

wp.set_module_options(OPTIONS)

#: Most candidates per vertex in the coefficient solve.
CANDIDATES = 32


# ------------------------------------------------------- solver: set-up sums


@wp.kernel
def _rig_products(
    offset: int,
    rest: wp.array(dtype=wp.vec3d),
    indices: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float64),
    gram_q: wp.array2d(dtype=wp.mat44d),
    products: wp.array2d(dtype=wp.float64),
    rig_sq: wp.array(dtype=wp.float64),
):
    i = wp.tid() + offset
    vh = homogeneous(rest[i])
    total = wp.float64(0.0)
    for j in range(gram_q.shape[0]):
        acc = wp.float64(0.0)
        for k in range(indices.shape[1]):
            w = weights[i, k]
            if w != wp.float64(0.0):
                acc += w * quad(gram_q[j, indices[i, k]], vh)
        products[i, j] = acc
    for k in range(indices.shape[1]):
        total += weights[i, k] * products[i, indices[i, k]]
    rig_sq[i] = total


@wp.kernel
def _virtual_cross(
    dict_t: wp.array2d(dtype=wp.float64),
    gram_q: wp.array2d(dtype=wp.mat44d),
    out: wp.array2d(dtype=wp.mat44d),
):
    a, j = wp.tid()
    acc = wp.mat44d()
    for k in range(dict_t.shape[1]):
        d = dict_t[a, k]
        if d != wp.float64(0.0):
            acc += d * gram_q[k, j]
    out[a, j] = acc


@wp.kernel
def _virtual_gram(
    dict_t: wp.array2d(dtype=wp.float64),
    cross: wp.array2d(dtype=wp.mat44d),
    out: wp.array2d(dtype=wp.mat44d),
):
    a, b = wp.tid()
    acc = wp.mat44d()
    for j in range(dict_t.shape[1]):
        d = dict_t[b, j]
        if d != wp.float64(0.0):
            acc += d * cross[a, j]
    out[a, b] = acc


def rig_products(rest, indices, weights, gram_q, products=None, rig_sq=None):
    """``y_i = G_i w_i`` ([N, B] float64) and ``w_i^T G_i w_i`` ([N] float64) of the rig's weights."""
    n = rest.shape[0]
    b = gram_q.shape[0]
    if products is None:
        products = wp.empty((n, b), dtype=wp.float64, device=rest.device)
    if rig_sq is None:
        rig_sq = wp.empty(n, dtype=wp.float64, device=rest.device)
    launch(_rig_products, dim=n, inputs=[rest, indices, weights, gram_q, products, rig_sq], device=rest.device)
    return products, rig_sq


def virtual_gram(dict_t, gram_q, cross=None, out=None):
    """``Qv_ab = sum_jk D_ja D_kb Q_jk`` for D given as ``dict_t`` = D^T [V, B]; returns Qv [V, V] mat44d."""
    v, b = dict_t.shape
    device = dict_t.device
    if cross is None:
        cross = wp.empty((v, b), dtype=wp.mat44d, device=device)
    if out is None:
        out = wp.empty((v, v), dtype=wp.mat44d, device=device)
    wp.launch(_virtual_cross, dim=(v, b), inputs=[dict_t, gram_q, cross], device=device)
    wp.launch(_virtual_gram, dim=(v, v), inputs=[dict_t, cross, out], device=device)
    return out


# ----------------------------------------------------- solver: coefficients


@wp.func
def _virtual_dot(
    dict_t: wp.array2d(dtype=wp.float64), products: wp.array2d(dtype=wp.float64), a: int, i: int
) -> wp.float64:
    acc = wp.float64(0.0)
    for j in range(dict_t.shape[1]):
        acc += dict_t[a, j] * products[i, j]
    return acc


@wp.func
def _pair_fit(
    qa: wp.float64,
    qb: wp.float64,
    ga: wp.float64,
    gb: wp.float64,
    qab: wp.float64,
    dict_t: wp.array2d(dtype=wp.float64),
    a: int,
    b: int,
    extrapolate: int,
    bound: wp.float64,
) -> wp.vec2d:
    # Best s for the pair: e(s) = |s d_a + (1 - s) d_b - w|_G^2 - |w|_G^2
    # = q_b - 2 g_b + 2 s lin + s^2 curv (q = d^T G d, g = d^T G w); returns (e, s).
    # A pair whose unconstrained minimum is not below ``bound`` returns e = 1e300.
    curv = qa + qb - wp.float64(2.0) * qab
    lin = qab - qb - ga + gb
    s = wp.float64(0.0)
    if curv > wp.float64(1e-12) * (qa + qb):
        s = -lin / curv
        if qb - wp.float64(2.0) * gb + lin * s >= bound:
            return wp.vec2d(wp.float64(1e300), s)
        if s < wp.float64(0.0) or s > wp.float64(1.0):
            lo = wp.float64(0.0)
            hi = wp.float64(1.0)
            if extrapolate != 0:
                # s d_a + (1 - s) d_b >= 0 entrywise: an interval holding [0, 1].
                lo = wp.float64(-1e30)
                hi = wp.float64(1e30)
                for j in range(dict_t.shape[1]):
                    da = dict_t[a, j]
                    db = dict_t[b, j]
                    u = da - db
                    if u > wp.float64(0.0):
                        lo = wp.max(lo, -db / u)
                    elif u < wp.float64(0.0):
                        hi = wp.min(hi, db / (-u))
            s = wp.clamp(s, lo, hi)
    elif wp.float64(2.0) * lin + curv < wp.float64(0.0):
        # The metric cannot tell the two apart: the better end of [0, 1].
        s = wp.float64(1.0)
    return wp.vec2d(qb - wp.float64(2.0) * gb + wp.float64(2.0) * s * lin + s * s * curv, s)


@functools.cache
def _coefficient_kernel(cand_size: int):
    """Per-vertex pair search over at most ``cand_size`` candidate virtual bones."""
    C = cand_size
    ivec_c = wp.types.vector(length=C, dtype=wp.int32)
    vec_c = wp.types.vector(length=C, dtype=wp.float64)

    @wp.kernel(module="unique", module_options=OPTIONS)  # a module per size, cached whatever else a process built
    def solve_coefficients(
        offset: int,
        rest: wp.array(dtype=wp.vec3d),
        products: wp.array2d(dtype=wp.float64),
        rig_sq: wp.array(dtype=wp.float64),
        dict_t: wp.array2d(dtype=wp.float64),
        gram_v: wp.array2d(dtype=wp.mat44d),
        adj_offsets: wp.array(dtype=wp.int32),
        adj: wp.array(dtype=wp.int32),
        extra: wp.array2d(dtype=wp.int32),
        old_indices: wp.array2d(dtype=wp.int32),
        extrapolate: int,
        partner_scan: int,
        new_indices: wp.array2d(dtype=wp.int32),
        new_coeffs: wp.array2d(dtype=wp.float64),
        errors: wp.array(dtype=wp.float64),
    ):
        i = wp.tid() + offset
        v_count = dict_t.shape[0]
        # Candidates: the vertex's own pair first, then its neighbours', then the screened ones.
        cand = ivec_c()
        n = int(0)
        first_adj = adj_offsets[i]
        n_adj = adj_offsets[i + 1] - first_adj
        n_extra = extra.shape[1]
        for r in range(2 + 2 * n_adj + n_extra):
            b = int(-1)
            if r < 2:
                b = old_indices[i, r]
            elif r < 2 + 2 * n_adj:
                r_adj = (r - 2) // 2
                b = old_indices[adj[first_adj + r_adj], (r - 2) - 2 * r_adj]
            else:
                b = extra[i, r - 2 - 2 * n_adj]
            if b >= 0 and n < C:
                dup = int(0)
                for c in range(n):
                    if cand[c] == b:
                        dup = 1
                if dup == 0:
                    cand[n] = b
                    n += 1

        vh = homogeneous(rest[i])
        g = vec_c()
        q = vec_c()
        for c in range(n):
            a = cand[c]
            g[c] = _virtual_dot(dict_t, products, a, i)
            q[c] = quad(gram_v[a, a], vh)

        best_e = wp.float64(0.0)
        best_a = int(-1)
        best_b = int(-1)
        best_s = wp.float64(1.0)
        for ca in range(n):
            for cb in range(ca + 1, n):
                a = cand[ca]
                b = cand[cb]
                bound = wp.float64(1e300)
                if best_a >= 0:
                    bound = best_e
                fit = _pair_fit(q[ca], q[cb], g[ca], g[cb], quad(gram_v[a, b], vh), dict_t, a, b, extrapolate, bound)
                if best_a < 0 or fit[0] < best_e:
                    best_e = fit[0]
                    best_a = a
                    best_b = b
                    best_s = fit[1]
        if partner_scan != 0 and best_a >= 0:
            # One pass over every virtual bone c: try it as the partner of either
            # member of the best pair, and keep the best single ones as next
            # round's extra candidates.
            pa = best_a
            pb = best_b
            qa = quad(gram_v[pa, pa], vh)
            qb = quad(gram_v[pb, pb], vh)
            ga = _virtual_dot(dict_t, products, pa, i)
            gb = _virtual_dot(dict_t, products, pb, i)
            n_out = extra.shape[1]
            singles = vec8d()
            for s in range(n_out):
                extra[i, s] = -1
            for c in range(v_count):
                qc = quad(gram_v[c, c], vh)
                gc = _virtual_dot(dict_t, products, c, i)
                if c != pa:
                    fit = _pair_fit(qa, qc, ga, gc, quad(gram_v[pa, c], vh), dict_t, pa, c, extrapolate, best_e)
                    if fit[0] < best_e:
                        best_e = fit[0]
                        best_a = pa
                        best_b = c
                        best_s = fit[1]
                if c != pb:
                    fit = _pair_fit(qb, qc, gb, gc, quad(gram_v[pb, c], vh), dict_t, pb, c, extrapolate, best_e)
                    if fit[0] < best_e:
                        best_e = fit[0]
                        best_a = pb
                        best_b = c
                        best_s = fit[1]
                singles = keep_best(extra, i, singles, c, qc - wp.float64(2.0) * gc)
        if best_a < 0:
            # A single candidate: it alone, and any other virtual bone at coefficient 0.
            best_a = cand[0]
            best_b = (cand[0] + 1) % v_count
            best_s = wp.float64(1.0)
            best_e = q[0] - wp.float64(2.0) * g[0]
        s0 = best_s
        s1 = wp.float64(1.0) - best_s
        if wp.abs(s1) > wp.abs(s0):
            new_indices[i, 0] = best_b
            new_indices[i, 1] = best_a
            new_coeffs[i, 0] = s1
            new_coeffs[i, 1] = s0
        else:
            new_indices[i, 0] = best_a
            new_indices[i, 1] = best_b
            new_coeffs[i, 0] = s0
            new_coeffs[i, 1] = s1
        errors[i] = wp.max(best_e + rig_sq[i], wp.float64(0.0))

    return solve_coefficients


def solve_coefficients(
    rest, products, rig_sq, dict_t, gram_v, adj_offsets, adj, extra, old_indices, new_indices, new_coeffs, errors,
    extrapolate: bool = True,
    partner_scan: bool = False,
):
    """Two virtual bones and their affine coefficients per vertex (see module docstring).

    Candidates of vertex i: its own pair ``old_indices[i]``, its mesh
    neighbours' pairs and ``extra[i]`` (-1: none), at most
    :data:`CANDIDATES`. With ``partner_scan``, the best pair found among them
    is then improved by trying every virtual bone as the partner of either
    member, and ``extra`` [N, <= 8] is overwritten with the virtual bones that
    alone fit the vertex best (candidates of the next call).

    Writes ``new_indices`` [N, 2] int32 (distinct), ``new_coeffs`` [N, 2]
    float64 (rows sum to 1, larger magnitude first) and ``errors`` [N] (the
    metric's squared error of the vertex).
    """
    kernel = _coefficient_kernel(CANDIDATES)
    launch(
        kernel,
        dim=rest.shape[0],
        inputs=[
            rest, products, rig_sq, dict_t, gram_v, adj_offsets, adj, extra, old_indices, int(bool(extrapolate)),
            int(bool(partner_scan)), new_indices, new_coeffs, errors,
        ],
        device=rest.device,
    )


# ------------------------------------------------------- solver: dictionary


@wp.kernel
def _slot_magnitudes(coeffs: wp.array2d(dtype=wp.float64), out: wp.array2d(dtype=wp.float64)):
    i, s = wp.tid()
    out[i, s] = wp.abs(coeffs[i, s])


def slot_magnitudes(coeffs, out=None):
    """``|A|`` [N, 2]: the keys that group the nonzero coefficient slots by virtual bone."""
    if out is None:
        out = wp.empty_like(coeffs)
    if coeffs.shape[0]:
        wp.launch(_slot_magnitudes, dim=coeffs.shape, inputs=[coeffs, out], device=coeffs.device)
    return out


@wp.kernel
def _dictionary_sums(
    rest: wp.array(dtype=wp.vec3d),
    indices: wp.array2d(dtype=wp.int32),
    coeffs: wp.array2d(dtype=wp.float64),
    products: wp.array2d(dtype=wp.float64),
    order: wp.array(dtype=wp.int32),
    offsets: wp.array(dtype=wp.int32),
    phi: wp.array2d(dtype=wp.mat44d),
    gamma: wp.array2d(dtype=wp.float64),
):
    # Thread a owns row a of Φ and of γ: no two threads write the same entry.
    a = wp.tid()
    for b in range(phi.shape[1]):
        phi[a, b] = wp.mat44d()
    for p in range(gamma.shape[1]):
        gamma[a, p] = wp.float64(0.0)
    for e in range(offsets[a], offsets[a + 1]):
        slot = order[e]
        i = slot // 2
        ca = coeffs[i, slot - 2 * i]
        vh = homogeneous(rest[i])
        o = wp.outer(vh, vh)
        for s in range(2):
            cb = coeffs[i, s]
            if cb != wp.float64(0.0):
                b = indices[i, s]
                phi[a, b] = phi[a, b] + (ca * cb) * o
        for p in range(gamma.shape[1]):
            gamma[a, p] = gamma[a, p] + ca * products[i, p]


def dictionary_sums(rest, indices, coeffs, products, segments, phi, gamma):
    """Φ [V, V] mat44d and γ [V, B] float64 from A (``segments``: A's nonzero slots grouped by virtual bone)."""
    wp.launch(
        _dictionary_sums,
        dim=phi.shape[0],
        inputs=[rest, indices, coeffs, products, segments.order, segments.offsets, phi, gamma],
        device=rest.device,
    )


@wp.func
def _occupied(m: wp.mat44d) -> int:
    zero = wp.float64(0.0)
    if m[3, 3] != zero or m[0, 0] != zero or m[1, 1] != zero or m[2, 2] != zero:
        return 1
    return 0


@functools.cache
def _column_kernel(solve_size: int):
    """Exact simplex QP per dictionary column, for at most ``solve_size`` master bones."""
    S = solve_size
    simplex_qp, objective, vec_s, ivec_s, mat_s = simplex_funcs(S, "unique")

    @wp.kernel(module="unique", module_options=OPTIONS)  # a module per size, cached whatever else a process built
    def solve_columns(
        gram_q: wp.array2d(dtype=wp.mat44d),
        phi: wp.array2d(dtype=wp.mat44d),
        gamma: wp.array2d(dtype=wp.float64),
        dict_t: wp.array2d(dtype=wp.float64),
        max_nonzeros: int,
        over_cap_only: int,
        ridge_rel: wp.float64,
        delta_t: wp.array2d(dtype=wp.float64),
        lin: wp.array(dtype=wp.float64),
    ):
        a = wp.tid()
        b_count = dict_t.shape[1]
        for p in range(b_count):
            delta_t[a, p] = wp.float64(0.0)
        lin[a] = wp.float64(0.0)
        old = vec_s()
        nnz_old = int(0)
        for p in range(b_count):
            old[p] = dict_t[a, p]
            if old[p] > wp.float64(0.0):
                nnz_old += 1
        if _occupied(phi[a, a]) == 0:
            return  # no vertex uses this virtual bone: nothing to fit
        if over_cap_only != 0 and nnz_old <= max_nonzeros:
            return
        gram = mat_s()
        rhs = vec_s()
        allowed = ivec_s()
        scale = wp.float64(0.0)
        paa = phi[a, a]
        for p in range(b_count):
            allowed[p] = 1
            rhs[p] = gamma[a, p]
            for q in range(b_count):
                gram[p, q] = wp.ddot(gram_q[p, q], paa)
            scale += gram[p, p]
        for b in range(dict_t.shape[0]):
            if b != a:
                pab = phi[a, b]
                if _occupied(pab) != 0:
                    for q in range(b_count):
                        dq = dict_t[b, q]
                        if dq != wp.float64(0.0):
                            for p in range(b_count):
                                rhs[p] = rhs[p] - dq * wp.ddot(gram_q[p, q], pab)
        scale = scale / wp.float64(b_count)
        ridge = ridge_rel * scale + wp.float64(1e-300)
        tol = wp.float64(1e-12) * scale
        x = simplex_qp(gram, rhs, allowed, ridge, tol)
        nnz = int(0)
        for p in range(b_count):
            if x[p] > wp.float64(0.0):
                nnz += 1
        if nnz > max_nonzeros:
            # Keep the entries contributing most, solve again on them.
            keep = ivec_s()
            for r in range(max_nonzeros):
                best = int(-1)
                best_val = wp.float64(0.0)
                for p in range(b_count):
                    if keep[p] == 0 and x[p] > wp.float64(0.0):
                        val = x[p] * x[p] * gram[p, p]
                        if best < 0 or val > best_val:
                            best = p
                            best_val = val
                keep[best] = 1
            x = simplex_qp(gram, rhs, keep, ridge, tol)
        # A block step must not rise (unless the old column breaks the cap).
        if nnz_old <= max_nonzeros and objective(gram, rhs, old) <= objective(gram, rhs, x):
            return
        total = wp.float64(0.0)
        for p in range(b_count):
            total += x[p]
        grad = rhs - gram * old
        acc = wp.float64(0.0)
        for p in range(b_count):
            d = x[p] / total - old[p]
            delta_t[a, p] = d
            acc += d * grad[p]
        lin[a] = acc

    return solve_columns


def solve_size_for(bone_count: int) -> int:
    """Unknowns of the column solve: the bone count rounded up to a multiple of 8 (fewer compiles)."""
    return max(8, (int(bone_count) + 7) // 8 * 8)


@wp.kernel
def _line_quad(
    gram_q: wp.array2d(dtype=wp.mat44d),
    phi: wp.array2d(dtype=wp.mat44d),
    delta_t: wp.array2d(dtype=wp.float64),
    quad: wp.array(dtype=wp.float64),
):
    # quad_a = sum_b sum_pq Δ_pa Δ_qb <Q_pq, Φ_ab>: the curvature of the objective along Δ.
    a = wp.tid()
    b_count = delta_t.shape[1]
    acc = wp.float64(0.0)
    moved = int(0)
    for p in range(b_count):
        if delta_t[a, p] != wp.float64(0.0):
            moved = 1
    if moved != 0:
        for b in range(delta_t.shape[0]):
            pab = phi[a, b]
            if _occupied(pab) != 0:
                for q in range(b_count):
                    dq = delta_t[b, q]
                    if dq != wp.float64(0.0):
                        for p in range(b_count):
                            dp = delta_t[a, p]
                            if dp != wp.float64(0.0):
                                acc += dp * dq * wp.ddot(gram_q[p, q], pab)
    quad[a] = acc


@wp.kernel
def _line_alpha(
    lin: wp.array(dtype=wp.float64),
    quad: wp.array(dtype=wp.float64),
    fixed: int,
    alpha: wp.array(dtype=wp.float64),
):
    if fixed != 0:
        alpha[0] = wp.float64(1.0)
    elif quad[0] > wp.float64(0.0) and lin[0] > wp.float64(0.0):
        alpha[0] = wp.min(lin[0] / quad[0], wp.float64(1.0))
    else:
        alpha[0] = wp.float64(0.0)


@wp.kernel
def _apply_columns(
    alpha: wp.array(dtype=wp.float64),
    delta_t: wp.array2d(dtype=wp.float64),
    dict_t: wp.array2d(dtype=wp.float64),
):
    a = wp.tid()
    step = alpha[0]
    total = wp.float64(0.0)
    for p in range(dict_t.shape[1]):
        d = wp.max(dict_t[a, p] + step * delta_t[a, p], wp.float64(0.0))
        if d < wp.float64(1e-12):
            d = wp.float64(0.0)
        dict_t[a, p] = d
        total += d
    if total > wp.float64(0.0):
        for p in range(dict_t.shape[1]):
            dict_t[a, p] = dict_t[a, p] / total


class DictionaryStep:
    """One update of D with A fixed; owns its scratch buffers.

    ``run`` solves every column of D exactly (others fixed), then moves D to
    the best point on the segment towards those solutions (exact line search;
    the objective is quadratic in D). With ``max_nonzeros`` below the bone
    count a column may pick up more nonzeros on that segment; :meth:`cap`
    re-solves just those columns within the cap.
    """

    def __init__(self, virtual_count: int, bone_count: int, device):
        self.kernel = _column_kernel(solve_size_for(bone_count))
        self.delta_t = wp.zeros((virtual_count, bone_count), dtype=wp.float64, device=device)
        self.lin = wp.zeros(virtual_count, dtype=wp.float64, device=device)
        self.quad = wp.zeros(virtual_count, dtype=wp.float64, device=device)
        self.lin_sum = wp.zeros(1, dtype=wp.float64, device=device)
        self.quad_sum = wp.zeros(1, dtype=wp.float64, device=device)
        self.alpha = wp.zeros(1, dtype=wp.float64, device=device)
        self.device = device

    def _columns(self, gram_q, phi, gamma, dict_t, max_nonzeros, over_cap_only, ridge_rel):
        wp.launch(
            self.kernel,
            dim=dict_t.shape[0],
            inputs=[
                gram_q, phi, gamma, dict_t, int(max_nonzeros), int(over_cap_only), float(ridge_rel),
                self.delta_t, self.lin,
            ],
            device=self.device,
        )

    def run(self, gram_q, phi, gamma, dict_t, max_nonzeros: int, ridge_rel: float = 1e-10) -> None:
        """One Jacobi sweep over the columns plus the exact line search; updates ``dict_t`` in place."""
        self._columns(gram_q, phi, gamma, dict_t, max_nonzeros, 0, ridge_rel)
        wp.launch(_line_quad, dim=dict_t.shape[0], inputs=[gram_q, phi, self.delta_t, self.quad], device=self.device)
        wp.utils.array_sum(self.lin, out=self.lin_sum)
        wp.utils.array_sum(self.quad, out=self.quad_sum)
        wp.launch(_line_alpha, dim=1, inputs=[self.lin_sum, self.quad_sum, 0, self.alpha], device=self.device)
        wp.launch(_apply_columns, dim=dict_t.shape[0], inputs=[self.alpha, self.delta_t, dict_t], device=self.device)

    def cap(self, gram_q, phi, gamma, dict_t, max_nonzeros: int, ridge_rel: float = 1e-10) -> None:
        """Re-solve, within the cap, the columns with more than ``max_nonzeros`` nonzeros."""
        self._columns(gram_q, phi, gamma, dict_t, max_nonzeros, 1, ridge_rel)
        wp.launch(_line_alpha, dim=1, inputs=[self.lin_sum, self.quad_sum, 1, self.alpha], device=self.device)
        wp.launch(_apply_columns, dim=dict_t.shape[0], inputs=[self.alpha, self.delta_t, dict_t], device=self.device)


@wp.kernel
def _revive(
    phi: wp.array2d(dtype=wp.mat44d),
    errors: wp.array(dtype=wp.float64),
    rig_indices: wp.array2d(dtype=wp.int32),
    rig_weights: wp.array2d(dtype=wp.float64),
    picked: wp.array(dtype=wp.int32),
    dict_t: wp.array2d(dtype=wp.float64),
    indices: wp.array2d(dtype=wp.int32),
    coeffs: wp.array2d(dtype=wp.float64),
):
    # One thread: every unused virtual bone becomes the weights of the worst-fit
    # vertex not yet taken, and that vertex moves onto it (its error drops to 0).
    n = errors.shape[0]
    for i in range(n):
        picked[i] = 0
    for a in range(dict_t.shape[0]):
        if _occupied(phi[a, a]) == 0:
            worst = int(-1)
            for i in range(n):
                if picked[i] == 0 and errors[i] > wp.float64(0.0):
                    if worst < 0 or errors[i] > errors[worst]:
                        worst = i
            if worst >= 0:
                picked[worst] = 1
                for p in range(dict_t.shape[1]):
                    dict_t[a, p] = wp.float64(0.0)
                total = wp.float64(0.0)
                for k in range(rig_indices.shape[1]):
                    total += rig_weights[worst, k]
                for k in range(rig_indices.shape[1]):
                    j = rig_indices[worst, k]
                    dict_t[a, j] = dict_t[a, j] + rig_weights[worst, k] / total
                keep = indices[worst, 0]
                if keep == a:
                    keep = indices[worst, 1]
                indices[worst, 0] = a
                indices[worst, 1] = keep
                coeffs[worst, 0] = wp.float64(1.0)
                coeffs[worst, 1] = wp.float64(0.0)


def revive(phi, errors, rig_indices, rig_weights, picked, dict_t, indices, coeffs) -> None:
    """Re-seed unused virtual bones (``Φ_aa = 0``) at the worst-fit vertices (one thread, on the device)."""
    wp.launch(
        _revive,
        dim=1,
        inputs=[phi, errors, rig_indices, rig_weights, picked, dict_t, indices, coeffs],
        device=dict_t.device,
    )


def sized_kernels(bone_counts=(8, 16, 24, 32)) -> list:
    """The per-size kernels of a two-layer compression of up to these bone counts (for shipping)."""
    return [_coefficient_kernel(CANDIDATES), *(_column_kernel(solve_size_for(b)) for b in bone_counts)]
