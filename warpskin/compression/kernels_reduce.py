"""Kernels of the weight reduction: the best K-subset of a vertex's bones.

:func:`best_subsets` tries, per vertex, every K-subset of its own bones (an
exact simplex QP each, in the metric ``G_i[j, k] = ṽ_i^T Q_jk ṽ_i`` of the
deformation over the animation) and keeps the best answer against an incumbent.
"""

import functools

import warp as wp

from ..kernels.binaries import OPTIONS
from ..kernels.common import homogeneous, quad, simplex_funcs
from ..kernels.launch import launch

wp.set_module_options(OPTIONS)


# ------------------------------------------------- reduction: best K-subset


@functools.cache
def _subset_kernel(solve_size: int):
    """Per vertex, the best K of its (at most ``solve_size``) bones by exhaustive search."""
    S = solve_size
    simplex_qp, objective, vec_s, ivec_s, mat_s = simplex_funcs(S, "unique")

    @wp.kernel(module="unique", module_options=OPTIONS)  # a module per size, cached whatever else a process built
    def best_subset(
        offset: int,
        rest: wp.array(dtype=wp.vec3d),
        indices: wp.array2d(dtype=wp.int32),
        weights: wp.array2d(dtype=wp.float64),
        gram_q: wp.array2d(dtype=wp.mat44d),
        budget: int,
        ridge_rel: wp.float64,
        new_indices: wp.array2d(dtype=wp.int32),
        new_weights: wp.array2d(dtype=wp.float64),
        errors: wp.array(dtype=wp.float64),
    ):
        # Target: the rig's own motion of the vertex, sum_s w_s M_js ṽ; the error of
        # weights x on bones J is (x - w)^T G (x - w) with G_ab = ṽ^T Q_ab ṽ.
        i = wp.tid() + offset
        kd = indices.shape[1]
        k_out = new_indices.shape[1]
        vh = homogeneous(rest[i])
        # The vertex's bones by contribution w_s^2 G_ss, largest first, at most S.
        sel = ivec_s()
        n_sel = int(0)
        last_val = wp.float64(1e300)
        last_slot = int(-1)
        for r in range(S):
            best = int(-1)
            best_val = wp.float64(0.0)
            for s in range(kd):
                w = weights[i, s]
                if w > wp.float64(0.0):
                    j = indices[i, s]
                    val = w * w * quad(gram_q[j, j], vh)
                    later = val < last_val or (val == last_val and s > last_slot)
                    if later and (best < 0 or val > best_val):
                        best = s
                        best_val = val
            if best >= 0:
                sel[n_sel] = best
                n_sel += 1
                last_val = best_val
                last_slot = best
        k = wp.min(k_out, n_sel)
        # Fewer bones when there are too many subsets to try: C(m, k) <= budget.
        m = n_sel
        searching = int(1)
        while searching != 0 and m > k:
            c = wp.float64(1.0)
            for r in range(k):
                c = c * wp.float64(m - r) / wp.float64(r + 1)
            if c > wp.float64(budget):
                m -= 1
            else:
                searching = 0
        gram = mat_s()
        rhs = vec_s()
        scale = wp.float64(0.0)
        for a in range(m):
            ja = indices[i, sel[a]]
            for b in range(m):
                gram[a, b] = quad(gram_q[ja, indices[i, sel[b]]], vh)
            acc = wp.float64(0.0)
            for s in range(kd):
                w = weights[i, s]
                if w > wp.float64(0.0):
                    acc += w * quad(gram_q[ja, indices[i, s]], vh)
            rhs[a] = acc
            scale += gram[a, a]
        const = wp.float64(0.0)
        for s in range(kd):
            for t in range(kd):
                ws = weights[i, s]
                wt = weights[i, t]
                if ws > wp.float64(0.0) and wt > wp.float64(0.0):
                    const += ws * wt * quad(gram_q[indices[i, s], indices[i, t]], vh)
        scale = scale / wp.float64(wp.max(m, 1))
        ridge = ridge_rel * scale + wp.float64(1e-300)
        tol = wp.float64(1e-12) * scale
        best_obj = wp.float64(0.0)
        best_x = vec_s()
        found = int(0)
        # Every k-bit mask of m bits, in order (Gosper's hack).
        mask = (1 << k) - 1
        while k > 0 and mask < (1 << m):
            allowed = ivec_s()
            for a in range(m):
                if (mask >> a) & 1 != 0:
                    allowed[a] = 1
            x = simplex_qp(gram, rhs, allowed, ridge, tol)
            obj = objective(gram, rhs, x)
            if found == 0 or obj < best_obj:
                best_obj = obj
                best_x = x
                found = 1
            low = mask & (-mask)
            ripple = mask + low
            mask = (((ripple ^ mask) >> 2) // low) | ripple
        # The incumbent (the SSDR weight solve's answer, already in new_*): keep it if better.
        inc = wp.float64(0.0)
        for s in range(k_out):
            xs = new_weights[i, s]
            if xs != wp.float64(0.0):
                js = new_indices[i, s]
                g = wp.float64(0.0)
                for t in range(kd):
                    if weights[i, t] > wp.float64(0.0):
                        g += weights[i, t] * quad(gram_q[js, indices[i, t]], vh)
                inc -= wp.float64(2.0) * xs * g
                for u in range(k_out):
                    xu = new_weights[i, u]
                    if xu != wp.float64(0.0):
                        inc += xs * xu * quad(gram_q[js, new_indices[i, u]], vh)
        if found != 0 and best_obj < inc:
            total = wp.float64(0.0)
            for a in range(m):
                total += best_x[a]
            used = ivec_s()
            for s in range(k_out):
                pick = int(-1)
                for a in range(m):
                    if used[a] == 0 and best_x[a] > wp.float64(0.0):
                        if pick < 0 or best_x[a] > best_x[pick]:
                            pick = a
                if pick >= 0:
                    used[pick] = 1
                    new_indices[i, s] = indices[i, sel[pick]]
                    new_weights[i, s] = best_x[pick] / total
                else:
                    new_indices[i, s] = indices[i, sel[0]]
                    new_weights[i, s] = wp.float64(0.0)
            inc = best_obj
        errors[i] = wp.max(inc + const, wp.float64(0.0))

    return best_subset


#: Most bones of a vertex the exhaustive K-subset search looks at.
SUBSET_BONES = 16


def best_subsets(rest, indices, weights, gram_q, new_indices, new_weights, errors, budget: int = 256,
                 ridge_rel: float = 1e-10) -> None:
    """Improve K-sparse weights by an exhaustive search over K-subsets of each vertex's own bones.

    ``indices``/``weights`` [N, K_in] are the rig (distinct bones per vertex);
    ``new_indices``/``new_weights`` [N, K] hold an incumbent answer (e.g. the
    SSDR weight solve's) and are overwritten where a subset does better: of the
    vertex's bones (at most :data:`SUBSET_BONES`, largest contribution
    ``w^2 G_jj`` first, fewer while more than ``budget`` subsets would be
    tried), every K-subset is solved exactly (non-negative, affine) in the
    vertex's deformation metric. ``errors`` [N]: the result's squared error
    against the rig's own motion of the vertex.
    """
    size = 8 if min(indices.shape[1], SUBSET_BONES) <= 8 else SUBSET_BONES
    launch(
        _subset_kernel(size),
        dim=rest.shape[0],
        inputs=[rest, indices, weights, gram_q, int(budget), float(ridge_rel), new_indices, new_weights, errors],
        device=rest.device,
    )


def sized_kernels() -> list:
    """The per-size kernels of the reduction's subset search (for shipping)."""
    return [_subset_kernel(8), _subset_kernel(SUBSET_BONES)]
