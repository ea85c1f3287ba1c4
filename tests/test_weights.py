"""The per-vertex weight solve (``kernels.weights.solve_weights``) against exact references.

Vertex i minimises ``|A_i w - b_i|^2`` over ``w >= 0, sum w = 1``, at most K
nonzeros, over its candidate bones; ``A_i[:, j] = stack_t(M_tj [v_i; 1])`` is
built here explicitly in numpy (the kernel never forms it). The reference
optimum enumerates every support of at most K candidates and solves the
equality-constrained least squares on each (exact for these small sizes: the
optimum's support is one of them), cross-checked once against scipy's SLSQP.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import warp as wp
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from warpskin.kernels import common as kcommon
from warpskin.ssdr import kernels_moments as km
from warpskin.ssdr import kernels_subspace as kss
from warpskin.ssdr import kernels_weights as kw

# --------------------------------------------------------------------- helpers


def near_transforms(frame_count: int, bone_count: int, rng, spread: float = 0.3) -> np.ndarray:
    """Per frame a common rigid motion, each bone a random rigid deviation from it: blends matter."""
    m = np.tile(np.eye(4), (frame_count, bone_count, 1, 1))
    for t in range(frame_count):
        base = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
        for j in range(bone_count):
            m[t, j, :3, :3] = base @ Rotation.from_rotvec(spread * rng.normal(size=3)).as_matrix()
            m[t, j, :3, 3] = rng.normal(size=3) + spread * rng.normal(size=3)
    return m


def system(rest: np.ndarray, frames: np.ndarray, transforms: np.ndarray, i: int):
    """A (3T x B) and b (3T) of vertex i, float64."""
    vh = np.append(rest[i], 1.0)
    pred = np.einsum("tjab,b->tja", transforms[:, :, :3, :], vh)  # [T, B, 3]
    t, b = pred.shape[:2]
    a = pred.transpose(0, 2, 1).reshape(3 * t, b)
    return a, frames[:, i, :].astype(np.float64).reshape(-1)


def exact_optimum(a: np.ndarray, b: np.ndarray, candidates, k: int):
    """min |A w - b|^2 over w >= 0, sum w = 1, at most k nonzeros, support within candidates."""
    g_full, r_full = a.T @ a, a.T @ b
    best, best_w = np.inf, None
    for size in range(1, min(k, len(candidates)) + 1):
        for support in itertools.combinations(candidates, size):
            s = list(support)
            kkt = np.zeros((size + 1, size + 1))
            kkt[:size, :size] = g_full[np.ix_(s, s)]
            kkt[:size, size] = kkt[size, :size] = 1.0
            sol = np.linalg.lstsq(kkt, np.append(r_full[s], 1.0), rcond=None)[0]
            w = np.zeros(a.shape[1])
            w[s] = sol[:size]
            if (w >= -1e-12).all():
                w = np.maximum(w, 0.0)
                w /= w.sum()
                value = float(np.sum((a @ w - b) ** 2))
                if value < best:
                    best, best_w = value, w
    return best, best_w


def dense_row(indices: np.ndarray, weights: np.ndarray, bone_count: int) -> np.ndarray:
    w = np.zeros(bone_count)
    np.add.at(w, indices, weights)
    return w


class Problem:
    """A weight problem on the device, solved by the launcher; numpy copies kept for checking."""

    def __init__(self, rest, frames, transforms, old_indices, old_weights, extra, device, adj=None, adj_weights=None,
                 **options):  # fmt: skip
        self.rest = np.asarray(rest, np.float64)
        self.frames = np.asarray(frames, np.float32)
        self.transforms = np.asarray(transforms, np.float64)
        self.old_indices = np.asarray(old_indices, np.int32)
        self.old_weights = np.asarray(old_weights, np.float64)
        self.extra = np.asarray(extra, np.int32)
        n = self.rest.shape[0]
        t = self.frames.shape[0]
        self.adj = adj if adj is not None else [[] for _ in range(n)]
        offsets = np.concatenate([[0], np.cumsum([len(x) for x in self.adj])]).astype(np.int32)
        flat = np.array([j for x in self.adj for j in x] or [0], np.int32)
        if adj_weights is None:
            adj_weights = np.zeros(max(int(offsets[-1]), 1))
        self.adj_weights = np.asarray(adj_weights, np.float64)
        d = device
        frames_d = wp.array(self.frames, dtype=wp.vec3, device=d)
        transforms_d = wp.array(self.transforms, dtype=wp.mat44d, device=d)
        # A full-rank trajectory subspace (r = 3T): candidate ranking is exact.
        eye = np.eye(3 * t, dtype=np.float32).reshape(t, 3, 3 * t).transpose(0, 2, 1)
        basis = wp.array(np.ascontiguousarray(eye), dtype=wp.vec3, device=d)
        bone_count = self.transforms.shape[1]
        self.bone_count = bone_count
        self.new_indices = wp.empty(self.old_indices.shape, dtype=wp.int32, device=d)
        self.new_weights = wp.empty(self.old_weights.shape, dtype=wp.float64, device=d)
        self.errors = wp.empty(n, dtype=wp.float64, device=d)
        kw.solve_weights(
            frames_d,
            wp.array(self.rest, dtype=wp.vec3d, device=d),
            transforms_d,
            km.transform_gram(transforms_d),
            kss.project(frames_d, basis),
            kss.bone_basis(basis, transforms_d, bone_count),
            wp.array((self.frames.astype(np.float64) ** 2).sum(axis=(0, 2)), dtype=wp.float64, device=d),
            wp.array(offsets, dtype=wp.int32, device=d),
            wp.array(flat, dtype=wp.int32, device=d),
            wp.array(self.extra, dtype=wp.int32, device=d),
            wp.array(self.old_indices, dtype=wp.int32, device=d),
            wp.array(self.old_weights, dtype=wp.float64, device=d),
            wp.array(self.adj_weights, dtype=wp.float64, device=d),
            self.new_indices,
            self.new_weights,
            self.errors,
            **options,
        )
        self.indices_np = self.new_indices.numpy()
        self.weights_np = self.new_weights.numpy()
        self.errors_np = self.errors.numpy()

    @property
    def vertex_count(self) -> int:
        return self.rest.shape[0]

    def candidates(self, i: int) -> list[int]:
        own = {int(b) for b, w in zip(self.old_indices[i], self.old_weights[i]) if w > 0}
        for nb in self.adj[i]:
            own |= {int(b) for b, w in zip(self.old_indices[nb], self.old_weights[nb]) if w > 0}
        own |= {int(b) for b in self.extra[i] if b >= 0}
        return sorted(own)

    def w(self, i: int) -> np.ndarray:
        return dense_row(self.indices_np[i], self.weights_np[i], self.bone_count)

    def fit_error(self, i: int, w: np.ndarray | None = None) -> float:
        a, b = system(self.rest, self.frames, self.transforms, i)
        w = self.w(i) if w is None else w
        return float(np.sum((a @ w - b) ** 2))


def random_problem(device, seed: int, k: int, own: int, extra: int, n: int = 40, t: int = 8, b: int = 6, noise: float = 0.05,
                   true_bones: int = 3, **options):  # fmt: skip
    """Frames from random 3-bone blends plus noise (not exactly LBS); own + extra candidates per vertex."""
    rng = np.random.default_rng(seed)
    rest = rng.normal(size=(n, 3))
    transforms = near_transforms(t, b, rng)
    true_w = np.zeros((n, b))
    for i in range(n):
        bones = rng.permutation(b)[:true_bones]
        true_w[i, bones] = rng.dirichlet(np.ones(true_bones))
    vh = np.concatenate([rest, np.ones((n, 1))], axis=1)
    frames = np.einsum("ij,tjab,ib->tia", true_w, transforms[:, :, :3, :], vh)
    frames = (frames + noise * rng.normal(size=frames.shape)).astype(np.float32)
    old_indices = np.zeros((n, k), np.int32)
    old_weights = np.zeros((n, k))
    extra_cols = np.full((n, max(extra, 1)), -1, np.int32)
    for i in range(n):
        bones = rng.permutation(b)
        old_indices[i, :own] = bones[:own]
        old_weights[i, :own] = rng.dirichlet(np.ones(own))
        extra_cols[i, :extra] = bones[own : own + extra]
    return Problem(rest, frames, transforms, old_indices, old_weights, extra_cols, device, **options)


def check_constraints(p: Problem, k: int) -> None:
    w = p.weights_np
    assert p.indices_np.shape == (p.vertex_count, k) and w.shape == (p.vertex_count, k)
    assert np.isfinite(w).all() and np.isfinite(p.errors_np).all()
    assert (w >= 0.0).all()
    np.testing.assert_allclose(w.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    assert ((w > 0).sum(axis=1) <= k).all()
    assert (np.diff(w, axis=1) <= 0.0).all(), "slots are written largest weight first"
    for i in range(p.vertex_count):
        used = p.indices_np[i][w[i] > 0]
        assert len(set(used.tolist())) == used.size, "a bone in two slots"
        assert set(used.tolist()) <= set(p.candidates(i)), "a bone that was not a candidate"


def kkt_violation(g: np.ndarray, r: np.ndarray, w: np.ndarray, allowed) -> float:
    """Largest KKT violation of min w^T G w - 2 r^T w over the simplex on ``allowed``, relative to G's scale.

    Stationarity: the gradient is the same on the support; dual feasibility:
    no larger anywhere else in ``allowed`` (else moving weight there helps).
    """
    grad = g @ w - r
    support = [j for j in allowed if w[j] > 0]
    level = grad[support].mean()
    scale = np.abs(np.diag(g)[list(allowed)]).max()
    stationarity = np.abs(grad[support] - level).max()
    others = [j for j in allowed if w[j] <= 0]
    dual = max([level - grad[j] for j in others], default=0.0)
    return max(stationarity, dual, 0.0) / scale


# ----------------------------------------------------------------------- tests


@pytest.mark.parametrize("seed", [0, 1])
def test_all_candidates_fit_in_k_gives_the_exact_optimum(device, seed):
    # 2 own bones + 2 extra = 4 candidates, K = 4: the solve is the convex simplex QP, exactly.
    k = 4
    p = random_problem(device, seed, k=k, own=2, extra=2)
    check_constraints(p, k)
    for i in range(p.vertex_count):
        cand = p.candidates(i)
        assert len(cand) == 4
        a, b = system(p.rest, p.frames, p.transforms, i)
        w = p.w(i)
        assert kkt_violation(a.T @ a, a.T @ b, w, cand) < 1e-9
        reference, _ = exact_optimum(a, b, cand, k)
        ours = p.fit_error(i)
        assert ours <= reference * (1 + 1e-9) + 1e-12
        assert ours >= reference * (1 - 1e-9) - 1e-12
        np.testing.assert_allclose(p.errors_np[i], ours, rtol=1e-9, atol=1e-12 * float(b @ b))


def test_reference_agrees_with_slsqp():
    """The enumeration reference itself, against a generic constrained optimiser."""
    p_rng = np.random.default_rng(5)
    a = p_rng.normal(size=(24, 5))
    b = a @ np.array([0.5, 0.0, 0.3, 0.2, 0.0]) + 0.3 * p_rng.normal(size=24)
    reference, w_ref = exact_optimum(a, b, list(range(5)), 5)
    res = minimize(
        lambda w: np.sum((a @ w - b) ** 2),
        np.full(5, 0.2),
        jac=lambda w: 2 * a.T @ (a @ w - b),
        bounds=[(0, None)] * 5,
        constraints=[{"type": "eq", "fun": lambda w: w.sum() - 1.0, "jac": lambda w: np.ones(5)}],
        method="SLSQP",
        options={"ftol": 1e-14, "maxiter": 500},
    )
    assert res.success
    assert abs(res.fun - reference) <= 1e-7 * reference
    np.testing.assert_allclose(res.x, w_ref, atol=1e-5)


@pytest.mark.parametrize("k", [1, 2, 3])
def test_sparse_solution_is_optimal_on_its_support_and_no_worse_than_before(device, k):
    # 2 own bones + 3 extra = 5 candidates, K < 5: the support is chosen by the solver.
    own = min(k, 2)
    p = random_problem(device, 10 + k, k=k, own=own, extra=3)
    check_constraints(p, k)
    exact_hits = 0
    for i in range(p.vertex_count):
        a, b = system(p.rest, p.frames, p.transforms, i)
        w = p.w(i)
        support = [j for j in range(p.bone_count) if w[j] > 0]
        # Optimal over the simplex of its own support (stationarity there) ...
        assert kkt_violation(a.T @ a, a.T @ b, w, support) < 1e-9
        ours = p.fit_error(i)
        # ... never better than the best K-sparse choice (sanity), never worse than the old weights.
        reference, _ = exact_optimum(a, b, p.candidates(i), k)
        assert ours >= reference * (1 - 1e-9) - 1e-12
        old = dense_row(p.old_indices[i], p.old_weights[i], p.bone_count)
        assert ours <= p.fit_error(i, old) * (1 + 1e-9) + 1e-12
        np.testing.assert_allclose(p.errors_np[i], ours, rtol=1e-9, atol=1e-12 * float(b @ b))
        exact_hits += ours <= reference * (1 + 1e-6) + 1e-12
    # The support heuristic (largest contributions, re-solved) usually finds the best support.
    assert exact_hits >= 0.7 * p.vertex_count


def truncated_optimum(a: np.ndarray, b: np.ndarray, candidates, k: int) -> float:
    """The old K-sparse rule in numpy: the simplex QP on every candidate, keep the K largest
    contributions ``w_j^2 G_jj``, solve again on them."""
    _, w = exact_optimum(a, b, candidates, len(candidates))
    g = a.T @ a
    if (w > 0).sum() <= k:
        return float(np.sum((a @ w - b) ** 2))
    keep = np.argsort(-(w**2) * np.diag(g), kind="stable")[:k]
    value, _ = exact_optimum(a, b, sorted(keep.tolist()), k)
    return value


@pytest.mark.parametrize("k", [2, 3, 4])
def test_swap_search_finds_the_combinatorial_optimum(device, k):
    # 8 candidates (2 own + 6 extra, all within the solve's 8 unknowns), frames blended
    # from 5 of 10 bones: the K-subset matters. The reference enumerates every support.
    p = random_problem(device, 40 + k, k=k, own=2, extra=6, n=60, b=10, noise=0.1, true_bones=5)
    plain = random_problem(device, 40 + k, k=k, own=2, extra=6, n=60, b=10, noise=0.1, true_bones=5, swaps=0)
    check_constraints(p, k)
    hits = plain_hits = truncation_hits = 0
    for i in range(p.vertex_count):
        a, b = system(p.rest, p.frames, p.transforms, i)
        cand = p.candidates(i)
        assert len(cand) == 8
        reference, _ = exact_optimum(a, b, cand, k)
        ours, theirs = p.fit_error(i), plain.fit_error(i)
        truncated = truncated_optimum(a, b, cand, k)
        assert ours >= reference * (1 - 1e-9) - 1e-12
        # Never worse than truncate-and-re-solve (the search starts there).
        assert ours <= min(theirs, truncated) * (1 + 1e-9) + 1e-12
        hits += ours <= reference * (1 + 1e-9) + 1e-12
        plain_hits += theirs <= reference * (1 + 1e-9) + 1e-12
        truncation_hits += truncated <= reference * (1 + 1e-9) + 1e-12
    assert hits >= 0.95 * p.vertex_count
    assert hits > max(plain_hits, truncation_hits)


_S = 8
_mat_s = wp.types.matrix(shape=(_S, _S), dtype=wp.float64)
_vec_s = wp.types.vector(length=_S, dtype=wp.float64)
_ivec_s = wp.types.vector(length=_S, dtype=wp.int32)
_equality_bound, _support_bound = kcommon.bound_funcs(_S, "unique")
_equality_solve, _support_solve = kcommon.solve_funcs(_S, "unique")


@wp.kernel(module="unique")
def _general_and_held(
    gram: wp.array(dtype=_mat_s),
    rhs: wp.array(dtype=_vec_s),
    support: wp.array(dtype=_ivec_s),
    ridge: wp.float64,
    bounds: wp.array2d(dtype=wp.float64),
    general: wp.array(dtype=_vec_s),
    held: wp.array(dtype=_vec_s),
):
    # Each support's bound and solve, by the general functions and by the register-held ones.
    i = wp.tid()
    bounds[i, 0] = _equality_bound(gram[i], rhs[i], support[i], ridge)
    bounds[i, 1] = _support_bound(gram[i], rhs[i], support[i], ridge)
    x, lam = _equality_solve(gram[i], rhs[i], support[i], ridge)
    general[i] = x
    idx, y1, y2, lam_m = _support_solve(gram[i], rhs[i], support[i], ridge)
    z = _vec_s()
    for r in range(kcommon.BOUND_SIZE):
        z[idx[r]] = y1[r] - lam_m * y2[r]
    held[i] = z


def _random_supports(seed: int, n: int = 64):
    """n random problems over _S unknowns (gram, rhs) and a support of BOUND_SIZE of them each."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n, 20, _S))
    gram = np.einsum("nti,ntj->nij", a, a)
    rhs = rng.normal(size=(n, _S)) * 5
    support = np.zeros((n, _S), np.int32)
    for i in range(n):
        support[i, rng.choice(_S, kcommon.BOUND_SIZE, replace=False)] = 1
    return gram, rhs, support


