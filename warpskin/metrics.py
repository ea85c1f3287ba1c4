"""Fit quality, exactly as the SSDR paper measures it.

``E_RMS = 1000 * sqrt(sum_t sum_i |v'_ti - v^_ti|^2 / (3 N T)) / diag`` with
``diag`` the rest pose's bounding-box diagonal; ``max_error`` is the largest
vertex distance on the same scale; ``frame_e_rms`` is E_RMS per frame.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np


@dataclass
class ErrorStats:
    """Reconstruction error of an animation.

    Attributes:
        e_rms: E_RMS over all frames (1000 x RMS / diagonal).
        max_error: largest vertex distance, 1000 x distance / diagonal.
        frame_e_rms: E_RMS of each frame, shape [frame_count].
    """

    e_rms: float
    max_error: float
    frame_e_rms: np.ndarray

    def worst_frames(self, count: int = 5) -> list[int]:
        """Indices of the frames with the largest E_RMS, worst first."""
        return [int(i) for i in np.argsort(-self.frame_e_rms, kind="stable")[:count]]


def stats_from_sums(frame_squared: np.ndarray, max_distance: float, vertex_count: int, diagonal: float) -> ErrorStats:
    """Build :class:`ErrorStats` from per-frame sums of squared distances.

    Args:
        frame_squared: sum over vertices of |v' - v^|^2 per frame, shape [frame_count].
        max_distance: largest vertex distance over all frames.
        vertex_count: N.
        diagonal: rest bounding-box diagonal.
    """
    frame_squared = np.asarray(frame_squared, dtype=np.float64)
    scale = 1000.0 / diagonal
    total = e_rms_from_sum(frame_squared.sum(), vertex_count, frame_squared.shape[0], diagonal)
    frame_e = scale * np.sqrt(frame_squared / (3.0 * vertex_count))
    return ErrorStats(total, float(scale * max_distance), frame_e)


def e_rms_from_sum(squared: float, vertex_count: int, frame_count: int, diagonal: float = 1.0) -> float:
    """E_RMS from the total squared distance over all frames and vertices.

    Solvers keep their data in units where the rest diagonal is 1 (the default)
    and call this on the one scalar they sum on the device each round.
    """
    return 1000.0 / diagonal * float(np.sqrt(max(float(squared), 0.0) / (3.0 * vertex_count * frame_count)))


def reconstruction_error(reference: np.ndarray, reconstruction: np.ndarray, diagonal: float) -> ErrorStats:
    """Error of a reconstruction against the reference poses.

    Args:
        reference: example poses, shape [frame_count, vertex_count, 3].
        reconstruction: the model's poses, same shape.
        diagonal: rest pose bounding-box diagonal.
    """
    ref = np.asarray(reference, dtype=np.float64)
    rec = np.asarray(reconstruction, dtype=np.float64)
    if ref.shape != rec.shape:
        raise ValueError(f"shapes differ: {ref.shape} vs {rec.shape}")
    d2 = ((ref - rec) ** 2).sum(axis=2)
    return stats_from_sums(d2.sum(axis=1), float(np.sqrt(d2.max())), ref.shape[1], diagonal)


def e_rms(reference: np.ndarray, reconstruction: np.ndarray, diagonal: float) -> float:
    """E_RMS of a reconstruction (see module docstring)."""
    return reconstruction_error(reference, reconstruction, diagonal).e_rms


def world_pass_needed(result, measured: bool = False) -> bool:
    """Whether :func:`world_report` measures the skinning again (else it keeps the report's figures)."""
    anim = result.animation
    identity = all(m is None or bool((m == np.eye(4)).all()) for m in (anim.to_world, anim.rest_to_world))
    return not (measured and getattr(result, "correctives", None) is None and identity)


def world_report(result, measured: bool = False, errors: tuple | None = None):
    """``result.report`` with its error figures measured in world space (what a viewer of OUT shows).

    A production animation is solved in its SkelRoot's space; the transforms
    above it (``animation.to_world``, possibly scaling) apply after skinning,
    so the error is taken to world space frame by frame, on the world rest
    pose's diagonal, and the meshes are listed (``meshes``, ``rigid_meshes``).
    Corrective shapes (``result.correctives``) are applied as UsdSkel applies
    them: to the rest points, before skinning.

    ``measured``: ``result.report`` already measures ``result.skinning`` against
    the animation's frames (as the solvers' own reports do); where nothing
    but the identity sits above the SkelRoot and there are no corrective shapes,
    world space is that space, and those figures are kept (the pass over the
    frames took 0.1 s on horse_gallop, 0.3 s on samba).

    ``errors``: (squared error per frame [T], largest vertex error) of that world-space
    pass, measured by the caller (the jobs': :func:`warpskin.kernels.playback.world_errors`);
    without them the pass runs here, in numpy, a frame at a time.
    """
    anim, skinning = result.animation, result.skinning
    shapes = getattr(result, "correctives", None)
    meshes = dict(meshes=[p.path for p in anim.parts], rigid_meshes=[p.path for p in anim.rigid_parts])
    if not world_pass_needed(result, measured):
        return replace(result.report, **meshes)
    if errors is not None:
        squared, worst = np.asarray(errors[0], np.float64), float(errors[1])
    else:
        squared, worst = _world_sums(anim, skinning, shapes)
    rest = anim.world_rest()
    stats = stats_from_sums(squared, worst, anim.vertex_count, float(np.linalg.norm(rest.max(0) - rest.min(0))))
    return replace(result.report, e_rms=stats.e_rms, max_error=stats.max_error,
                   frame_e_rms=[float(x) for x in stats.frame_e_rms], **meshes)  # fmt: skip


def _world_sums(anim, skinning, shapes) -> tuple[np.ndarray, float]:
    # The numpy form of playback.world_errors, for callers without a device (the reference).
    rest_h = np.concatenate([skinning.rest, np.ones((skinning.vertex_count, 1))], axis=1)
    squared = np.zeros(anim.frame_count)
    worst = 0.0
    deltas = shapes.deltas() if shapes is not None else None  # corrective offsets, applied before skinning
    for f in range(anim.frame_count):
        blended = np.einsum("nk,nkij->nij", skinning.weights, skinning.transforms[f][skinning.indices, :3, :])
        points = rest_h if deltas is None else np.concatenate([skinning.rest + deltas[f], rest_h[:, 3:]], axis=1)
        error = np.einsum("nij,nj->ni", blended, points) - anim.frames[f]
        if anim.to_world is not None:
            error = error @ anim.to_world[f][:3, :3].T
        d2 = (error**2).sum(axis=1)
        squared[f] = d2.sum()
        worst = max(worst, float(np.sqrt(d2.max())))
    return squared, worst
