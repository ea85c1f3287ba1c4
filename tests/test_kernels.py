"""Warp kernels against small, obviously-correct numpy references.

Every test goes through the launchers in ``warpskin.kernels.*`` (never the raw
kernels), is seeded, and runs once per available device (``device`` fixture).
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from warpskin import problem
from warpskin import synthetic
from warpskin.ssdr import subspace as subspace_module
from warpskin.ssdr.subspace import build_subspace, sample_vertices, trajectory_basis
from warpskin.ssdr import kernels_clustering as kc
from warpskin.ssdr import kernels_moments as km
from warpskin.kernels import common as prep
from warpskin.kernels import common as ks
from warpskin.kernels import sums
from warpskin.ssdr import kernels_subspace as kss
from warpskin.kernels.segments import build_segments
from warpskin.model import Skinning

DEVICES = ["cpu"] + (["cuda:0"] if wp.is_cuda_available() else [])  # as the ``device`` fixture

# --------------------------------------------------------------------- helpers


def rigid_transforms(frame_count: int, bone_count: int, rng, shift: float = 1.0) -> np.ndarray:
    """Random rotations and translations, [T, B, 4, 4] float64."""
    m = np.tile(np.eye(4), (frame_count, bone_count, 1, 1))
    seed = int(rng.integers(1 << 30))
    m[..., :3, :3] = Rotation.random(frame_count * bone_count, random_state=seed).as_matrix().reshape(
        frame_count, bone_count, 3, 3
    )
    m[..., :3, 3] = shift * rng.normal(size=(frame_count, bone_count, 3))
    return m


def affine_transforms(frame_count: int, bone_count: int, rng) -> np.ndarray:
    """Random affine maps (every 3x4 entry matters), last row (0, 0, 0, 1)."""
    m = np.tile(np.eye(4), (frame_count, bone_count, 1, 1))
    m[..., :3, :] = rng.normal(size=(frame_count, bone_count, 3, 4))
    return m


def sparse_weights(vertex_count: int, bone_count: int, k: int, rng, empty: float = 0.25, unused_bone: int | None = None):
    """K distinct bones per vertex, random affine weights, some slots empty (weight 0).

    Slot 0 is never empty; ``unused_bone`` (if given) gets no weight at all.
    """
    choices = [b for b in range(bone_count) if b != unused_bone]
    indices = np.stack([rng.permutation(choices)[:k] for _ in range(vertex_count)]).astype(np.int32)
    weights = rng.random((vertex_count, k)) + 0.05
    weights[:, 1:][rng.random((vertex_count, k - 1)) < empty] = 0.0
    weights /= weights.sum(axis=1, keepdims=True)
    return indices, weights


def dense(indices: np.ndarray, weights: np.ndarray, bone_count: int) -> np.ndarray:
    out = np.zeros((indices.shape[0], bone_count))
    np.add.at(out, (np.repeat(np.arange(indices.shape[0]), indices.shape[1]), indices.reshape(-1)), weights.reshape(-1))
    return out


def homogeneous(points: np.ndarray) -> np.ndarray:
    return np.concatenate([points, np.ones((points.shape[0], 1))], axis=1)


def orthonormal_basis(frame_count: int, rank: int, rng) -> np.ndarray:
    """Random orthonormal columns of R^{3T}, as the [T, rank, 3] layout the subspace kernels use."""
    q, _ = np.linalg.qr(rng.normal(size=(3 * frame_count, rank)))
    return np.ascontiguousarray(q.reshape(frame_count, 3, rank).transpose(0, 2, 1), dtype=np.float32)


def single_bone_errors(frames: np.ndarray, rest: np.ndarray, transforms: np.ndarray) -> np.ndarray:
    """sum_t |v'_ti - M_tb [v_i; 1]|^2 for every vertex and bone, [N, B] (float64)."""
    pred = np.einsum("tbij,nj->tnbi", transforms[..., :3, :], homogeneous(rest))
    return ((frames.astype(np.float64)[:, :, None, :] - pred) ** 2).sum(axis=(0, 3))


def wp_vec3(a, device):
    return wp.array(np.asarray(a, np.float32), dtype=wp.vec3, device=device)


def wp_vec3d(a, device):
    return wp.array(np.asarray(a, np.float64), dtype=wp.vec3d, device=device)


def wp_mat44d(a, device):
    return wp.array(np.asarray(a, np.float64), dtype=wp.mat44d, device=device)


def wp_i32(a, device):
    return wp.array(np.asarray(a, np.int32), dtype=wp.int32, device=device)


def wp_f64(a, device):
    return wp.array(np.asarray(a, np.float64), dtype=wp.float64, device=device)


# -------------------------------------------------------------------- skinning