def _affine_optimum(gram: np.ndarray, rhs: np.ndarray, on: np.ndarray, ridge: float):
    """numpy's (z, lam) on the support ``on``: (G + ridge) z = rhs - lam 1, sum z = 1."""
    m = on.size
    kkt = np.zeros((m + 1, m + 1))
    kkt[:m, :m] = gram[np.ix_(on, on)] + ridge * np.eye(m)
    kkt[:m, m] = kkt[m, :m] = 1.0
    sol = np.linalg.solve(kkt, np.concatenate([rhs[on], [1.0]]))
    return sol[:m], sol[m]


def _both_ways(gram, rhs, support, ridge, device):
    """(bounds [n, 2], general solves [n, _S], register-held solves [n, _S]) from _general_and_held."""
    n = len(gram)
    bounds = wp.zeros((n, 2), dtype=wp.float64, device=device)
    general, held = (wp.zeros(n, dtype=_vec_s, device=device) for _ in range(2))
    wp.launch(_general_and_held, dim=n, device=device, inputs=[
        wp.array(gram, dtype=_mat_s, device=device), wp.array(rhs, dtype=_vec_s, device=device),
        wp.array(support, dtype=_ivec_s, device=device), ridge, bounds, general, held])  # fmt: skip
    return bounds.numpy(), general.numpy(), held.numpy()


