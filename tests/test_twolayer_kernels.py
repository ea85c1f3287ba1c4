"""Part III kernels (``warpskin.kernels.twolayer``) against small numpy references.

Playback (dense, K-sparse and two-layer LBS, float32) and the two-layer
solver's pieces (metric products, virtual-bone grams, the per-vertex pair
solve, the dictionary sums and step). Every test goes through the launchers,
is seeded, and runs once per available device (``device`` fixture).
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from scipy.spatial.transform import Rotation

from warpskin.ssdr import kernels_moments as km
from warpskin.compression import kernels_reduce
from warpskin.compression import kernels_twolayer as k2
from warpskin.kernels import common
from warpskin.kernels.segments import build_segments
from warpskin.model import Skinning, TwoLayer

# --------------------------------------------------------------------- helpers


def rigid(frame_count: int, bone_count: int, rng) -> np.ndarray:
    m = np.tile(np.eye(4), (frame_count, bone_count, 1, 1))
    seed = int(rng.integers(1 << 30))
    m[..., :3, :3] = Rotation.random(frame_count * bone_count, random_state=seed).as_matrix().reshape(
        frame_count, bone_count, 3, 3
    )
    m[..., :3, 3] = rng.normal(size=(frame_count, bone_count, 3))
    return m


def simplex_columns(rows: int, cols: int, nonzeros: int, rng) -> np.ndarray:
    """[rows, cols], every column non-negative with ``nonzeros`` entries summing to one."""
    d = np.zeros((rows, cols))
    for c in range(cols):
        pick = rng.choice(rows, size=min(nonzeros, rows), replace=False)
        d[pick, c] = rng.dirichlet(np.ones(pick.size))
    return d


def random_two_layer(n: int, t: int, b: int, v: int, rng, nonzeros: int = 3) -> TwoLayer:
    dictionary = simplex_columns(b, v, nonzeros, rng)
    indices = np.stack([rng.choice(v, size=2, replace=False) for _ in range(n)]).astype(np.int32)
    s = rng.uniform(-0.2, 1.2, size=n)
    coefficients = np.stack([s, 1.0 - s], axis=1)
    return TwoLayer(rng.normal(size=(n, 3)), dictionary, indices, coefficients, rigid(t, b, rng))


def sparse_rig(n: int, b: int, k: int, rng) -> tuple[np.ndarray, np.ndarray]:
    idx = np.stack([rng.choice(b, size=k, replace=False) for _ in range(n)]).astype(np.int32)
    w = rng.random((n, k)) + 0.05
    w[:, 1:][rng.random((n, k - 1)) < 0.3] = 0.0
    w /= w.sum(axis=1, keepdims=True)
    return idx, w


def metric_blocks(transforms: np.ndarray) -> np.ndarray:
    """``Q_jk = sum_t M_tj^T M_tk`` over the three point rows, [B, B, 4, 4] (numpy reference)."""
    m = transforms[:, :, :3, :]
    return np.einsum("tjxa,tkxb->jkab", m, m)


def vertex_metric(q: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """``G_i[j, k] = ṽ_i^T Q_jk ṽ_i``, [N, B, B]."""
    vh = np.concatenate([rest, np.ones((rest.shape[0], 1))], axis=1)
    return np.einsum("na,jkab,nb->njk", vh, q, vh)


# -------------------------------------------------------------------- playback


def test_dense_and_sparse_lbs_match_numpy(device):
    rng = np.random.default_rng(0)
    n, t, b, k = 301, 5, 7, 3
    rest = rng.normal(size=(n, 3))
    transforms = rigid(t, b, rng)
    idx, w = sparse_rig(n, b, k, rng)
    sk = Skinning(rest, idx, w, transforms)
    expected = sk.skin()
    rest_wp = wp.array(rest, dtype=wp.vec3, device=device)
    xf = wp.array(transforms.astype(np.float32), dtype=wp.mat44, device=device)
    dense = common.skin_dense(rest_wp, wp.array(sk.dense_weights().astype(np.float32), device=device), xf).numpy()
    sparse = common.skin_sparse(
        rest_wp, wp.array(idx, dtype=wp.int32, device=device), wp.array(w.astype(np.float32), device=device), xf
    ).numpy()
    np.testing.assert_allclose(dense, expected, atol=2e-5)
    np.testing.assert_allclose(sparse, expected, atol=2e-5)


def test_two_layer_lbs_matches_numpy(device):
    rng = np.random.default_rng(1)
    tl = random_two_layer(257, 4, 6, 5, rng)
    joints, weights = tl.dictionary_slots()
    xf = wp.array(tl.transforms.astype(np.float32), dtype=wp.mat44, device=device)
    virtual = common.blend_virtual_bones(
        wp.array(joints, dtype=wp.int32, device=device), wp.array(weights.astype(np.float32), device=device), xf
    )
    np.testing.assert_allclose(virtual.numpy(), tl.virtual_transforms(), atol=1e-5)
    out = common.skin_sparse(
        wp.array(tl.rest, dtype=wp.vec3, device=device),
        wp.array(tl.indices, dtype=wp.int32, device=device),
        wp.array(tl.coefficients.astype(np.float32), device=device),
        virtual,
    ).numpy()
    np.testing.assert_allclose(out, tl.skin(), atol=2e-5)
    # The same points as ordinary LBS with the product D·A.
    np.testing.assert_allclose(tl.skin(), tl.skinning().skin(), atol=1e-10)


def test_playback_without_vertices_or_frames(device):
    xf = wp.zeros((3, 2), dtype=wp.mat44, device=device)
    empty = wp.zeros(0, dtype=wp.vec3, device=device)
    assert common.skin_dense(empty, wp.zeros((0, 2), dtype=wp.float32, device=device), xf).shape == (3, 0)
    assert common.skin_sparse(
        empty, wp.zeros((0, 2), dtype=wp.int32, device=device), wp.zeros((0, 2), dtype=wp.float32, device=device),
        wp.zeros((3, 1), dtype=wp.mat44, device=device),
    ).shape == (3, 0)
    none = wp.zeros((0, 2), dtype=wp.mat44, device=device)
    rest = wp.zeros(4, dtype=wp.vec3, device=device)
    assert common.skin_sparse(
        rest, wp.zeros((4, 1), dtype=wp.int32, device=device), wp.ones((4, 1), dtype=wp.float32, device=device), none
    ).shape == (0, 4)


# ------------------------------------------------------------- solver pieces


def test_rig_products_and_virtual_gram(device):
    rng = np.random.default_rng(2)
    n, t, b, v = 40, 6, 5, 4
    rest = rng.normal(size=(n, 3))
    transforms = rigid(t, b, rng)
    idx, w = sparse_rig(n, b, 3, rng)
    dictionary = simplex_columns(b, v, 3, rng)
    q_wp = km.transform_gram(wp.array(transforms, dtype=wp.mat44d, device=device))
    q = metric_blocks(transforms)
    np.testing.assert_allclose(q_wp.numpy(), q, atol=1e-9)
    products, rig_sq = k2.rig_products(
        wp.array(rest, dtype=wp.vec3d, device=device), wp.array(idx, dtype=wp.int32, device=device),
        wp.array(w, dtype=wp.float64, device=device), q_wp,
    )
    g = vertex_metric(q, rest)
    dense = Skinning(rest, idx, w, transforms).dense_weights()
    y = np.einsum("njk,nk->nj", g, dense)
    np.testing.assert_allclose(products.numpy(), y, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(rig_sq.numpy(), (y * dense).sum(axis=1), rtol=1e-10)
    # |w|_G^2 is the vertex's trajectory energy (three point rows only).
    traj = Skinning(rest, idx, w, transforms).skin()
    np.testing.assert_allclose(rig_sq.numpy(), (traj**2).sum(axis=(0, 2)), rtol=1e-9)
    qv = k2.virtual_gram(wp.array(dictionary.T.copy(), dtype=wp.float64, device=device), q_wp).numpy()
    np.testing.assert_allclose(qv, np.einsum("ja,kb,jkxy->abxy", dictionary, dictionary, q), atol=1e-9)


def brute_force_pair(w, dictionary, g, extrapolate):
    """Best (pair, s) over every pair of virtual bones for one vertex (metric g [B, B])."""
    best = (np.inf, None, None, None)
    v = dictionary.shape[1]
    for a in range(v):
        for b in range(a + 1, v):
            da, db = dictionary[:, a], dictionary[:, b]
            u = da - db
            r = db - w
            curv = u @ g @ u
            s = -(r @ g @ u) / curv if curv > 1e-14 else 1.0
            lo, hi = 0.0, 1.0
            if extrapolate:
                with np.errstate(divide="ignore"):
                    lo = max([-db[j] / u[j] for j in range(len(u)) if u[j] > 0] + [-np.inf])
                    hi = min([db[j] / -u[j] for j in range(len(u)) if u[j] < 0] + [np.inf])
            s = float(np.clip(s, lo, hi))
            res = r + s * u
            e = res @ g @ res
            if e < best[0]:
                best = (e, a, b, s)
    return best


@pytest.mark.parametrize("extrapolate", [True, False])
def test_coefficients_find_the_best_pair(device, extrapolate):
    rng = np.random.default_rng(3)
    n, t, b, v = 60, 5, 6, 6
    rest = rng.normal(size=(n, 3))
    transforms = rigid(t, b, rng)
    idx, w = sparse_rig(n, b, 4, rng)
    dictionary = simplex_columns(b, v, 3, rng)
    q = metric_blocks(transforms)
    q_wp = wp.array(q, dtype=wp.mat44d, device=device)
    rest_wp = wp.array(rest, dtype=wp.vec3d, device=device)
    products, rig_sq = k2.rig_products(
        rest_wp, wp.array(idx, dtype=wp.int32, device=device), wp.array(w, dtype=wp.float64, device=device), q_wp
    )
    dict_t = wp.array(dictionary.T.copy(), dtype=wp.float64, device=device)
    gram_v = k2.virtual_gram(dict_t, q_wp)
    # No mesh neighbours; every virtual bone offered as a candidate: the search is exhaustive.
    offsets = wp.zeros(n + 1, dtype=wp.int32, device=device)
    adj = wp.zeros(1, dtype=wp.int32, device=device)
    extra = wp.array(np.tile(np.arange(v, dtype=np.int32), (n, 1)), dtype=wp.int32, device=device)
    old = wp.array(np.tile(np.array([0, 1], np.int32), (n, 1)), dtype=wp.int32, device=device)
    new_idx = wp.zeros((n, 2), dtype=wp.int32, device=device)
    new_c = wp.zeros((n, 2), dtype=wp.float64, device=device)
    errors = wp.zeros(n, dtype=wp.float64, device=device)
    k2.solve_coefficients(
        rest_wp, products, rig_sq, dict_t, gram_v, offsets, adj, extra, old, new_idx, new_c, errors,
        extrapolate=extrapolate,
    )
    got_idx, got_c, got_e = new_idx.numpy(), new_c.numpy(), errors.numpy()
    dense = Skinning(rest, idx, w, transforms).dense_weights()
    g = vertex_metric(q, rest)
    for i in range(n):
        e, a, bb, s = brute_force_pair(dense[i], dictionary, g[i], extrapolate)
        assert got_e[i] == pytest.approx(e, rel=1e-7, abs=1e-9)
        assert got_idx[i, 0] != got_idx[i, 1]
        assert got_c[i].sum() == pytest.approx(1.0, abs=1e-12)
        approx = got_c[i, 0] * dictionary[:, got_idx[i, 0]] + got_c[i, 1] * dictionary[:, got_idx[i, 1]]
        assert approx.min() >= -1e-12  # D·A stays a valid (non-negative) weight row
        if not extrapolate:
            assert got_c[i].min() >= 0.0
        res = approx - dense[i]
        assert res @ g[i] @ res == pytest.approx(e, rel=1e-6, abs=1e-9)
        assert abs(got_c[i, 0]) >= abs(got_c[i, 1])


def test_partner_scan_finds_partners_outside_the_candidates(device):
    rng = np.random.default_rng(4)
    n, b, v = 50, 6, 7
    rest = rng.normal(size=(n, 3))
    dictionary = simplex_columns(b, v, 3, rng)
    # Every vertex exactly on a random pair: the best pair has error 0.
    pairs = np.stack([rng.choice(v, size=2, replace=False) for _ in range(n)])
    s = rng.uniform(0.1, 0.9, size=n)
    dense = s[:, None] * dictionary.T[pairs[:, 0]] + (1 - s)[:, None] * dictionary.T[pairs[:, 1]]
    idx = np.tile(np.arange(b, dtype=np.int32), (n, 1))
    q = np.zeros((b, b, 4, 4))
    q[np.arange(b), np.arange(b), 3, 3] = 1.0  # the plain weight metric
    q_wp = wp.array(q, dtype=wp.mat44d, device=device)
    rest_wp = wp.array(rest, dtype=wp.vec3d, device=device)
    products, rig_sq = k2.rig_products(
        rest_wp, wp.array(idx, dtype=wp.int32, device=device), wp.array(dense, dtype=wp.float64, device=device), q_wp
    )
    dict_t = wp.array(dictionary.T.copy(), dtype=wp.float64, device=device)
    gram_v = k2.virtual_gram(dict_t, q_wp)
    # Candidates: the true first member only (own slot 0) and a wrong partner.
    wrong = (pairs[:, 1] + 1) % v
    wrong = np.where(wrong == pairs[:, 0], (wrong + 1) % v, wrong)
    old = wp.array(np.stack([pairs[:, 0], wrong], axis=1).astype(np.int32), dtype=wp.int32, device=device)
    extra = wp.full((n, 1), -1, dtype=wp.int32, device=device)
    offsets = wp.zeros(n + 1, dtype=wp.int32, device=device)
    adj = wp.zeros(1, dtype=wp.int32, device=device)
    out = [wp.zeros((n, 2), dtype=wp.int32, device=device), wp.zeros((n, 2), dtype=wp.float64, device=device)]
    errors = wp.zeros(n, dtype=wp.float64, device=device)
    args = (rest_wp, products, rig_sq, dict_t, gram_v, offsets, adj, extra, old, out[0], out[1], errors)
    k2.solve_coefficients(*args, partner_scan=False)
    assert errors.numpy().max() > 1e-6
    k2.solve_coefficients(*args, partner_scan=True)
    assert errors.numpy().max() < 1e-12
    assert set(map(tuple, np.sort(out[0].numpy(), axis=1))) <= set(map(tuple, np.sort(pairs, axis=1)))
    # The scan also leaves the best single virtual bones as next round's candidates.
    assert (extra.numpy()[:, 0] >= 0).all()


def dictionary_problem(device, seed=5, n=80, t=5, b=6, v=5):
    rng = np.random.default_rng(seed)
    rest = rng.normal(size=(n, 3))
    transforms = rigid(t, b, rng)
    idx, w = sparse_rig(n, b, 4, rng)
    dictionary = simplex_columns(b, v, 3, rng)
    pairs = np.stack([rng.choice(v, size=2, replace=False) for _ in range(n)]).astype(np.int32)
    s = rng.uniform(-0.1, 1.1, size=n)
    s[:5] = 1.0  # some vertices on one virtual bone (second coefficient 0)
    coeffs = np.stack([s, 1 - s], axis=1)
    q = metric_blocks(transforms)
    return rest, idx, w, dictionary, pairs, coeffs, q


def objective(dense, dictionary, pairs, coeffs, g):
    approx = coeffs[:, :1] * dictionary.T[pairs[:, 0]] + coeffs[:, 1:] * dictionary.T[pairs[:, 1]]
    r = approx - dense
    return float(np.einsum("nj,njk,nk->", r, g, r))


def dictionary_sums_on(device, rest, idx, w, pairs, coeffs, q, v):
    """The solver's set-up on ``device`` for V = ``v``: (Q, rig products y, Φ, γ) as Warp arrays."""
    b = q.shape[0]
    q_wp = wp.array(q, dtype=wp.mat44d, device=device)
    rest_wp = wp.array(rest, dtype=wp.vec3d, device=device)
    products, _ = k2.rig_products(
        rest_wp, wp.array(idx, dtype=wp.int32, device=device), wp.array(w, dtype=wp.float64, device=device), q_wp
    )
    ind = wp.array(pairs, dtype=wp.int32, device=device)
    cf = wp.array(coeffs, dtype=wp.float64, device=device)
    segments = build_segments(ind, k2.slot_magnitudes(cf), v)
    phi = wp.zeros((v, v), dtype=wp.mat44d, device=device)
    gamma = wp.zeros((v, b), dtype=wp.float64, device=device)
    k2.dictionary_sums(rest_wp, ind, cf, products, segments, phi, gamma)
    return q_wp, products, phi, gamma