@pytest.mark.parametrize("k", [1, 3])
def test_skin_sparse_matches_numpy_lbs(device, k):
    rng = np.random.default_rng(10 + k)
    n, t, b = 57, 4, 6
    rest = rng.normal(size=(n, 3))
    indices, weights = sparse_weights(n, b, k, rng)
    transforms = affine_transforms(t, b, rng)
    expected = Skinning(rest, indices, weights, transforms).skin()
    out = ks.skin_sparse(
        wp_vec3d(rest, device), wp_i32(indices, device), wp_f64(weights, device), wp_mat44d(transforms, device)
    )
    assert out.shape == (t, n) and out.dtype == wp.vec3
    np.testing.assert_allclose(out.numpy(), expected, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("block", [4096, 7])
def test_frame_bounds_are_the_bounds_of_the_numpy_lbs(device, block):
    # Blocks of 7 over 57 vertices: a short last block; the min and max of every frame whatever
    # the split, a frame's bounds on the frame's own points only.
    from warpskin.kernels.playback import frame_bounds

    rng = np.random.default_rng(4)
    n, t, b = 57, 5, 6
    rest = rng.normal(size=(n, 3))
    indices, weights = sparse_weights(n, b, 3, rng)
    transforms = affine_transforms(t, b, rng)
    transforms[2, :, :3, 3] += 10.0  # one frame far off: its bounds move, the others' do not
    expected = Skinning(rest, indices, weights, transforms).skin()
    bounds = frame_bounds(rest, indices, weights, transforms, device=device, block=block)
    assert bounds.dtype == np.float32 and bounds.shape == (t, 2, 3)
    np.testing.assert_allclose(bounds[:, 0], expected.min(axis=1), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(bounds[:, 1], expected.max(axis=1), rtol=1e-6, atol=1e-6)
    assert frame_bounds(rest[:0], indices[:0], weights[:0], transforms, device=device).shape == (t, 2, 3)


def test_skin_sparse_writes_into_out_and_handles_no_vertices(device):
    rng = np.random.default_rng(1)
    rest = rng.normal(size=(5, 3))
    indices, weights = sparse_weights(5, 3, 2, rng)
    transforms = rigid_transforms(2, 3, rng)
    buffer = wp.full((2, 5), wp.vec3(1e9, 1e9, 1e9), dtype=wp.vec3, device=device)
    out = ks.skin_sparse(
        wp_vec3d(rest, device), wp_i32(indices, device), wp_f64(weights, device), wp_mat44d(transforms, device), out=buffer
    )
    assert out is buffer
    np.testing.assert_allclose(buffer.numpy(), Skinning(rest, indices, weights, transforms).skin(), atol=1e-5)
    empty = ks.skin_sparse(
        wp.zeros(0, dtype=wp.vec3d, device=device),
        wp.zeros((0, 2), dtype=wp.int32, device=device),
        wp.zeros((0, 2), dtype=wp.float64, device=device),
        wp_mat44d(transforms, device),
    )
    assert empty.shape == (2, 0)


@pytest.mark.parametrize("block", [7, 4096])
def test_skin_errors_match_numpy(device, block):
    rng = np.random.default_rng(3)
    n, t, b, k = 50, 5, 4, 2
    rest = rng.normal(size=(n, 3))
    indices, weights = sparse_weights(n, b, k, rng)
    transforms = rigid_transforms(t, b, rng)
    model = Skinning(rest, indices, weights, transforms).skin()
    frames = (model + 0.01 * rng.normal(size=model.shape)).astype(np.float32)
    d2 = ((frames.astype(np.float64) - model) ** 2).sum(axis=2)
    sq_sum, sq_max = ks.skin_errors(
        wp_vec3(frames, device),
        wp_vec3d(rest, device),
        wp_i32(indices, device),
        wp_f64(weights, device),
        wp_mat44d(transforms, device),
        block=block,
    )
    assert sq_sum.shape == (t,) and sq_max.shape == (t,)
    np.testing.assert_allclose(sq_sum, d2.sum(axis=1), rtol=1e-6)
    np.testing.assert_allclose(sq_max, d2.max(axis=1), rtol=1e-6)


def test_skin_errors_of_exact_model_are_float32_round_off(device):
    rng = np.random.default_rng(4)
    rest = rng.normal(size=(40, 3))
    indices, weights = sparse_weights(40, 3, 2, rng)
    transforms = rigid_transforms(3, 3, rng)
    frames = Skinning(rest, indices, weights, transforms).skin().astype(np.float32)
    sq_sum, sq_max = ks.skin_errors(
        wp_vec3(frames, device), wp_vec3d(rest, device), wp_i32(indices, device), wp_f64(weights, device),
        wp_mat44d(transforms, device),
    )
    assert (sq_sum < 40 * 1e-12).all() and (sq_max < 1e-12).all()


@pytest.mark.parametrize("pull", [0.0, 0.05])
def test_fit_rest_solves_the_normal_equations(device, pull):
    from warpskin.ssdr import kernels_correctives as kc

    rng = np.random.default_rng(11)
    n, t, b, k = 60, 6, 5, 3
    truth = rng.normal(size=(n, 3))
    indices, weights = sparse_weights(n, b, k, rng)
    transforms = rigid_transforms(t, b, rng)
    frames = (Skinning(truth, indices, weights, transforms).skin() + 0.01 * rng.normal(size=(t, n, 3))).astype(np.float32)
    prior = truth + 0.1 * rng.normal(size=(n, 3))
    # numpy: A_t = sum_s w_s R_ts, b_t = sum_s w_s T_ts; (sum A^T A + lam I) p = sum A^T (v - b) + lam prior.
    m = transforms[:, indices]  # [T, N, K, 4, 4]
    a = np.einsum("nk,tnkij->tnij", weights, m[..., :3, :3])
    c = np.einsum("nk,tnki->tni", weights, m[..., :3, 3])
    lam = pull * t
    lhs = np.einsum("tnji,tnjk->nik", a, a) + lam * np.eye(3)
    rhs = np.einsum("tnji,tnj->ni", a, frames.astype(np.float64) - c) + lam * prior
    expected = np.linalg.solve(lhs, rhs[..., None])[..., 0]
    rest = wp_vec3d(np.zeros((n, 3)), device)
    kc.fit_rest(wp_vec3(frames, device), wp_vec3d(prior, device), wp_i32(indices, device), wp_f64(weights, device),
                wp_mat44d(transforms, device), rest, pull=pull)  # fmt: skip
    np.testing.assert_allclose(rest.numpy(), expected, rtol=1e-9, atol=1e-12)
    # The same with sum_t A^T v' given (as the weight solve leaves it) instead of read from the frames.
    given = wp_vec3d(np.einsum("tnji,tnj->ni", a, frames.astype(np.float64)), device)
    again = wp_vec3d(np.zeros((n, 3)), device)
    kc.fit_rest(wp_vec3(frames, device), wp_vec3d(prior, device), wp_i32(indices, device), wp_f64(weights, device),
                wp_mat44d(transforms, device), again, pull=pull, rhs=given)  # fmt: skip
    np.testing.assert_allclose(again.numpy(), expected, rtol=1e-9, atol=1e-12)
    # Fitting never does worse than the prior at the same weights and transforms (pull 0: least squares).
    def sq(points):
        return ((Skinning(points, indices, weights, transforms).skin() - frames) ** 2).sum()
    if pull == 0.0:
        assert sq(rest.numpy()) <= sq(truth) and sq(rest.numpy()) < 0.5 * sq(prior)


def test_fit_rest_of_an_exact_model_is_its_rest(device):
    from warpskin.ssdr import kernels_correctives as kc

    rng = np.random.default_rng(12)
    truth = rng.normal(size=(30, 3))
    indices, weights = sparse_weights(30, 4, 2, rng)
    transforms = rigid_transforms(4, 4, rng)
    frames = Skinning(truth, indices, weights, transforms).skin().astype(np.float32)
    rest = wp_vec3d(np.zeros((30, 3)), device)
    kc.fit_rest(wp_vec3(frames, device), wp_vec3d(truth + 0.2, device), wp_i32(indices, device),
                wp_f64(weights, device), wp_mat44d(transforms, device), rest, pull=0.0)  # fmt: skip
    np.testing.assert_allclose(rest.numpy(), truth, atol=1e-5)  # float32 frames


def test_skin_errors_with_no_vertices_are_zero(device):
    transforms = np.tile(np.eye(4), (3, 2, 1, 1))
    sq_sum, sq_max = ks.skin_errors(
        wp.zeros((3, 0), dtype=wp.vec3, device=device),
        wp.zeros(0, dtype=wp.vec3d, device=device),
        wp.zeros((0, 2), dtype=wp.int32, device=device),
        wp.zeros((0, 2), dtype=wp.float64, device=device),
        wp_mat44d(transforms, device),
    )
    np.testing.assert_array_equal(sq_sum, np.zeros(3))
    np.testing.assert_array_equal(sq_max, np.zeros(3))


# -------------------------------------------------------------------- segments


def check_segments(segments, indices: np.ndarray, weights: np.ndarray, bone_count: int) -> None:
    """Every non-empty slot exactly once, in its bone's segment, ascending inside it."""
    k = indices.shape[1]
    offsets = segments.offsets.numpy()
    order = segments.order.numpy()
    flat_idx, flat_w = indices.reshape(-1), weights.reshape(-1)
    nonempty = np.flatnonzero(flat_w > 0.0)
    assert offsets.shape == (bone_count + 1,)
    assert offsets[0] == 0 and offsets[-1] == nonempty.size
    assert (np.diff(offsets) >= 0).all()
    seen = []
    for j in range(bone_count):
        slots = order[offsets[j] : offsets[j + 1]]
        assert (np.diff(slots) > 0).all(), f"bone {j}: slots not ascending"
        np.testing.assert_array_equal(slots, nonempty[flat_idx[nonempty] == j])
        assert (slots // k < indices.shape[0]).all()
        seen.append(slots)
    all_slots = np.concatenate(seen) if seen else np.zeros(0, np.int64)
    np.testing.assert_array_equal(np.sort(all_slots), nonempty)
    # The per-slot copies the bone loops read in segment order.
    used = order[: nonempty.size]
    np.testing.assert_array_equal(segments.vertex.numpy()[: nonempty.size], used // k)
    np.testing.assert_array_equal(segments.weight.numpy()[: nonempty.size], flat_w[used])


@pytest.mark.parametrize("n, b, k", [(1, 1, 1), (40, 5, 3), (300, 12, 4)])
def test_build_segments_groups_every_nonempty_slot_once(device, n, b, k):
    rng = np.random.default_rng(n + b + k)
    indices, weights = sparse_weights(n, b, k, rng, empty=0.4, unused_bone=(b - 1 if b > 2 else None))
    segments = build_segments(wp_i32(indices, device), wp_f64(weights, device), b)
    check_segments(segments, indices, weights, b)


@settings(max_examples=25, deadline=None)
@given(
    n=st.integers(0, 40),
    k=st.integers(1, 5),
    b=st.integers(1, 9),
    empty=st.floats(0.0, 1.0),
    seed=st.integers(0, 2**31 - 1),
)
def test_build_segments_property(n, k, b, empty, seed):
    # Any shape, any share of empty slots, repeated bones inside a vertex allowed.
    rng = np.random.default_rng(seed)
    indices = rng.integers(0, b, (n, k)).astype(np.int32)
    weights = np.where(rng.random((n, k)) < empty, 0.0, rng.random((n, k)) + 1e-3)
    for name in DEVICES:
        d = wp.get_device(name)
        check_segments(build_segments(wp_i32(indices, d), wp_f64(weights, d), b), indices, weights, b)


def test_build_segments_all_empty_and_no_vertices(device):
    indices = np.zeros((6, 2), np.int32)
    weights = np.zeros((6, 2))
    segments = build_segments(wp_i32(indices, device), wp_f64(weights, device), 3)
    np.testing.assert_array_equal(segments.offsets.numpy(), [0, 0, 0, 0])
    none = build_segments(
        wp.zeros((0, 2), dtype=wp.int32, device=device), wp.zeros((0, 2), dtype=wp.float64, device=device), 3
    )
    np.testing.assert_array_equal(none.offsets.numpy(), [0, 0, 0, 0])


def test_build_segments_reuses_out_and_overwrites_it(device):
    rng = np.random.default_rng(8)
    first = sparse_weights(30, 4, 2, rng)
    second = sparse_weights(30, 4, 2, rng, empty=0.6)
    seg = build_segments(wp_i32(first[0], device), wp_f64(first[1], device), 4)
    again = build_segments(wp_i32(second[0], device), wp_f64(second[1], device), 4, out=seg)
    assert again.order is seg.order and again.offsets is seg.offsets
    check_segments(again, *second, 4)
    # A different bone count cannot reuse the buffers: new ones, still right.
    other = build_segments(wp_i32(second[0], device), wp_f64(second[1], device), 6, out=seg)
    check_segments(other, *second, 6)


# --------------------------------------------------------------------- moments


def moment_problem(device, seed: int = 0, n: int = 60, t: int = 4, b: int = 5, k: int = 3):
    rng = np.random.default_rng(seed)
    rest = rng.normal(size=(n, 3))
    frames = rng.normal(size=(t, n, 3)).astype(np.float32)
    indices, weights = sparse_weights(n, b, k, rng, unused_bone=b - 1)
    idx_d, w_d = wp_i32(indices, device), wp_f64(weights, device)
    segments = build_segments(idx_d, w_d, b)
    return rest, frames, indices, weights, segments, idx_d, w_d


@pytest.mark.parametrize("chunks", [None, 1, 5, 64])
def test_frame_moments_match_einsum(device, chunks):
    # None: the device's choice; 64 chunks is more than some bones have slots.
    rest, frames, indices, weights, segments, _, w_d = moment_problem(device)
    b = 5
    wd = dense(indices, weights, b)
    expected = np.zeros((frames.shape[0], b, 4, 4))
    expected[:, :, :3, :] = np.einsum("ij,tia,ib->tjab", wd, frames.astype(np.float64), homogeneous(rest))
    out = km.frame_moments(wp_vec3(frames, device), wp_vec3d(rest, device), w_d, segments, b, chunks=chunks)
    assert out.shape == (frames.shape[0], b)
    np.testing.assert_allclose(out.numpy(), expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(out.numpy()[:, b - 1], 0.0)  # the unused bone


@pytest.mark.parametrize("chunks", [None, 1, 3, 64])
def test_pair_moments_match_einsum(device, chunks):
    # chunks=None: the device's own choice (one thread per bone on the CPU, chunked on CUDA);
    # 64 chunks leaves some chunks of some bones empty.
    rest, _, indices, weights, segments, idx_d, w_d = moment_problem(device, seed=1)
    b = 5
    wd = dense(indices, weights, b)
    vh = homogeneous(rest)
    expected = np.einsum("ij,ik,ia,ib->jkab", wd, wd, vh, vh)
    buffer = wp.full((b, b), wp.mat44d(*([7.0] * 16)), dtype=wp.mat44d, device=device)  # stale values
    out = km.pair_moments(wp_vec3d(rest, device), idx_d, w_d, segments, b, out=buffer, chunks=chunks)
    assert out is buffer
    np.testing.assert_allclose(out.numpy(), expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(out.numpy(), out.numpy().transpose(1, 0, 3, 2), rtol=1e-12, atol=1e-12)


def test_pair_neighbours_are_the_bones_sharing_vertices(device):
    rest, _, indices, weights, segments, idx_d, w_d = moment_problem(device, seed=2, b=6, k=2)
    b = 6
    pair = km.pair_moments(wp_vec3d(rest, device), idx_d, w_d, segments, b)
    counts, neighbours = km.pair_neighbours(pair)
    wd = dense(indices, weights, b)
    share = (wd.T @ wd) > 0
    counts, neighbours = counts.numpy(), neighbours.numpy()
    for j in range(b):
        expected = [kk for kk in range(b) if kk != j and share[j, kk]]
        assert counts[j] == len(expected)
        assert neighbours[j, : counts[j]].tolist() == expected
    assert counts[b - 1] == 0  # the unused bone


@pytest.mark.parametrize("rigid", [True, False])
def test_transform_gram_matches_einsum_without_homogeneous_term(device, rigid):
    rng = np.random.default_rng(5)
    t, b = 6, 4
    m = rigid_transforms(t, b, rng) if rigid else affine_transforms(t, b, rng)
    # Q_jk = sum_t A_tj^T A_tk over the three point rows A = M[:3, :] (the 1 * 1 of row 3 dropped).
    expected = np.einsum("tjab,tkac->jkbc", m[:, :, :3, :], m[:, :, :3, :])
    full = np.einsum("tjab,tkac->jkbc", m, m)
    np.testing.assert_allclose(full[..., 3, 3] - t, expected[..., 3, 3])  # what the docstring says
    out = km.transform_gram(wp_mat44d(m, device))
    np.testing.assert_allclose(out.numpy(), expected, rtol=1e-12, atol=1e-12)
    # G_jk(v) = [v;1]^T Q_jk [v;1] is the inner product of the two bones' stacked predictions.
    v = np.array([0.3, -1.2, 0.7, 1.0])
    pred = np.einsum("tjab,b->jta", m[:, :, :3, :], v).reshape(b, -1)
    np.testing.assert_allclose(np.einsum("a,jkab,b->jk", v, out.numpy(), v), pred @ pred.T, rtol=1e-12)


def test_transform_gram_first_bones_only(device):
    rng = np.random.default_rng(6)
    m = rigid_transforms(3, 5, rng)
    out = km.transform_gram(wp_mat44d(m, device), 3)
    assert out.shape == (5, 5)
    expected = np.einsum("tjab,tkac->jkbc", m[:, :3, :3, :], m[:, :3, :3, :])
    np.testing.assert_allclose(out.numpy()[:3, :3], expected, rtol=1e-12, atol=1e-12)


def test_transform_gram_triangle_indexing_and_diagonal_mode(device):
    # 40 bones: 820 upper-triangle entries, enough that the CPU launch is split over
    # threads and that the row guess from the float square root is exercised.
    rng = np.random.default_rng(8)
    t, b = 3, 40
    m = rigid_transforms(t, b, rng)
    expected = np.einsum("tjab,tkac->jkbc", m[:, :, :3, :], m[:, :, :3, :])
    out = km.transform_gram(wp_mat44d(m, device)).numpy()
    np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-12)
    assert np.array_equal(out, out.transpose(1, 0, 3, 2))  # the lower triangle is the exact transpose

    sentinel = np.full((b, b, 4, 4), 7.0)
    diag = wp_mat44d(sentinel, device)
    km.transform_gram(wp_mat44d(m, device), out=diag, diagonal=True)
    got = diag.numpy()
    idx = np.arange(b)
    np.testing.assert_array_equal(got[idx, idx], out[idx, idx])
    off = ~np.eye(b, dtype=bool)
    assert (got[off] == 7.0).all()  # only the diagonal is written


# -------------------------------------------------------------------- subspace


def test_gather_picks_sample_vertices(device):
    rng = np.random.default_rng(7)
    t, n = 5, 30
    frames = rng.normal(size=(t, n, 3)).astype(np.float32)
    samples = np.array([0, 3, 4, 11, 29], np.int32)
    out = kss.gather(wp_vec3(frames, device), wp_i32(samples, device))
    np.testing.assert_array_equal(out.numpy(), frames[:, samples])
    none = kss.gather(wp_vec3(frames, device), wp.zeros(0, dtype=wp.int32, device=device))
    assert none.shape == (t, 0)


def test_build_subspace_finds_the_motion_subspace(device):
    # Trajectories of exact rank 6: the basis must span them and be orthonormal.
    rng = np.random.default_rng(9)
    t, n = 12, 400
    modes = rng.normal(size=(6, 3 * t))
    frames = (rng.normal(size=(n, 6)) @ modes).reshape(n, t, 3).transpose(1, 0, 2).astype(np.float32)
    data = problem.DeviceAnimation(
        frames=wp_vec3(frames, device), rest=wp_vec3d(frames[0], device), traj_sq=None,
        adj_offsets=None, adj=None, center=np.zeros(3), scale=1.0,
    )
    sub = build_subspace(data, residual=1e-9)
    u = sub.basis.numpy().transpose(0, 2, 1).reshape(3 * t, -1)
    assert 6 <= sub.rank <= 8
    np.testing.assert_allclose(u.T @ u, np.eye(sub.rank), atol=1e-5)
    x = frames.transpose(1, 0, 2).reshape(n, 3 * t).astype(np.float64)
    np.testing.assert_allclose(x @ u @ u.T, x, atol=1e-3 * np.abs(x).max())
    np.testing.assert_allclose(sub.coeffs.numpy(), x @ u, atol=1e-3 * np.abs(x).max())


def test_exact_and_sketched_bases_span_the_same_directions(monkeypatch):
    # Few frames take the exact eigenvectors, many the randomised sketch: the bones are ranked
    # by projections onto the basis's span, so both must keep the same span and rank, and the
    # exact one must be orthonormal and ordered by energy.
    rng = np.random.default_rng(5)
    t, p = 16, 600
    energy = np.geomspace(1.0, 1e-4, 10)
    modes = np.linalg.qr(rng.normal(size=(3 * t, 10)))[0].T * np.sqrt(energy)[:, None]
    x = rng.normal(size=(p, 10)) @ modes + 1e-6 * rng.normal(size=(p, 3 * t))
    sample = x.reshape(p, t, 3).transpose(1, 0, 2).astype(np.float32)
    assert 3 * t <= subspace_module.EXACT_WIDTHS * (8 + 10)  # the first call takes the exact path
    exact = trajectory_basis(sample, max_rank=8)
    monkeypatch.setattr(subspace_module, "EXACT_WIDTHS", 0)
    sketch = trajectory_basis(sample, max_rank=8)
    assert exact.directions.shape == sketch.directions.shape == (t, 8, 3)
    u = exact.directions.transpose(0, 2, 1).reshape(3 * t, -1).astype(np.float64)
    v = sketch.directions.transpose(0, 2, 1).reshape(3 * t, -1).astype(np.float64)
    np.testing.assert_allclose(u.T @ u, np.eye(8), atol=1e-5)
    np.testing.assert_allclose(u @ u.T, v @ v.T, atol=1e-4)
    captured = np.sum((x @ u) ** 2, axis=0)
    assert np.all(np.diff(captured) <= 1e-6 * captured[0])
    assert exact.screen_rank == sketch.screen_rank


def test_the_host_sample_and_basis_are_the_device_ones_bit_for_bit(device):
    # The solver finds the subspace's basis on the host while the frames go up: from
    # normalised_frames, which must be what upload() leaves on the device, bit for bit,
    # so that the subspace is the one gathered on the device.
    anim, _, _ = synthetic.articulated(3000, 11, 4, seed=3, max_influences=2)
    data = problem.upload(anim, device)
    picks = sample_vertices(anim.vertex_count, samples=500)
    host = problem.normalised_frames(anim, picks)
    np.testing.assert_array_equal(host, data.frames.numpy()[:, picks])
    for keep in (None, "auto", 3):
        gathered = build_subspace(data, samples=500, keep=keep)
        given_basis = build_subspace(data, basis=trajectory_basis(host, keep=keep))
        np.testing.assert_array_equal(given_basis.basis.numpy(), gathered.basis.numpy())
        np.testing.assert_array_equal(given_basis.coeffs.numpy(), gathered.coeffs.numpy())
        assert given_basis.screen_rank == gathered.screen_rank


@pytest.mark.parametrize("r", [1, 4, 7])  # a thread sums four directions: fewer, exactly, a part block
def test_project_and_bone_basis_match_numpy(device, r):
    rng = np.random.default_rng(8)
    t, n, b = 6, 25, 4
    frames = rng.normal(size=(t, n, 3)).astype(np.float32)
    basis = orthonormal_basis(t, r, rng)
    transforms = rigid_transforms(t, b, rng)
    coeffs = kss.project(wp_vec3(frames, device), wp_vec3(basis, device))
    assert coeffs.shape == (n, r)
    np.testing.assert_allclose(coeffs.numpy(), np.einsum("tia,tka->ik", frames, basis), rtol=1e-5, atol=1e-5)
    z = kss.bone_basis(wp_vec3(basis, device), wp_mat44d(transforms, device), b)
    assert z.shape == (b, r)
    expected = np.einsum("tka,tjac->jkc", basis.astype(np.float64), transforms[:, :, :3, :])
    np.testing.assert_allclose(z.numpy(), expected, rtol=1e-5, atol=1e-5)


def screening_problem(device, seed: int, t: int = 5, n: int = 80, b: int = 6):
    rng = np.random.default_rng(seed)
    rest = rng.normal(size=(n, 3))
    transforms = rigid_transforms(t, b, rng)
    labels = rng.integers(0, b, n)
    frames = np.einsum("tnij,nj->tni", transforms[:, labels, :3, :], homogeneous(rest))
    frames = (frames + 0.3 * rng.normal(size=frames.shape)).astype(np.float32)
    return rest, frames, transforms


@pytest.mark.parametrize("seed", [0, 1])
def test_screen_bones_with_full_rank_is_exact(device, seed):
    t, b = 5, 6
    rest, frames, transforms = screening_problem(device, seed, t=t, b=b)
    n = rest.shape[0]
    rng = np.random.default_rng(100 + seed)
    basis = orthonormal_basis(t, 3 * t, rng)  # r = 3T: the subspace is everything
    frames_d, rest_d, m_d = wp_vec3(frames, device), wp_vec3d(rest, device), wp_mat44d(transforms, device)
    basis_d = wp_vec3(basis, device)
    coeffs = kss.project(frames_d, basis_d)
    z = kss.bone_basis(basis_d, m_d, b)
    gram_q = km.transform_gram(m_d)
    screened = wp.zeros((n, 3), dtype=wp.int32, device=device)
    kss.screen_bones(coeffs, rest_d, z, gram_q, b, screened)
    exact = wp.zeros((n, 3), dtype=wp.int32, device=device)
    kc.best_bones(frames_d, rest_d, m_d, b, exact)

    errors = single_bone_errors(frames, rest, transforms)
    ranking = np.argsort(errors, axis=1, kind="stable")[:, :3]
    np.testing.assert_array_equal(exact.numpy(), ranking)  # best_bones is exact
    gap = np.diff(np.sort(errors, axis=1)[:, :3], axis=1).min()
    assert gap > 1e-4 * errors.max()  # no near-ties: float32 round-off (~1e-6 relative) cannot swap bones
    np.testing.assert_array_equal(screened.numpy()[:, 0], exact.numpy()[:, 0])
    np.testing.assert_array_equal(screened.numpy(), exact.numpy())


def test_screen_and_best_bones_respect_bone_count(device):
    t, b = 4, 5
    rest, frames, transforms = screening_problem(device, 3, t=t, b=b)
    n = rest.shape[0]
    basis = orthonormal_basis(t, 3 * t, np.random.default_rng(0))
    frames_d, rest_d, m_d = wp_vec3(frames, device), wp_vec3d(rest, device), wp_mat44d(transforms, device)
    basis_d = wp_vec3(basis, device)
    coeffs = kss.project(frames_d, basis_d)
    z = kss.bone_basis(basis_d, m_d, b)
    gram_q = km.transform_gram(m_d)
    errors = single_bone_errors(frames, rest, transforms)[:, :2]
    for launch in ("screen", "best"):
        out = wp.full((n, 3), 99, dtype=wp.int32, device=device)
        if launch == "screen":
            kss.screen_bones(coeffs, rest_d, z, gram_q, 2, out)
        else:
            kc.best_bones(frames_d, rest_d, m_d, 2, out)
        got = out.numpy()
        np.testing.assert_array_equal(got[:, :2], np.argsort(errors, axis=1, kind="stable"))
        np.testing.assert_array_equal(got[:, 2], -1)  # fewer bones than slots


# ------------------------------------------------------------------ clustering


def label_problem(device, seed: int = 0, n: int = 60, t: int = 4, b: int = 4):
    rest, frames, transforms = screening_problem(device, seed, t=t, n=n, b=b)
    labels = np.random.default_rng(seed + 50).integers(0, b, n).astype(np.int32)
    return rest, frames, transforms, labels


def full_subspace(frames, device, rng):
    """An exact (full-rank) subspace of the frames: coefficients then equal the trajectories."""
    t = frames.shape[0]
    basis = orthonormal_basis(t, 3 * t, rng)
    basis_d = wp_vec3(basis, device)
    return basis, basis_d, kss.project(wp_vec3(frames, device), basis_d)


def test_reassign_picks_the_best_bone_and_reports_its_error(device):
    rest, frames, transforms, labels = label_problem(device)
    rng = np.random.default_rng(3)
    _, basis_d, coeffs = full_subspace(frames, device, rng)
    m_d = wp_mat44d(transforms, device)
    n, b = rest.shape[0], transforms.shape[1]
    traj = prep.trajectory_norms(wp_vec3(frames, device))
    out = wp.zeros(n, dtype=wp.int32, device=device)
    errors = wp.zeros(n, dtype=wp.float64, device=device)
    kss.reassign(coeffs, wp_vec3d(rest, device), kss.bone_basis(basis_d, m_d, b), km.transform_gram(m_d), b,
                 wp_i32(labels, device), traj, out, errors)
    single = single_bone_errors(frames, rest, transforms)
    best = np.argmin(single, axis=1)
    assert (out.numpy() == best).mean() > 0.95  # full rank: exact up to float32 near-ties
    np.testing.assert_allclose(errors.numpy(), single[np.arange(n), out.numpy()], rtol=1e-3, atol=1e-4)


def test_reassign_keeps_vertices_home_on_ties(device):
    # Two bones with the same motion: nobody may leave its cluster for the twin.
    rest, frames, transforms, labels = label_problem(device, seed=4)
    transforms = transforms.copy()
    transforms[:, 1] = transforms[:, 0]
    labels = np.where(labels < 2, labels, 0).astype(np.int32)
    _, basis_d, coeffs = full_subspace(frames, device, np.random.default_rng(5))
    m_d = wp_mat44d(transforms, device)
    n = rest.shape[0]
    out = wp.zeros(n, dtype=wp.int32, device=device)
    errors = wp.zeros(n, dtype=wp.float64, device=device)
    kss.reassign(coeffs, wp_vec3d(rest, device), kss.bone_basis(basis_d, m_d, 2), km.transform_gram(m_d), 2,
                 wp_i32(labels, device), prep.trajectory_norms(wp_vec3(frames, device)), out, errors)
    np.testing.assert_array_equal(out.numpy(), labels)


def lanes_problem(seed: int, n: int, b: int, t: int = 6, r: int = 10):
    """A screening problem with many bones on the CPU: (coeffs, rest, bone basis, Gram) as the solver holds them."""
    rest, frames, transforms = screening_problem("cpu", seed, t=t, n=n, b=b)
    rng = np.random.default_rng(seed + 1000)
    basis_d = wp_vec3(orthonormal_basis(t, r, rng), "cpu")
    m_d = wp_mat44d(transforms, "cpu")
    coeffs = kss.project(wp_vec3(frames, "cpu"), basis_d)
    return coeffs, wp_vec3d(rest, "cpu"), kss.bone_basis(basis_d, m_d, b), km.transform_gram(m_d), rng


@pytest.mark.parametrize("b", [8, 33, 70])  # one, two and three chunks of lanes
def test_screen_by_lanes_is_the_bone_by_bone_screen_bit_for_bit(b):
    from warpskin.ssdr import kernels_lanes

    assert kernels_lanes.by_lanes("cpu", kernels_lanes.LANES_MIN_BONES)
    assert not kernels_lanes.by_lanes("cpu", kernels_lanes.LANES_MIN_BONES - 1)
    coeffs, rest, z, gram_q, rng = lanes_problem(b, 300, b)
    n = rest.shape[0]
    for slots, rank in ((1, 10), (3, 7), (8, 4)):
        alive = wp_i32((rng.random(b) > 0.2).astype(np.int32), "cpu")
        lists = []
        for lanes in (False, True):
            out = wp.full((n, slots), 99, dtype=wp.int32, device="cpu")
            kss.screen_bones(coeffs, rest, z, gram_q, b, out, rank=rank, alive=alive, lanes=lanes)
            lists.append(out.numpy())
        np.testing.assert_array_equal(lists[1], lists[0])
        assert (lists[0][:, 0] >= 0).all() and not np.isin(lists[0], np.flatnonzero(alive.numpy() == 0)).any()


@pytest.mark.parametrize("b", [8, 33, 70])
def test_reassign_by_lanes_is_the_bone_by_bone_reassign_bit_for_bit(b):
    coeffs, rest, z, gram_q, rng = lanes_problem(100 + b, 300, b)
    n = rest.shape[0]
    labels = rng.integers(-1, b, n).astype(np.int32)  # -1: a vertex with no cluster yet
    traj = wp_f64(rng.random(n) * 50.0, "cpu")
    got = []
    for lanes in (False, True):
        out = wp.zeros(n, dtype=wp.int32, device="cpu")
        errors = wp.zeros(n, dtype=wp.float64, device="cpu")
        kss.reassign(coeffs, rest, z, gram_q, b, wp_i32(labels, "cpu"), traj, out, errors, rank=7, lanes=lanes)
        got.append((out.numpy(), errors.numpy()))
    np.testing.assert_array_equal(got[1][0], got[0][0])
    np.testing.assert_array_equal(got[1][1], got[0][1])
    assert 0 < (got[0][0] != labels).sum() < n  # some vertices move, some stay home


def test_seed_distance_matches_numpy(device):
    rest, frames, transforms, labels = label_problem(device, seed=2)
    _, _, coeffs = full_subspace(frames, device, np.random.default_rng(6))
    seed_of_label = np.array([5, -1, 17, 0], np.int32)
    out = wp.zeros(rest.shape[0], dtype=wp.float64, device=device)
    kss.seed_distance(coeffs, wp_vec3d(rest, device), wp_i32(labels, device), wp_i32(seed_of_label, device), out)
    s = seed_of_label[labels]
    f = frames.astype(np.float64)
    expected = ((rest - rest[s]) ** 2).sum(1) + ((f - f[:, s]) ** 2).sum(axis=(0, 2))
    expected[s < 0] = -1.0
    np.testing.assert_allclose(out.numpy(), expected, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("chunks", [None, 4])
def test_subspace_frame_moments_equal_exact_ones_at_full_rank(device, chunks):
    rest, frames, transforms, labels = label_problem(device, seed=7)
    n, b = rest.shape[0], transforms.shape[1]
    rng = np.random.default_rng(8)
    indices, weights = sparse_weights(n, b, 2, rng)
    _, basis_d, coeffs = full_subspace(frames, device, rng)
    i_d, w_d, rest_d = wp_i32(indices, device), wp_f64(weights, device), wp_vec3d(rest, device)
    segments = build_segments(i_d, w_d, b)
    exact = km.frame_moments(wp_vec3(frames, device), rest_d, w_d, segments, b).numpy()
    approx = kss.subspace_frame_moments(basis_d, coeffs, rest_d, segments, b, chunks=chunks).numpy()
    np.testing.assert_allclose(approx, exact, rtol=1e-4, atol=1e-4 * np.abs(exact).max())


def test_segment_sum_argmax_split_relabel(device):
    rng = np.random.default_rng(9)
    n, b = 50, 5
    labels = rng.integers(0, b - 1, n).astype(np.int32)  # cluster b-1 is empty
    values = rng.random(n)
    values[7] = values[8] = 2.0  # a tie: the first (lower) vertex wins
    labels[7] = labels[8] = 0
    labels_d = wp_i32(labels, device)
    ones = wp_f64(np.ones((n, 1)), device)
    seg = build_segments(labels_d.reshape((n, 1)), ones, b)
    values_d = wp_f64(values, device)

    sums = wp.zeros(b, dtype=wp.float64, device=device)
    kc.segment_sum(values_d, seg.order, seg.offsets, sums)
    np.testing.assert_allclose(sums.numpy(), np.bincount(labels, weights=values, minlength=b), rtol=1e-12)

    active = np.array([1, 1, 0, 1, 1], np.int32)
    best = wp.zeros(b, dtype=wp.int32, device=device)
    kc.segment_argmax(values_d, seg.order, seg.offsets, wp_i32(active, device), best)
    expected = [int(np.flatnonzero(labels == j)[np.argmax(values[labels == j])]) if active[j] and (labels == j).any() else -1 for j in range(b)]
    assert best.numpy().tolist() == expected
    assert expected[0] == 7

    dist_a, dist_b = rng.random(n), rng.random(n)
    new_label_of = np.array([-1, 4, -1, -1, -1], np.int32)
    split = wp_i32(labels, device)
    kc.split(wp_f64(dist_a, device), wp_f64(dist_b, device), wp_i32(new_label_of, device), split)
    expected_split = np.where((labels == 1) & (dist_b < dist_a), 4, labels)
    np.testing.assert_array_equal(split.numpy(), expected_split)

    mapping = np.array([3, 2, 1, 0, -1], np.int32)
    kc.relabel(split, wp_i32(mapping, device))
    np.testing.assert_array_equal(split.numpy(), mapping[expected_split])


@pytest.mark.parametrize("chunks", [1, 3, 64])
def test_chunked_segment_argmax_and_sum_match_one_pass(device, chunks):
    # Chunk winners compared in order must give the single pass's answer, ties
    # (first vertex wins) included, also when they fall in different chunks and
    # when most chunks of a small cluster are empty.
    rng = np.random.default_rng(21)
    n, b = 400, 6
    labels = rng.integers(0, b - 1, n).astype(np.int32)  # cluster b-1 is empty
    values = rng.integers(0, 5, n).astype(np.float64)  # many ties
    values[labels == 2] = 0.0  # a cluster of zeros: its first vertex
    labels_d = wp_i32(labels, device)
    seg = build_segments(labels_d.reshape((n, 1)), wp_f64(np.ones((n, 1)), device), b)
    active = np.array([1, 1, 1, 0, 1, 1], np.int32)
    best = wp.zeros(b, dtype=wp.int32, device=device)
    kc.segment_argmax(wp_f64(values, device), seg.order, seg.offsets, wp_i32(active, device), best, chunks=chunks)
    expected = [
        int(np.flatnonzero(labels == j)[np.argmax(values[labels == j])]) if active[j] and (labels == j).any() else -1
        for j in range(b)
    ]
    assert best.numpy().tolist() == expected

    sums = wp.zeros(b, dtype=wp.float64, device=device)
    kc.segment_sum(wp_f64(values, device), seg.order, seg.offsets, sums, chunks=chunks)
    np.testing.assert_allclose(sums.numpy(), np.bincount(labels, weights=values, minlength=b), rtol=1e-12)


def test_jittered_is_a_seeded_factor_in_range(device):
    values = np.linspace(1.0, 2.0, 200)
    outs = []
    for seed in (3, 3, 4):
        out = wp.zeros(200, dtype=wp.float64, device=device)
        kc.jittered(wp_f64(values, device), seed, out)
        outs.append(out.numpy())
    factor = outs[0] / values
    assert (factor >= 0.5).all() and (factor < 1.5).all()
    np.testing.assert_array_equal(outs[0], outs[1])
    assert not np.array_equal(outs[0], outs[2])


# ------------------------------------------------------------------------ prep


def test_normalise_and_trajectory_norms(device):
    rng = np.random.default_rng(11)
    frames = (100.0 + 5.0 * rng.normal(size=(4, 20, 3))).astype(np.float32)
    center = np.array([100.0, 101.0, 99.0], np.float32)
    points = wp_vec3(frames, device)
    bad = prep.normalise_in_place(points, center, 0.2)
    np.testing.assert_array_equal(bad, np.zeros(4, bool))
    np.testing.assert_allclose(points.numpy(), (frames - center) * np.float32(0.2), rtol=1e-5, atol=1e-5)
    norms = prep.trajectory_norms(points)
    p = points.numpy().astype(np.float64)
    np.testing.assert_allclose(norms.numpy(), (p**2).sum(axis=(0, 2)), rtol=1e-12)


def test_normalise_flags_the_frames_with_nan_or_infinite_points(device):
    frames = np.ones((5, 30, 3), np.float32)
    frames[1, 7, 2] = np.nan
    frames[3, 0, 0] = np.inf
    frames[4, 29, 1] = -np.inf
    bad = prep.normalise_in_place(wp_vec3(frames, device), np.zeros(3, np.float32), 1.0)
    np.testing.assert_array_equal(bad, np.isnan(frames).any(axis=(1, 2)) | np.isinf(frames).any(axis=(1, 2)))


# ------------------------------------------------------ CPU launches in chunks


@pytest.mark.parametrize("threads", ["1", "3"])
def test_cpu_launches_split_over_threads_give_the_same_results(monkeypatch, threads):
    # 700 vertices: the per-vertex launches are cut into chunks (WARPSKIN_THREADS of them);
    # each chunk's offset must land on the right vertices and frames.
    monkeypatch.setenv("WARPSKIN_THREADS", threads)
    device = wp.get_device("cpu")
    t, b = 5, 6
    rest, frames, transforms = screening_problem(device, 12, t=t, n=700, b=b)
    n = rest.shape[0]
    rng = np.random.default_rng(13)
    indices, weights = sparse_weights(n, b, 2, rng)
    basis = orthonormal_basis(t, 3 * t, rng)
    frames_d, rest_d, m_d = wp_vec3(frames, device), wp_vec3d(rest, device), wp_mat44d(transforms, device)
    basis_d = wp_vec3(basis, device)

    skinned = ks.skin_sparse(rest_d, wp_i32(indices, device), wp_f64(weights, device), m_d).numpy()
    np.testing.assert_allclose(skinned, Skinning(rest, indices, weights, transforms).skin(), rtol=1e-5, atol=1e-5)
    coeffs = kss.project(frames_d, basis_d)
    np.testing.assert_allclose(coeffs.numpy(), np.einsum("tia,tka->ik", frames, basis), rtol=1e-4, atol=1e-4)
    norms = prep.trajectory_norms(frames_d).numpy()
    np.testing.assert_allclose(norms, (frames.astype(np.float64) ** 2).sum(axis=(0, 2)), rtol=1e-12)
    screened = wp.zeros((n, 1), dtype=wp.int32, device=device)
    kss.screen_bones(coeffs, rest_d, kss.bone_basis(basis_d, m_d, b), km.transform_gram(m_d), b, screened)
    best = np.argmin(single_bone_errors(frames, rest, transforms), axis=1)
    assert (screened.numpy()[:, 0] == best).mean() > 0.99  # full rank: exact up to float32 near-ties
    exact = wp.zeros((n, 1), dtype=wp.int32, device=device)
    kc.best_bones(frames_d, rest_d, m_d, b, exact)
    np.testing.assert_array_equal(exact.numpy()[:, 0], best)


def _count_launches(monkeypatch):
    # How many wp.launch calls (chunks) the launcher makes, by kernel name.
    from warpskin.kernels import launch as kl

    counts: dict = {}
    plain = wp.launch

    def counted(kernel, *a, **k):
        counts[kernel.key] = counts.get(kernel.key, 0) + 1
        return plain(kernel, *a, **k)

    monkeypatch.setattr(kl.wp, "launch", counted)
    return counts


def test_the_transform_gram_and_extrapolation_split_only_when_their_work_pays(monkeypatch):
    # Long sequences: split over the threads (the calling thread runs one chunk), the same
    # sums bit for bit as on one thread; a short one's few products stay on one thread.
    from warpskin.ssdr import kernels_transforms as kt

    device = wp.get_device("cpu")
    rng = np.random.default_rng(5)
    b = 8
    results = {}
    for threads in ("1", "3"):
        monkeypatch.setenv("WARPSKIN_THREADS", threads)
        counts = _count_launches(monkeypatch)
        long_m = rigid_transforms(2000, b, rng=np.random.default_rng(1))
        old = rigid_transforms(2000, b, rng=np.random.default_rng(2))
        m_d = wp_mat44d(long_m, device)
        gram = km.transform_gram(m_d).numpy()
        out = wp.empty_like(m_d)
        kt.extrapolate_rigid(m_d, wp_mat44d(old, device), 0.5, out)
        short_m = rigid_transforms(10, b, rng=np.random.default_rng(4))
        short = km.transform_gram(wp_mat44d(short_m, device)).numpy()
        results[threads] = (gram, out.numpy(), dict(counts), short, short_m)
        monkeypatch.undo()
    gram, extrapolated, counts, short, short_m = results["3"]
    for got, m in ((gram, long_m), (short, short_m)):
        expected = np.einsum("tjab,tkac->jkbc", m, m)
        expected[:, :, 3, 3] -= m.shape[0]  # the homogeneous row's 1 * 1 per frame is dropped
        np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-8)
    np.testing.assert_array_equal(gram, results["1"][0])
    np.testing.assert_array_equal(extrapolated, results["1"][1])
    gram_key = km._transform_gram.key
    assert counts[gram_key] == 3 + 1  # the long Gram in three chunks, the short one whole
    assert counts[kt._extrapolate_rigid.key] == 3


def test_a_launch_of_several_dimensions_keeps_its_min_chunk(monkeypatch):
    # Rows of the first dimension are the unit of a split: fewer than two chunks' worth
    # of them run on one thread.
    from warpskin.kernels.launch import launch
    from warpskin.ssdr import kernels_transforms as kt

    monkeypatch.setenv("WARPSKIN_THREADS", "2")
    counts = _count_launches(monkeypatch)
    device = wp.get_device("cpu")
    m = wp_mat44d(rigid_transforms(6, 3, np.random.default_rng(3)), device)
    out = wp.empty_like(m)
    launch(kt._extrapolate_rigid, dim=out.shape, inputs=[m, m, 0.0, out], device=device, min_chunk=4)
    assert counts[kt._extrapolate_rigid.key] == 1
    launch(kt._extrapolate_rigid, dim=out.shape, inputs=[m, m, 0.0, out], device=device)
    assert counts[kt._extrapolate_rigid.key] == 3  # default for several dimensions: any row
    np.testing.assert_allclose(out.numpy(), m.numpy(), atol=1e-12)


def test_a_chunk_that_ended_late_gets_fewer_rows_next_time(monkeypatch):
    from warpskin.kernels import launch as kl

    monkeypatch.setattr(kl, "_bounds", {})
    kl._rebalance("k", [0, 50, 100], [2.0, 1.0])  # the first chunk took twice as long
    cut = kl._bounds["k"]
    assert cut[0] == 0 and cut[-1] == 100 and 25 < cut[1] < 50
    kl._rebalance("k", cut, [1.0, 1.0])  # ended together: stays
    assert kl._bounds["k"] == cut
    kl._rebalance("k3", [0, 30, 60, 90], [0.1, 9.0, 0.1])  # no chunk falls below an eighth of its share
    sizes = np.diff(kl._bounds["k3"])
    assert sizes.sum() == 90 and sizes.min() >= 90 // 24 and sizes[1] < 30 < sizes[0]


def test_an_interrupt_in_the_calling_threads_chunk_comes_out_as_itself(monkeypatch):
    # Ctrl-C is raised in the calling thread, often right as its chunk's launch returns: the
    # launch must wait for the pool's chunks and raise KeyboardInterrupt, nothing else (the
    # command turns only that into "interrupted; no output written").
    from warpskin.kernels import launch as kl
    from warpskin.ssdr import kernels_moments as km

    monkeypatch.setenv("WARPSKIN_THREADS", "2")
    finished = []
    real = kl._timed_launch

    def interrupted(kernel, dim, inputs, device):
        end = real(kernel, dim, inputs, device)
        finished.append(inputs[0])
        if inputs[0] == 0:
            raise KeyboardInterrupt
        return end

    monkeypatch.setattr(kl, "_timed_launch", interrupted)
    m_d = wp_mat44d(rigid_transforms(2000, 8, rng=np.random.default_rng(1)), wp.get_device("cpu"))
    with pytest.raises(KeyboardInterrupt):
        km.transform_gram(m_d)
    assert len(finished) == 2  # the other chunk ended before the interrupt left the launch


def test_split_launches_give_the_same_result_wherever_the_chunks_are_cut(monkeypatch):
    # The bounds move with the chunks' timings; the result must not: a thread's work
    # depends on its index only.
    from warpskin.kernels import launch as kl
    from warpskin.ssdr import kernels_moments as km

    device = wp.get_device("cpu")
    m_d = wp_mat44d(rigid_transforms(2000, 8, rng=np.random.default_rng(1)), device)
    monkeypatch.setenv("WARPSKIN_THREADS", "1")
    whole = km.transform_gram(m_d).numpy()
    monkeypatch.setenv("WARPSKIN_THREADS", "3")
    monkeypatch.setattr(kl, "_bounds", {})
    odd = lambda split, bounds, ends: kl._bounds.__setitem__(split, [0, 1, bounds[-1] - 1, bounds[-1]])  # noqa: E731
    monkeypatch.setattr(kl, "_rebalance", odd)
    counts = _count_launches(monkeypatch)
    first = km.transform_gram(m_d).numpy()  # even thirds; then the odd cut above
    skewed = km.transform_gram(m_d).numpy()
    assert counts[km._transform_gram.key] == 6
    np.testing.assert_array_equal(first, whole)
    np.testing.assert_array_equal(skewed, whole)


@pytest.mark.parametrize("staged", [False, True])
def test_frames_reach_the_device_bit_for_bit(device, staged, monkeypatch):
    # Staged: through pinned buffers of 1000 points (on CUDA; the CPU always copies plainly),
    # the last one partly filled, each refilled only after the card has read it.
    if staged:
        monkeypatch.setattr(problem, "UPLOAD_STAGED_BYTES", 0)
        monkeypatch.setattr(problem, "UPLOAD_CHUNK_BYTES", 12 * 1000)
    frames = np.random.default_rng(3).normal(size=(7, 1234, 3)).astype(np.float32)
    got = problem.frames_to_device(frames, device)
    assert got.shape == (7, 1234) and got.device == wp.get_device(device)
    np.testing.assert_array_equal(got.numpy(), frames)


@pytest.mark.parametrize("seed", [0, 1])
def test_mesh_parts_names_each_parts_lowest_vertex(device, seed):
    # Random chains and stray vertices: every vertex gets the lowest index of its connected
    # part, as a breadth-first search over the same adjacency finds it.
    rng = np.random.default_rng(seed)
    n = 300
    order = rng.permutation(n)
    cuts = np.sort(rng.choice(np.arange(1, n), 12, replace=False))
    neighbours = [set() for _ in range(n)]
    for part in np.split(order, cuts):
        for a, b in zip(part[:-1], part[1:]):  # a long shuffled chain: many hook rounds
            neighbours[a].add(b)
            neighbours[b].add(a)
        for _ in range(len(part) // 4):
            a, b = rng.choice(part, 2)
            if a != b:
                neighbours[a].add(b)
                neighbours[b].add(a)
    offsets = np.concatenate([[0], np.cumsum([len(x) for x in neighbours])]).astype(np.int32)
    flat = np.array([j for x in neighbours for j in sorted(x)], np.int32)
    expected = np.full(n, -1)
    for start in range(n):
        if expected[start] < 0:
            seen, todo = {start}, [start]
            while todo:
                todo = [j for i in todo for j in neighbours[i] if j not in seen and not seen.add(j)]
            expected[list(seen)] = min(seen)
    got = kc.mesh_parts(wp.array(offsets, dtype=wp.int32, device=device), wp.array(flat, dtype=wp.int32, device=device),
                        n, device).numpy()  # fmt: skip
    np.testing.assert_array_equal(got, expected)


@pytest.mark.parametrize("dtype,shape", [(wp.float64, ()), (wp.vec4d, (4,)), (wp.mat44d, (4, 4))])
def test_chunk_sums_add_the_tables_in_chunk_order_bit_for_bit(device, dtype, shape):
    # Vectors and matrices are summed a float64 entry a thread: the same adds in the same order
    # as numpy's running sum over the chunks, for each element type the solvers sum; twice, so
    # that the second call goes through the cached views of the same tables.
    rng = np.random.default_rng(4)
    partial_np = rng.normal(size=(7, 5, 3, *shape)) * 10.0 ** rng.integers(-8, 8, size=(7, 5, 3, *shape))
    expected = partial_np[0].copy()
    for c in range(1, 7):
        expected = expected + partial_np[c]
    partial = wp.array(partial_np, dtype=dtype, device=device)
    out = wp.empty((5, 3), dtype=dtype, device=device)
    for _ in range(2):
        out.zero_()
        sums.sum_chunks(partial, out)
        np.testing.assert_array_equal(out.numpy(), expected)