def test_the_register_bound_is_the_general_one_bit_for_bit_and_numpys(device):
    # The swap search's bound on a support of BOUND_SIZE of 8 unknowns: the affine-only
    # optimum's objective, -rhs^T z - lam - ridge |z|^2 with (G + ridge) z = rhs - lam 1.
    ridge = 1e-6
    gram, rhs, trial = _random_supports(11)
    got, _, _ = _both_ways(gram, rhs, trial, ridge, device)
    assert np.array_equal(got[:, 0], got[:, 1])
    for i in range(len(gram)):
        on = np.flatnonzero(trial[i])
        z, lam = _affine_optimum(gram[i], rhs[i], on, ridge)
        want = -rhs[i, on] @ z - lam - ridge * z @ z
        assert got[i, 0] == pytest.approx(want, rel=1e-9, abs=1e-9)


def test_the_active_sets_register_solve_is_the_general_one_bit_for_bit(device):
    # The active set's solves on a passive set of BOUND_SIZE unknowns go through the
    # register-held solve: the same bits as the general one, so the same weights.
    ridge = 1e-6
    gram, rhs, passive = _random_supports(12)
    _, general, got = _both_ways(gram, rhs, passive, ridge, device)
    assert np.array_equal(got, general)
    assert np.all(got[passive == 0] == 0.0)
    for i in range(len(gram)):
        on = np.flatnonzero(passive[i])
        z, _ = _affine_optimum(gram[i], rhs[i], on, ridge)
        assert got[i, on] == pytest.approx(z, rel=1e-9, abs=1e-9)


