"""Rigid bone transform updates (``kernels.transforms.update_transforms``) from moment tables.

The moments come from the launchers ``build_segments``, ``pair_moments``,
``pair_neighbours`` and ``frame_moments``; the truth from known rigid motions.
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from scipy.spatial.transform import Rotation

from warpskin.ssdr import kernels_moments as km
from warpskin.kernels import common as ks
from warpskin.ssdr import kernels_transforms as kt
from warpskin.kernels.segments import build_segments
from warpskin.model import Skinning


def rigid(frame_count: int, bone_count: int, rng, angle: float = np.pi) -> np.ndarray:
    m = np.tile(np.eye(4), (frame_count, bone_count, 1, 1))
    rotvec = rng.normal(size=(frame_count * bone_count, 3))
    rotvec *= (angle * rng.random((frame_count * bone_count, 1))) / np.linalg.norm(rotvec, axis=1, keepdims=True)
    m[..., :3, :3] = Rotation.from_rotvec(rotvec).as_matrix().reshape(frame_count, bone_count, 3, 3)
    m[..., :3, 3] = rng.normal(size=(frame_count, bone_count, 3))
    return m


def perturbed(transforms: np.ndarray, rng, angle: float, shift: float) -> np.ndarray:
    """Each transform moved by a small random rotation and translation."""
    out = transforms.copy()
    count = transforms.shape[0] * transforms.shape[1]
    delta = Rotation.from_rotvec(angle * rng.normal(size=(count, 3))).as_matrix().reshape(transforms.shape[:2] + (3, 3))
    out[..., :3, :3] = delta @ transforms[..., :3, :3]
    out[..., :3, 3] += shift * rng.normal(size=transforms.shape[:2] + (3,))
    return out


class Fit:
    """Moments of fixed weights on the device, and a transforms buffer to update."""

    def __init__(self, rest, frames, indices, weights, bone_count, initial, device):
        self.device = device
        self.rest = np.asarray(rest, np.float64)
        self.frames = np.asarray(frames, np.float32)
        self.indices = np.asarray(indices, np.int32)
        self.weights = np.asarray(weights, np.float64)
        self.rest_d = wp.array(self.rest, dtype=wp.vec3d, device=device)
        self.frames_d = wp.array(self.frames, dtype=wp.vec3, device=device)
        self.idx_d = wp.array(self.indices, dtype=wp.int32, device=device)
        self.w_d = wp.array(self.weights, dtype=wp.float64, device=device)
        segments = build_segments(self.idx_d, self.w_d, bone_count)
        self.pair = km.pair_moments(self.rest_d, self.idx_d, self.w_d, segments, bone_count)
        self.counts, self.neighbours = km.pair_neighbours(self.pair)
        self.frame_mom = km.frame_moments(self.frames_d, self.rest_d, self.w_d, segments, bone_count)
        self.transforms = wp.array(np.asarray(initial, np.float64), dtype=wp.mat44d, device=device)

    def sweep(self, sweeps: int = 1) -> np.ndarray:
        kt.update_transforms(self.frame_mom, self.pair, self.counts, self.neighbours, self.transforms, sweeps=sweeps)
        return self.transforms.numpy()

    def error(self) -> float:
        """Squared LBS error of the current transforms, by the numpy reference skinning."""
        model = Skinning(self.rest, self.indices, self.weights, self.transforms.numpy()).skin()
        return float(((model - self.frames.astype(np.float64)) ** 2).sum())

    def kernel_error(self) -> float:
        sq_sum, _ = ks.skin_errors(self.frames_d, self.rest_d, self.idx_d, self.w_d, self.transforms)
        return float(sq_sum.sum())


def assert_rotations(transforms: np.ndarray, atol: float = 1e-9) -> None:
    assert np.isfinite(transforms).all()
    r = transforms[..., :3, :3]
    eye = np.broadcast_to(np.eye(3), r.shape)
    np.testing.assert_allclose(r @ np.swapaxes(r, -1, -2), eye, atol=atol)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=atol)
    np.testing.assert_allclose(transforms[..., 3, :], np.broadcast_to([0.0, 0.0, 0.0, 1.0], transforms.shape[:-1]), atol=0)


def one_hot_problem(rng, n: int = 120, t: int = 5, b: int = 4):
    rest = rng.normal(size=(n, 3))
    labels = np.arange(n) % b
    truth = rigid(t, b, rng)
    indices = labels[:, None].astype(np.int32)
    weights = np.ones((n, 1))
    frames = Skinning(rest, indices, weights, truth).skin()
    return rest, frames, indices, weights, truth


# ----------------------------------------------------------------------- tests


def test_one_hot_weights_recover_the_motion_in_one_sweep(device):
    # One bone per vertex: no coupling, each update is plain Kabsch, exact from any start.
    rng = np.random.default_rng(0)
    rest, frames, indices, weights, truth = one_hot_problem(rng)
    t, b = truth.shape[:2]
    fit = Fit(rest, frames, indices, weights, b, np.tile(np.eye(4), (t, b, 1, 1)), device)
    assert (fit.counts.numpy() == 0).all()
    got = fit.sweep()
    assert_rotations(got)
    np.testing.assert_allclose(got, truth, atol=2e-6)  # float32 frames
    assert fit.error() < 1e-9


def test_kabsch_matches_numpy_svd_on_noisy_data(device):
    # With noise there is no exact motion: compare with the textbook weighted Kabsch in numpy.
    rng = np.random.default_rng(1)
    rest, frames, indices, weights, truth = one_hot_problem(rng, n=60, t=3, b=3)
    frames = frames + 0.2 * rng.normal(size=frames.shape)
    fit = Fit(rest, frames, indices, weights, 3, truth, device)
    got = fit.sweep()
    assert_rotations(got)
    f = fit.frames.astype(np.float64)
    for tt in range(3):
        for j in range(3):
            mine = indices[:, 0] == j
            p, q = rest[mine], f[tt, mine]
            pc, qc = p.mean(0), q.mean(0)
            u, _, vt = np.linalg.svd((q - qc).T @ (p - pc))
            d = np.sign(np.linalg.det(u @ vt))
            r = u @ np.diag([1.0, 1.0, d]) @ vt
            # (1e-6: the kernel's tiny pull towards the previous rotation, 1e-7 of the mass, shows.)
            np.testing.assert_allclose(got[tt, j, :3, :3], r, atol=1e-6)
            np.testing.assert_allclose(got[tt, j, :3, 3], qc - r @ pc, atol=1e-6)


def blended_problem(rng, n: int = 150, t: int = 4, b: int = 4):
    """Two bones per vertex, weights along a chain (like a skinned limb), noiseless LBS."""
    rest = rng.normal(size=(n, 3))
    rest[:, 0] = np.linspace(0.0, b, n)
    segment = np.minimum(rest[:, 0].astype(int), b - 1)
    other = np.clip(segment + np.where(rest[:, 0] % 1.0 < 0.5, -1, 1), 0, b - 1)
    indices = np.stack([segment, other], axis=1).astype(np.int32)
    second = np.where(other == segment, 0.0, 0.5 * rng.random(n))
    weights = np.stack([1.0 - second, second], axis=1)
    truth = rigid(t, b, rng, angle=0.8)
    frames = Skinning(rest, indices, weights, truth).skin()
    return rest, frames, indices, weights, truth


def test_blended_weights_converge_to_the_truth_from_nearby(device):
    rng = np.random.default_rng(2)
    rest, frames, indices, weights, truth = blended_problem(rng)
    fit = Fit(rest, frames, indices, weights, truth.shape[1], perturbed(truth, rng, 0.05, 0.05), device)
    assert (fit.counts.numpy() > 0).all()  # the bones are coupled
    errors = [fit.error()]
    for _ in range(60):
        fit.sweep()
        errors.append(fit.error())
    steps = np.diff(errors)
    assert (steps <= 1e-9 * np.array(errors[:-1]) + 1e-12).all(), "the error rose in a sweep"
    assert errors[-1] < 1e-8 * errors[0]
    got = fit.transforms.numpy()
    assert_rotations(got)
    np.testing.assert_allclose(got, truth, atol=1e-4)


def test_sweeps_decrease_the_error_monotonically_from_identity(device):
    rng = np.random.default_rng(3)
    rest, frames, indices, weights, truth = blended_problem(rng, b=5)
    frames = frames + 0.02 * rng.normal(size=frames.shape)
    t, b = truth.shape[:2]
    fit = Fit(rest, frames, indices, weights, b, np.tile(np.eye(4), (t, b, 1, 1)), device)
    errors = [fit.error()]
    for _ in range(15):
        fit.sweep()
        errors.append(fit.error())
        np.testing.assert_allclose(fit.kernel_error(), errors[-1], rtol=1e-6)
    steps = np.diff(errors)
    assert (steps <= 1e-9 * np.array(errors[:-1]) + 1e-12).all(), "the error rose in a sweep"
    assert errors[-1] < 0.05 * errors[0]
    assert_rotations(fit.transforms.numpy())


def test_several_sweeps_in_one_launch_equal_one_at_a_time(device):
    rng = np.random.default_rng(4)
    rest, frames, indices, weights, truth = blended_problem(rng)
    start = perturbed(truth, rng, 0.2, 0.2)
    once = Fit(rest, frames, indices, weights, truth.shape[1], start, device)
    for _ in range(4):
        once.sweep()
    together = Fit(rest, frames, indices, weights, truth.shape[1], start, device)
    np.testing.assert_allclose(together.sweep(sweeps=4), once.transforms.numpy(), rtol=0, atol=1e-12)


def degenerate_problem(rng, t: int = 3):
    """Bone 0: one vertex; bone 1: collinear points; bone 2: no vertices; bone 3: a normal cloud;
    bone 4: one vertex with a weight so small that its mass is below the threshold."""
    truth = rigid(t, 5, rng)
    single = rng.normal(size=(1, 3))
    line = rng.normal(size=3) + np.linspace(-1.0, 1.0, 7)[:, None] * rng.normal(size=3)
    cloud = rng.normal(size=(20, 3))
    faint = rng.normal(size=(1, 3))
    rest = np.concatenate([single, line, cloud, faint])
    indices = np.array([[0, 2]] + [[1, 2]] * 7 + [[3, 2]] * 20 + [[4, 3]], np.int32)
    weights = np.zeros((rest.shape[0], 2))
    weights[:, 0] = 1.0
    weights[-1] = [1e-7, 1.0 - 1e-7]
    frames = Skinning(rest, indices, weights, truth).skin()
    return rest, frames, indices, weights, truth


@pytest.mark.parametrize("start", ["identity", "random", "truth"])
def test_degenerate_bones_stay_valid_rotations(device, start):
    rng = np.random.default_rng(5)
    rest, frames, indices, weights, truth = degenerate_problem(rng)
    t = truth.shape[0]
    initial = {
        "identity": np.tile(np.eye(4), (t, 5, 1, 1)),
        "random": rigid(t, 5, np.random.default_rng(6)),
        "truth": truth,
    }[start]
    fit = Fit(rest, frames, indices, weights, 5, initial, device)
    got = fit.sweep(sweeps=3)
    assert_rotations(got)
    f = fit.frames.astype(np.float64)
    # Whatever the degeneracy, the points the bone has are matched exactly.
    np.testing.assert_allclose(got[:, 0, :3, :3] @ rest[0] + got[:, 0, :3, 3], f[:, 0], atol=1e-5)
    line = slice(1, 8)
    mapped = np.einsum("tab,nb->tna", got[:, 1, :3, :3], rest[line]) + got[:, 1, None, :3, 3]
    np.testing.assert_allclose(mapped, f[:, line], atol=1e-5)
    np.testing.assert_allclose(got[:, 3], truth[:, 3], atol=1e-5)
    # No vertices, or too little weight: the previous transform is kept as it was.
    np.testing.assert_array_equal(got[:, 2], initial[:, 2])
    np.testing.assert_array_equal(got[:, 4], initial[:, 4])
    if start == "truth":
        # An exact fit is kept: the free rotations (about the point, about the line) do not drift.
        np.testing.assert_allclose(got, truth, atol=1e-5)


def test_all_vertices_on_one_point(device):
    rng = np.random.default_rng(7)
    t = 3
    truth = rigid(t, 1, rng)
    rest = np.repeat(rng.normal(size=(1, 3)), 10, axis=0)
    indices = np.zeros((10, 1), np.int32)
    weights = np.ones((10, 1))
    frames = Skinning(rest, indices, weights, truth).skin()
    fit = Fit(rest, frames, indices, weights, 1, np.tile(np.eye(4), (t, 1, 1, 1)), device)
    got = fit.sweep()
    assert_rotations(got)
    np.testing.assert_allclose(np.einsum("tab,b->ta", got[:, 0, :3, :3], rest[0]) + got[:, 0, :3, 3], frames[:, 0], atol=1e-5)


@wp.kernel
def _closest_rotations(h: wp.array(dtype=wp.mat33d), out: wp.array(dtype=wp.mat33d)):
    i = wp.tid()
    out[i] = kt.closest_rotation(h[i])


def test_closest_rotation_matches_numpy_svd_on_every_path(device):
    # Random matrices (some reflecting: the SVD path), near-rotations at several scales and
    # ill-conditioned ones (the Newton path, or the SVD where det h is too small), and
    # singular ones (one point, points on a line): each against U diag(1, 1, det(U V^T)) V^T.
    rng = np.random.default_rng(7)
    n = 400
    r = np.linalg.qr(rng.normal(size=(n, 3, 3)))[0]
    r[np.linalg.det(r) < 0] *= -1
    h = rng.normal(size=(n, 3, 3))
    q = n // 4
    h[:q] = r[:q] * rng.uniform(1e-3, 1e3, size=(q, 1, 1)) + 1e-3 * rng.normal(size=(q, 3, 3))
    h[q : 2 * q] = r[q : 2 * q] @ np.diag([1.0, 1e-3, 1e-7])
    h[2 * q : 2 * q + 20] = np.einsum("ni,nj->nij", rng.normal(size=(20, 3)), rng.normal(size=(20, 3)))
    u, sigma, vt = np.linalg.svd(h)
    sign = np.ones((n, 3))
    sign[:, 2] = np.sign(np.linalg.det(u @ vt))
    truth = np.einsum("nij,nj,njk->nik", u, sign, vt)
    out = wp.zeros(n, dtype=wp.mat33d, device=device)
    wp.launch(_closest_rotations, dim=n, inputs=[wp.array(h, dtype=wp.mat33d, device=device), out], device=device)
    got = out.numpy()
    np.testing.assert_allclose(got @ np.swapaxes(got, 1, 2), np.broadcast_to(np.eye(3), got.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(got), 1.0, atol=1e-12)
    # Where the problem has one answer (sigma_2 > sigma_3 clearly), it is the SVD's.
    unique = sigma[:, 1] > 1e-6 * sigma[:, 0]
    assert unique.sum() > 300
    np.testing.assert_allclose(got[unique], truth[unique], atol=1e-9)
    # Where it does not (rank <= 1), the answer still attains the optimum tr(R^T h).
    np.testing.assert_allclose(np.einsum("nij,nij->n", got, h), np.einsum("nij,nij->n", truth, h), rtol=1e-9, atol=1e-12)


def test_point_rows_are_the_three_point_rows_bone_major(device):
    # What the weight solve reads instead of the [T, B] table: the same values, bone-major,
    # and only the first out.shape[0] bones when the table holds more.
    rng = np.random.default_rng(7)
    m = rigid(5, 6, rng)
    table = wp.array(m, dtype=wp.mat44d, device=device)
    rows = kt.point_rows(table).numpy()
    np.testing.assert_array_equal(rows, m[:, :, :3, :].transpose(1, 0, 2, 3))
    fewer = wp.zeros((4, 5, 3), dtype=wp.vec4d, device=device)
    kt.point_rows(table, out=fewer)
    np.testing.assert_array_equal(fewer.numpy(), m[:, :4, :3, :].transpose(1, 0, 2, 3))