def test_dictionary_sums_match_numpy(device):
    rest, idx, w, dictionary, pairs, coeffs, q = dictionary_problem(device)
    n, v = rest.shape[0], dictionary.shape[1]
    q_wp, products, phi, gamma = dictionary_sums_on(device, rest, idx, w, pairs, coeffs, q, v)
    a = np.zeros((n, v))
    np.add.at(a, (np.arange(n)[:, None].repeat(2, 1), pairs), coeffs)
    vh = np.concatenate([rest, np.ones((n, 1))], axis=1)
    np.testing.assert_allclose(phi.numpy(), np.einsum("na,nb,nx,ny->abxy", a, a, vh, vh), atol=1e-10)
    np.testing.assert_allclose(gamma.numpy(), a.T @ products.numpy(), atol=1e-10)


@pytest.mark.parametrize("cap", [6, 2])
def test_dictionary_step_descends_to_column_optimality(device, cap):
    rest, idx, w, dictionary, pairs, coeffs, q = dictionary_problem(device, seed=6)
    n, v, b = rest.shape[0], dictionary.shape[1], dictionary.shape[0]
    dense = Skinning(rest, idx, w, np.tile(np.eye(4), (1, b, 1, 1))).dense_weights()
    g = vertex_metric(q, rest)
    q_wp, products, phi, gamma = dictionary_sums_on(device, rest, idx, w, pairs, coeffs, q, v)
    dict_t = wp.array(dictionary.T.copy(), dtype=wp.float64, device=device)
    step = k2.DictionaryStep(v, b, device)
    before = objective(dense, dictionary, pairs, coeffs, g)
    for _ in range(60):
        step.run(q_wp, phi, gamma, dict_t, cap)
        d = dict_t.numpy().T
        after = objective(dense, d, pairs, coeffs, g)
        assert after <= before * (1 + 1e-12) + 1e-12  # never rises
        before = after
    if cap < b:
        step.cap(q_wp, phi, gamma, dict_t, cap)
        d = dict_t.numpy().T
    assert d.min() >= 0.0
    np.testing.assert_allclose(d.sum(axis=0), 1.0, atol=1e-12)
    assert (np.count_nonzero(d, axis=0) <= cap).all()
    if cap == b:
        # Block optimality (KKT of each column's simplex QP with the others fixed).
        a = np.zeros((n, v))
        np.add.at(a, (np.arange(n)[:, None].repeat(2, 1), pairs), coeffs)
        for col in range(v):
            h_mat = np.einsum("n,njk->jk", a[:, col] ** 2, g)
            others = (a @ d.T) - a[:, col : col + 1] * d[:, col][None]
            h_vec = np.einsum("n,njk,nk->j", a[:, col], g, dense - others)
            grad = h_mat @ d[:, col] - h_vec
            lam = -grad[d[:, col] > 0].mean()
            scale = np.abs(h_mat).max()
            np.testing.assert_allclose(grad[d[:, col] > 0] + lam, 0.0, atol=1e-6 * scale)
            assert (grad + lam >= -1e-6 * scale).all()