def rigid_frames(rest: np.ndarray, transforms: np.ndarray, bone_of: list[int]) -> np.ndarray:
    """Frames [T, N, 3] in which vertex i moves exactly with bone ``bone_of[i]``."""
    vh = np.concatenate([rest, np.ones((rest.shape[0], 1))], axis=1)
    return np.stack([np.einsum("tab,b->ta", transforms[:, b, :3, :], vh[i]) for i, b in enumerate(bone_of)], axis=1)


def test_candidates_come_from_own_bones_neighbours_and_extra(device):
    # Vertex 0 moves exactly with bone 3, which only its neighbour uses; vertex 2 with bone 4 (extra only).
    rng = np.random.default_rng(3)
    t, b, n = 6, 5, 3
    rest = rng.normal(size=(n, 3))
    transforms = near_transforms(t, b, rng)
    frames = rigid_frames(rest, transforms, [3, 3, 4])
    old_indices = np.array([[0, 1], [3, 0], [2, 0]], np.int32)
    old_weights = np.array([[0.5, 0.5], [1.0, 0.0], [1.0, 0.0]])
    extra = np.array([[-1], [-1], [4]], np.int32)
    adj = [[1], [0], []]
    with_adj = Problem(rest, frames, transforms, old_indices, old_weights, extra, device, adj=adj)
    check_constraints(with_adj, 2)
    assert with_adj.candidates(0) == [0, 1, 3]
    assert with_adj.indices_np[0, 0] == 3 and with_adj.weights_np[0, 0] == pytest.approx(1.0)
    assert with_adj.indices_np[2, 0] == 4 and with_adj.weights_np[2, 0] == pytest.approx(1.0)
    assert with_adj.errors_np[0] < 1e-9 and with_adj.errors_np[2] < 1e-9
    alone = Problem(rest, frames, transforms, old_indices, old_weights, extra, device)
    assert 3 not in alone.indices_np[0][alone.weights_np[0] > 0]
    assert alone.errors_np[0] > 1e-3


