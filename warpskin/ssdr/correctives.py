"""Corrective blend shapes on top of a skinning fit (EigenSkin style, Kry et al. 2002).

After the LBS fit, frame t's residual at vertex i is pulled back to rest space
through the vertex's blended linear part, ``e_ti = A_ti^-1 (v'_ti - LBS_ti)``
with ``A_ti = sum_j w_ij R_tj`` (a Warp kernel over frames x vertices,
:mod:`.kernels_correctives`), and a rank-R basis ``e ≈ C D`` is fitted by PCA
(the best rank-R approximation of the T x 3N matrix of pulled-back residuals).
UsdSkel applies BlendShape offsets in rest space before skinning, so the
offsets D and per-frame weights C play exactly as fitted:
``v̂_ti = sum_j w_ij M_tj [v_i + sum_s c_ts d_si; 1]``.

* :func:`fit_correctives` - the shapes for a :class:`~warpskin.model.Decomposition`
  (every take's frames together), its report extended.
* :func:`fit_pose_space` - the shape weights as a linear function of the bones'
  rotations (ridge regression), fitted on some frames and judged on held-out
  ones, so that shapes carry over to new motion.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import warp as wp

from ..device import init_warp
from ..errors import InputError
from ..metrics import stats_from_sums
from ..model import Correctives, Decomposition, Skinning
from . import kernels_correctives as kc

#: Offsets smaller than this fraction of the rest bounding-box diagonal (at the
#: shape's largest weight, 1) are exact zeros, so local shapes are written sparse.
SPARSITY = 1e-5


def fit_correctives(
    result: Decomposition, rank: int, *, device: str = "cpu", sparsity: float = SPARSITY
) -> Decomposition:
    """Add ``rank`` corrective blend shapes to a skinning fit.

    Args:
        result: a decomposition (free bones, a skeleton, scaled bones: any skinning
            whose transforms have an invertible blended linear part).
        rank: R, the number of shapes (1 <= R <= frames).
        device: Warp device for the pull-back and the error kernels.
        sparsity: offsets below this fraction of the rest diagonal become exact
            zeros (a shape that moves few vertices is written with ``pointIndices``).

    Returns:
        The decomposition with ``correctives`` set and its report's ``e_rms``,
        ``max_error`` and ``frame_e_rms`` those of the corrected model;
        ``e_rms_lbs`` / ``max_error_lbs`` keep the skinning's own,
        ``correctives`` and ``corrective_floats`` the size of the correction.

    Raises:
        InputError: ``correctives`` out of range.
    """
    anim, skinning = result.animation, result.skinning
    rank = int(rank)
    if not 1 <= rank <= anim.frame_count:
        raise InputError(f"`correctives` must be in [1, {anim.frame_count}] (the frame count), got {rank}")
    diagonal = anim.bbox_diagonal()
    with _Uploaded(skinning, anim.frames, device) as up:
        residual, pulled = up.pull_back()
        weights, offsets = principal_shapes(pulled, rank)
        offsets[np.linalg.norm(offsets, axis=2) < sparsity * diagonal] = 0.0
        shapes = Correctives(offsets, weights, [f"corrective_{s:02d}" for s in range(rank)])
        squared = up.corrected(shapes.deltas())
    plain = stats_from_sums((residual**2).sum(axis=(1, 2)), float(np.sqrt((residual**2).sum(axis=2).max())),
                            anim.vertex_count, diagonal)  # fmt: skip
    fixed = stats_from_sums(squared.sum(axis=1), float(np.sqrt(squared.max())), anim.vertex_count, diagonal)
    report = result.report
    if report is not None:
        report = replace(
            report, e_rms=fixed.e_rms, max_error=fixed.max_error, frame_e_rms=[float(x) for x in fixed.frame_e_rms],
            correctives=rank, corrective_floats=shapes.floats(), e_rms_lbs=plain.e_rms, max_error_lbs=plain.max_error,
        )  # fmt: skip
    return replace(result, correctives=shapes, report=report)


def principal_shapes(pulled: np.ndarray, rank: int) -> tuple[np.ndarray, np.ndarray]:
    """The best rank-R approximation ``pulled ≈ C D`` of [T, N, 3] rest-space offsets.

    Through the T x T Gram matrix (numpy: T is at most a few thousand frames
    here, 3N the long side), uncentred: a constant offset is a shape too.
    Each shape is scaled so that its largest weight over the frames is 1.

    Returns:
        (weights C [T, R], offsets D [R, N, 3]).
    """
    t_count, n = pulled.shape[:2]
    x = pulled.reshape(t_count, 3 * n)
    values, vectors = np.linalg.eigh(x @ x.T)
    order = np.argsort(values)[::-1][:rank]
    u = vectors[:, order]  # [T, R], orthonormal
    d = u.T @ x  # [R, 3N]: x ≈ u d
    # Deterministic sign (largest weight positive) and scale (largest |weight| 1).
    sign = np.sign(u[np.abs(u).argmax(axis=0), np.arange(u.shape[1])])
    sign[sign == 0] = 1.0
    u, d = u * sign, d * sign[:, None]
    peak = np.abs(u).max(axis=0)
    peak[peak == 0] = 1.0
    return u / peak, (d * peak[:, None]).reshape(-1, n, 3)


@dataclass
class PoseSpaceFit:
    """Shape weights as a linear function of the bones' rotations (pose-space deformation).

    ``weights(t) = [features(t), 1] @ coefficients``, with the features of
    :func:`pose_features`; the shapes are fitted on ``train_frames`` only.

    Attributes:
        correctives: the shapes (``weights``: the fitted ones on training frames,
            the predicted ones elsewhere).
        coefficients: [F + 1, R] (the last row: the constant).
        reference: the bone rotations are taken relative to (-1: world rotations).
        ridge: the ridge weight (on standardised features).
        mean, std: the features' standardisation, [F].
        train_frames, test_frames: frame indices.
        e_rms_test_lbs, e_rms_test_predicted, e_rms_test_fitted: E_RMS on the
            held-out frames with no correction, with the predicted weights, and
            with weights fitted to those frames (the best the shapes can do).
        e_rms_train_predicted: E_RMS on the training frames with predicted weights.
    """

    correctives: Correctives
    coefficients: np.ndarray
    reference: int
    ridge: float
    mean: np.ndarray
    std: np.ndarray
    train_frames: np.ndarray
    test_frames: np.ndarray
    e_rms_test_lbs: float
    e_rms_test_predicted: float
    e_rms_test_fitted: float
    e_rms_train_predicted: float

    def predict(self, transforms: np.ndarray) -> np.ndarray:
        """Shape weights [T, R] for bone skinning transforms [T, B, 4, 4] (new motion)."""
        f = (pose_features(transforms, self.reference) - self.mean) / self.std
        return np.concatenate([f, np.ones((f.shape[0], 1))], axis=1) @ self.coefficients

    def summary(self) -> dict:
        """The figures as a plain dict."""
        return {"rank": self.correctives.rank, "ridge": self.ridge, "train_frames": int(self.train_frames.size),
                "test_frames": int(self.test_frames.size), "e_rms_test_lbs": self.e_rms_test_lbs,
                "e_rms_test_predicted": self.e_rms_test_predicted, "e_rms_test_fitted": self.e_rms_test_fitted,
                "e_rms_train_predicted": self.e_rms_train_predicted}  # fmt: skip


def pose_features(transforms: np.ndarray, reference: int = -1) -> np.ndarray:
    """Per frame, every bone's rotation minus the identity, flattened: [T, 9 B].

    Rotations are the polar (closest rotation) part of each bone's linear
    part, taken relative to bone ``reference`` (``R_ref^T R_j``; -1: world),
    so that moving the whole character changes nothing.
    """
    linear = transforms[..., :3, :3]
    u, _, vt = np.linalg.svd(linear)
    rot = u @ vt
    if reference >= 0:
        rot = np.swapaxes(rot[:, reference : reference + 1], -1, -2) @ rot
    return (rot - np.eye(3)).reshape(transforms.shape[0], -1)


def fit_pose_space(
    result: Decomposition, rank: int, *, ridge: float = 1.0, holdout: float = 0.25, test_frames=None,
    reference: int | None = None, device: str = "cpu", sparsity: float = SPARSITY,
) -> PoseSpaceFit:  # fmt: skip
    """Corrective shapes whose weights follow the bones' rotations, judged on held-out frames.

    The shapes (PCA of the pulled-back residuals, as :func:`fit_correctives`)
    and a ridge regression from :func:`pose_features` to their weights are
    fitted on the training frames only; the held-out frames are then
    reconstructed with the predicted weights.

    Args:
        result: a decomposition.
        rank: R, the number of shapes.
        ridge: ridge weight on the standardised features (larger: smoother, more general).
        holdout: fraction of the frames held out, the last ones (a contiguous
            stretch of motion, not interleaved frames that neighbours predict).
        test_frames: the held-out frame indices instead (overrides ``holdout``).
        reference: the bone rotations are taken relative to; default: the bone
            with the most weight (-1: world rotations).
        device: Warp device.
        sparsity: as in :func:`fit_correctives`.

    Returns:
        A :class:`PoseSpaceFit`.
    """
    anim, skinning = result.animation, result.skinning
    t_count = anim.frame_count
    if test_frames is None:
        held = int(round(float(holdout) * t_count))
        if not 1 <= held < t_count:
            raise InputError(f"`holdout` leaves no training or no test frames ({held} of {t_count} held out)")
        test = np.arange(t_count - held, t_count)
    else:
        test = np.unique(np.asarray(test_frames, dtype=np.int64))
        if test.size == 0 or test.min() < 0 or test.max() >= t_count or test.size == t_count:
            raise InputError(f"`test_frames` must be some, not all, of the frames 0..{t_count - 1}")
    train = np.setdiff1d(np.arange(t_count), test)
    if not 1 <= int(rank) <= train.size:
        raise InputError(f"`rank` must be in [1, {train.size}] (the training frames), got {rank}")
    if reference is None:
        mass = np.bincount(skinning.indices.reshape(-1), weights=skinning.weights.reshape(-1),
                           minlength=skinning.bone_count)  # fmt: skip
        reference = int(np.argmax(mass))
    diagonal = anim.bbox_diagonal()
    with _Uploaded(skinning, anim.frames, device) as up:
        residual, pulled = up.pull_back()
        fitted_train, offsets = principal_shapes(pulled[train], int(rank))
        offsets[np.linalg.norm(offsets, axis=2) < sparsity * diagonal] = 0.0
        # The best weights for every frame given the shapes (rest-space least squares).
        d = offsets.reshape(offsets.shape[0], -1)
        best = np.linalg.lstsq(d.T, pulled.reshape(t_count, -1).T, rcond=None)[0].T  # [T, R]
        features = pose_features(skinning.transforms, reference)
        mean, std = features[train].mean(axis=0), features[train].std(axis=0)
        std[std < 1e-9] = 1.0
        z = np.concatenate([(features - mean) / std, np.ones((t_count, 1))], axis=1)
        zt = z[train]
        penalty = float(ridge) * np.eye(z.shape[1])
        penalty[-1, -1] = 0.0  # the constant is not shrunk
        coefficients = np.linalg.solve(zt.T @ zt + penalty, zt.T @ best[train])
        predicted = z @ coefficients
        weights = predicted.copy()
        weights[train] = fitted_train
        shapes = Correctives(offsets, weights, [f"corrective_{s:02d}" for s in range(offsets.shape[0])])
        sq_predicted = up.corrected(np.einsum("ts,snc->tnc", predicted, offsets)).sum(axis=1)
        sq_fitted = up.corrected(np.einsum("ts,snc->tnc", best, offsets)).sum(axis=1)
    sq_lbs = (residual**2).sum(axis=(1, 2))

    def e_rms(sq, frames):
        return stats_from_sums(sq[frames], 0.0, anim.vertex_count, diagonal).e_rms

    return PoseSpaceFit(
        correctives=shapes, coefficients=coefficients, reference=reference, ridge=float(ridge), mean=mean, std=std,
        train_frames=train, test_frames=test, e_rms_test_lbs=e_rms(sq_lbs, test),
        e_rms_test_predicted=e_rms(sq_predicted, test), e_rms_test_fitted=e_rms(sq_fitted, test),
        e_rms_train_predicted=e_rms(sq_predicted, train),
    )  # fmt: skip


class _Uploaded:
    """A skinning and its reference frames on a Warp device, for the correctives' kernels."""

    def __init__(self, skinning: Skinning, frames: np.ndarray, device: str):
        self.skinning, self.frames_np = skinning, frames
        self.device = init_warp(device)

    def __enter__(self) -> "_Uploaded":
        d, sk = self.device, self.skinning
        self.scope = wp.ScopedDevice(d)
        self.scope.__enter__()
        self.rest = wp.array(np.ascontiguousarray(sk.rest, dtype=np.float64), dtype=wp.vec3d, device=d)
        self.frames = wp.array(np.ascontiguousarray(self.frames_np, dtype=np.float32), dtype=wp.vec3, device=d)
        self.indices = wp.array(np.ascontiguousarray(sk.indices.clip(0, sk.bone_count - 1), dtype=np.int32),
                                dtype=wp.int32, device=d)  # fmt: skip
        self.weights = wp.array(np.ascontiguousarray(sk.weights, dtype=np.float64), dtype=wp.float64, device=d)
        self.transforms = wp.array(np.ascontiguousarray(sk.transforms, dtype=np.float64), dtype=wp.mat44d, device=d)
        return self

    def __exit__(self, *exc) -> None:
        self.scope.__exit__(*exc)

    def pull_back(self) -> tuple[np.ndarray, np.ndarray]:
        """(residuals, rest-space pull-backs), both [T, N, 3] float64."""
        residual, pulled = kc.pull_back(self.frames, self.rest, self.indices, self.weights, self.transforms)
        return residual.numpy(), pulled.numpy()

    def corrected(self, deltas: np.ndarray) -> np.ndarray:
        """Squared vertex errors [T, N] of the skinning with rest offsets ``deltas`` [T, N, 3]."""
        deltas = wp.array(np.ascontiguousarray(deltas, dtype=np.float64), dtype=wp.vec3d, device=self.device)
        return kc.corrected_errors(self.frames, self.rest, self.indices, self.weights, self.transforms,
                                   deltas).numpy()  # fmt: skip