def simplex_qp_reference(gram, rhs):
    """min x^T G x - 2 h^T x over the simplex, by SLSQP (tight tolerances)."""
    from scipy.optimize import minimize

    k = rhs.size
    res = minimize(
        lambda x: x @ gram @ x - 2 * rhs @ x, np.full(k, 1.0 / k), jac=lambda x: 2 * gram @ x - 2 * rhs,
        bounds=[(0, None)] * k, constraints=[{"type": "eq", "fun": lambda x: x.sum() - 1, "jac": lambda x: np.ones(k)}],
        method="SLSQP", options={"ftol": 1e-15, "maxiter": 1000},
    )
    return res.fun


@pytest.mark.parametrize("budget", [256, 1])
def test_best_subsets_is_the_exhaustive_optimum(device, budget):
    import itertools

    rng = np.random.default_rng(7)
    n, t, b, k_in, k = 24, 6, 7, 6, 3
    rest = rng.normal(size=(n, 3))
    transforms = rigid(t, b, rng)
    idx = np.stack([rng.choice(b, size=k_in, replace=False) for _ in range(n)]).astype(np.int32)
    w = rng.dirichlet(np.ones(k_in), size=n)
    q = metric_blocks(transforms)
    g = vertex_metric(q, rest)
    # Incumbent: plain truncation.
    order = np.argsort(-w, axis=1)[:, :k]
    t_idx = np.take_along_axis(idx, order, axis=1)
    t_w = np.take_along_axis(w, order, axis=1)
    t_w /= t_w.sum(axis=1, keepdims=True)
    new_idx = wp.array(t_idx, dtype=wp.int32, device=device)
    new_w = wp.array(t_w, dtype=wp.float64, device=device)
    errors = wp.zeros(n, dtype=wp.float64, device=device)
    kernels_reduce.best_subsets(
        wp.array(rest, dtype=wp.vec3d, device=device), wp.array(idx, dtype=wp.int32, device=device),
        wp.array(w, dtype=wp.float64, device=device), wp.array(q, dtype=wp.mat44d, device=device),
        new_idx, new_w, errors, budget=budget,
    )
    got_idx, got_w, got_e = new_idx.numpy(), new_w.numpy(), errors.numpy()
    for i in range(n):
        gi = g[i][np.ix_(idx[i], idx[i])]
        const = w[i] @ gi @ w[i]
        best = min(
            simplex_qp_reference(gi[np.ix_(s, s)], (gi @ w[i])[list(s)]) + const
            for s in map(list, itertools.combinations(range(k_in), k))
        )
        dense_got = np.zeros(b)
        np.add.at(dense_got, got_idx[i], got_w[i])
        dense_rig = np.zeros(b)
        dense_rig[idx[i]] = w[i]
        dense_trunc = np.zeros(b)
        dense_trunc[t_idx[i]] = t_w[i]
        full = g[i]
        err = (dense_got - dense_rig) @ full @ (dense_got - dense_rig)
        trunc = (dense_trunc - dense_rig) @ full @ (dense_trunc - dense_rig)
        assert got_e[i] == pytest.approx(err, rel=1e-6, abs=1e-10)
        assert err <= trunc * (1 + 1e-9) + 1e-12  # never worse than the incumbent
        assert (got_w[i] >= 0).all() and got_w[i].sum() == pytest.approx(1.0)
        assert np.count_nonzero(got_w[i]) <= k
        if budget >= 20:  # C(6, 3) = 20 subsets: the search is exhaustive
            assert err == pytest.approx(best, rel=1e-6, abs=1e-9)