def test_candidates_past_bone_63_are_not_taken_for_the_mask_bits_below(device):
    # Bones below 64 are found in a 64-bit mask, the others by a scan: bone 64 must not pass
    # for bone 0 (bit 64 mod 64), nor bone 70 for bone 6. Vertex 0 moves with bone 64, which
    # only its neighbour names beside bone 0; vertex 2 with bone 70, named beside bone 6 by the
    # extra list and, twice, by the neighbours.
    rng = np.random.default_rng(8)
    t, b, n = 6, 72, 3
    rest = rng.normal(size=(n, 3))
    transforms = near_transforms(t, b, rng)
    frames = rigid_frames(rest, transforms, [64, 0, 70])
    old_indices = np.array([[0, 6], [0, 64], [6, 70]], np.int32)
    old_weights = np.array([[0.5, 0.5], [0.5, 0.5], [1.0, 0.0]])
    extra = np.array([[-1, -1], [-1, -1], [70, 6]], np.int32)
    adj = [[1], [0, 2], [1, 1]]
    p = Problem(rest, frames, transforms, old_indices, old_weights, extra, device, adj=adj)
    check_constraints(p, 2)
    assert p.candidates(0) == [0, 6, 64] and p.candidates(2) == [0, 6, 64, 70]
    assert p.indices_np[0, 0] == 64 and p.weights_np[0, 0] == pytest.approx(1.0)
    assert p.indices_np[2, 0] == 70 and p.weights_np[2, 0] == pytest.approx(1.0)
    assert p.errors_np[0] < 1e-9 and p.errors_np[2] < 1e-9

