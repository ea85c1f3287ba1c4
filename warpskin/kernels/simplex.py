"""An exact least-squares solve over the probability simplex, for per-thread use.

``simplex_qp(gram, rhs, allowed, ridge, tol)`` minimises ``x^T gram x - 2 rhs^T x``
over ``x >= 0``, ``sum x = 1``, ``x = 0`` where ``allowed`` is 0: the
Lawson-Hanson active set with the affinity constraint carried by a Lagrange
multiplier, each equality solve a Cholesky factorisation of the passive block
only (usually 1-4 unknowns), so the KKT conditions hold to round-off. Shared by
the skinning weight solve (kernels/weights.py) and the two-layer dictionary
update (kernels/twolayer.py).
"""

import functools

import warp as wp

wp.set_module_options({"enable_backward": False})


@functools.cache
def simplex_funcs(solve_size: int):
    """The solver for at most ``solve_size`` unknowns: ``(simplex_qp, objective, vec, ivec, mat)``.

    ``simplex_qp(gram, rhs, allowed, ridge, tol)`` minimises ``x^T gram x - 2 rhs^T x``
    over ``x >= 0``, ``sum x = 1``, ``x = 0`` where ``allowed`` is 0: Lawson-Hanson
    active set with the affinity constraint carried by a Lagrange multiplier, so the
    KKT conditions hold to round-off.
    """
    S = solve_size
    vec_s = wp.types.vector(length=S, dtype=wp.float64)
    ivec_s = wp.types.vector(length=S, dtype=wp.int32)
    mat_s = wp.types.matrix(shape=(S, S), dtype=wp.float64)

    @wp.func
    def equality_solve(gram: mat_s, rhs: vec_s, passive: ivec_s, ridge: wp.float64) -> vec_s:
        # min x^T H x - 2 h^T x  s.t. sum(x) = 1 on the passive set: x = H^-1 (h - lam 1),
        # by a Cholesky factorisation of the passive block.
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
            low[c, c] = d
            for r in range(c + 1, m):
                x = gram[idx[r], idx[c]]
                for k in range(c):
                    x -= low[r, k] * low[c, k]
                low[r, c] = x / d
        y1 = vec_s()
        y2 = vec_s()
        for r in range(m):
            x1 = rhs[idx[r]]
            x2 = wp.float64(1.0)
            for k in range(r):
                x1 -= low[r, k] * y1[k]
                x2 -= low[r, k] * y2[k]
            y1[r] = x1 / low[r, r]
            y2[r] = x2 / low[r, r]
        s1 = wp.float64(0.0)
        s2 = wp.float64(0.0)
        for rr in range(m):
            r = m - 1 - rr
            x1 = y1[r]
            x2 = y2[r]
            for k in range(r + 1, m):
                x1 -= low[k, r] * y1[k]
                x2 -= low[k, r] * y2[k]
            y1[r] = x1 / low[r, r]
            y2[r] = x2 / low[r, r]
            s1 += y1[r]
            s2 += y2[r]
        lam = (s1 - wp.float64(1.0)) / s2
        out = vec_s()
        for r in range(m):
            out[idx[r]] = y1[r] - lam * y2[r]
        return out

    @wp.func
    def simplex_qp(gram: mat_s, rhs: vec_s, allowed: ivec_s, ridge: wp.float64, tol: wp.float64) -> vec_s:
        # Lawson-Hanson active set on {x >= 0, sum x = 1}, from the best single entry.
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
        for outer in range(2 * S + 2):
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
            for inner in range(S + 1):
                z = equality_solve(gram, rhs, passive, ridge)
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
        return x

    @wp.func
    def objective(gram: mat_s, rhs: vec_s, x: vec_s) -> wp.float64:
        return wp.dot(x, gram * x) - wp.float64(2.0) * wp.dot(rhs, x)

    return simplex_qp, objective, vec_s, ivec_s, mat_s