def test_identical_bones_make_a_singular_gram_without_nans(device):
    # Bone 5 is a copy of bone 2: G has two equal rows; any split between them is optimal.
    k = 4
    rng = np.random.default_rng(7)
    base = random_problem(device, 7, k=k, own=2, extra=2)
    transforms = base.transforms.copy()
    transforms[:, 5] = transforms[:, 2]
    n = base.vertex_count
    old_indices = np.zeros((n, k), np.int32)
    old_weights = np.zeros((n, k))
    old_indices[:, :2] = [2, 5]
    old_weights[:, :2] = [0.5, 0.5]
    extra = np.stack([rng.choice([0, 1, 3, 4], 2, replace=False) for _ in range(n)]).astype(np.int32)
    p = Problem(base.rest, base.frames, transforms, old_indices, old_weights, extra, device)
    check_constraints(p, k)
    for i in range(n):
        a, b = system(p.rest, p.frames, p.transforms, i)
        cand = p.candidates(i)
        assert 2 in cand and 5 in cand
        reference, _ = exact_optimum(a, b, [c for c in cand if c != 5], k)  # the copy adds nothing
        ours = p.fit_error(i)
        assert abs(ours - reference) <= 1e-8 * reference + 1e-12
        np.testing.assert_allclose(p.errors_np[i], ours, rtol=1e-8, atol=1e-12 * float(b @ b))


def test_smoothness_pulls_towards_neighbours_and_errors_stay_the_fit_error(device):
    k = 2
    p0 = random_problem(device, 21, k=k, own=2, extra=2, n=6)
    n = p0.vertex_count
    ring = [[(i - 1) % n, (i + 1) % n] for i in range(n)]
    # Neighbours all use bone 0 alone; a strong pull makes every vertex follow them.
    old_indices = np.zeros((n, k), np.int32)
    old_weights = np.zeros((n, k))
    old_weights[:, 0] = 1.0
    extra = np.tile(np.array([[1, 2]], np.int32), (n, 1))
    for strength, expect_bone0 in ((1e-9, False), (1e6, True)):
        p = Problem(
            p0.rest, p0.frames, p0.transforms, old_indices, old_weights, extra, device,
            adj=ring, adj_weights=np.full(2 * n, strength),
        )
        check_constraints(p, k)
        for i in range(n):
            # The reported error is the data term alone, without the smoothness term.
            np.testing.assert_allclose(p.errors_np[i], p.fit_error(i), rtol=1e-8, atol=1e-10)
        w0 = np.array([p.w(i)[0] for i in range(n)])
        if expect_bone0:
            np.testing.assert_allclose(w0, 1.0, atol=1e-4)
        else:
            assert (w0 < 0.999).any()


def test_float64_normal_equations_far_from_the_origin(device):
    """Why the normal equations are formed in float64.

    Two bones that differ by a small rigid deviation, vertices ~1000 units from
    the origin (raw scene units, before any normalisation). The Gram entries
    are ~T * 1e6 while the curvature that decides the weight,
    ``|A_1 v - A_2 v|^2``, is ~1: below float32's resolution of those entries
    (ulp 2-4), so a float32 build of ``G = A^T A`` and ``g = A^T b`` gives
    garbage weights; the kernel's float64 build recovers them from float32 frames.
    (The weights are also exact to 2e-5 by float64 numpy, which isolates the
    precision of the Gram build as the cause.)
    """
    rng = np.random.default_rng(0)
    t, n = 10, 20
    center = np.array([1000.0, -800.0, 600.0])
    rest = center + rng.normal(size=(n, 3))
    transforms = np.tile(np.eye(4), (t, 2, 1, 1))
    for f in range(t):
        base = Rotation.from_rotvec(0.5 * rng.normal(size=3)).as_matrix()
        for j in range(2):
            r = base @ Rotation.from_rotvec(0.03 * rng.normal(size=3)).as_matrix()
            transforms[f, j, :3, :3] = r
            transforms[f, j, :3, 3] = center - r @ center + 0.1 * rng.normal(size=3)
    w_true = rng.uniform(0.2, 0.8, n)
    vh = np.concatenate([rest, np.ones((n, 1))], axis=1)
    pred = np.einsum("tjab,nb->tnja", transforms[:, :, :3, :], vh)
    frames = ((1.0 - w_true)[None, :, None] * pred[:, :, 0] + w_true[None, :, None] * pred[:, :, 1]).astype(np.float32)

    p = Problem(
        rest, frames, transforms, np.tile([[0, 1]], (n, 1)), np.tile([[0.5, 0.5]], (n, 1)),
        np.full((n, 1), -1), device,
    )
    check_constraints(p, 2)
    ours = np.array([p.w(i)[1] for i in range(n)])
    # Within 5e-3: the solve's ridge (1e-10 of the Gram diagonal, ~3e-3 here against a
    # curvature ~0.6) biases it slightly at these raw coordinates; the solver itself
    # works in normalised units, where the ridge is negligible.
    np.testing.assert_allclose(ours, w_true, atol=5e-3)

    f32_error = []
    for i in range(n):
        a, b = system(rest, frames, transforms, i)
        a32, b32 = a.astype(np.float32), b.astype(np.float32)
        g32, r32 = a32.T @ a32, a32.T @ b32
        curvature = g32[0, 0] + g32[1, 1] - 2 * g32[0, 1]  # of w_1 on the segment w_0 = 1 - w_1
        slope = r32[1] - r32[0] - (g32[0, 1] - g32[0, 0])
        w1 = np.clip(slope / curvature, 0.0, 1.0) if curvature > 0 else 0.0  # best case: clipped
        f32_error.append(abs(w1 - w_true[i]))
        g64, r64 = a.T @ a, a.T @ b
        w1_64 = (r64[1] - r64[0] - (g64[0, 1] - g64[0, 0])) / (g64[0, 0] + g64[1, 1] - 2 * g64[0, 1])
        assert abs(w1_64 - w_true[i]) < 1e-4
    assert np.median(f32_error) > 0.05


def test_float64_error_bookkeeping_on_an_exact_rig(device):
    """The fit error comes free as ``w^T G w - 2 g^T w + |b|^2``: a cancellation.

    On an exact rig in the solver's normalised units the true residual is
    float32 round-off (~1e-12), while |b|^2 ~ T. Evaluated in float32 the
    formula's own rounding (~1e-7 |b|^2) would swamp the residual (and put a
    floor of E_RMS ~ 0.1 under every fit); the kernel's float64 errors match
    the direct residual.
    """
    rng = np.random.default_rng(2)
    t, n, b = 12, 30, 4
    rest = 0.3 * rng.normal(size=(n, 3))
    transforms = near_transforms(t, b, rng)
    transforms[..., :3, 3] *= 0.3
    true_w = rng.dirichlet(np.ones(2), n)
    idx = np.stack([rng.permutation(b)[:2] for _ in range(n)]).astype(np.int32)
    vh = np.concatenate([rest, np.ones((n, 1))], axis=1)
    pred = np.einsum("tjab,nb->tnja", transforms[:, :, :3, :], vh)
    frames = np.stack([true_w[i, 0] * pred[:, i, idx[i, 0]] + true_w[i, 1] * pred[:, i, idx[i, 1]] for i in range(n)], 1)
    frames = frames.astype(np.float32)
    p = Problem(rest, frames, transforms, idx, np.full((n, 2), 0.5), np.full((n, 1), -1), device)
    check_constraints(p, 2)
    direct = np.array([p.fit_error(i) for i in range(n)])
    assert direct.max() < 1e-9
    np.testing.assert_allclose(p.errors_np, direct, rtol=0, atol=1e-11)
    f32 = []
    for i in range(n):
        a, bb = system(rest, frames, transforms, i)
        w = p.w(i).astype(np.float32)
        a32, b32 = a.astype(np.float32), bb.astype(np.float32)
        g32, r32 = a32.T @ a32, a32.T @ b32
        f32.append(abs(float(w @ g32 @ w - 2 * r32 @ w + b32 @ b32) - direct[i]))
    assert np.median(f32) > 100 * direct.max()


@pytest.mark.parametrize("k", [2, 4])
def test_the_frame_pass_in_bone_order_gives_the_picked_order_bit_for_bit(device, k):
    # CUDA takes each vertex's bones in bone order (a warp's loads then share lines); the sums per
    # bone are the same products in the same order, so weights, indices and errors are identical.
    # Many candidates per vertex (own, neighbours', extra) so that the picks come unsorted. The
    # CPU's pass in slot order takes 3 vertices a thread: 61 leaves its last thread one.
    n = 61
    adj = [[(i + 1) % n, (i + 7) % n] for i in range(n)]
    runs = [random_problem(device, 3, n=n, b=12, k=k, own=k, extra=4, adj=adj, by_bone=flag) for flag in (False, True)]
    plain, ordered = runs
    check_constraints(ordered, k)
    # Own bones are picked first in their slots' order: unsorted ones make the two passes differ.
    assert sum(list(r) != sorted(r) for r in plain.old_indices) > n // 4
    np.testing.assert_array_equal(ordered.indices_np, plain.indices_np)
    np.testing.assert_array_equal(ordered.weights_np, plain.weights_np)
    np.testing.assert_array_equal(ordered.errors_np, plain.errors_np)
