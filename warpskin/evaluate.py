"""How well a skinned result reproduces an animation, measured the way UsdSkel plays it.

:func:`evaluate` re-skins RESULT (any UsdSkel-skinned asset: warpskin's or
another tool's) with OpenUSD's own skinning (:func:`warpskin.io.bake_points`),
matches its time codes to the animation's and measures the error with
:func:`warpskin.metrics.reconstruction_error`: E_RMS, max error and the
per-frame curve, scaled by the animation's rest bounding-box diagonal (see
DESIGN.md), plus a per-vertex error for heat maps.

numpy and pxr only: no Warp, so it judges any tool's output without a GPU.
:func:`compare` does the same on arrays already in memory.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .animation import MeshAnimation
from .errors import InputError
from .metrics import reconstruction_error

#: Time codes closer than this (relative to max(1, |t|)) are the same frame.
TIME_TOLERANCE = 1e-6

#: Rest poses further apart than this (fraction of the diagonal) are related
#: by a fitted affine map before joints are drawn on the animation's rest mesh.
REST_TOLERANCE = 1e-4


@dataclass
class Evaluation:
    """The error of a skinned result against the animation it should reproduce.

    All errors are on the E_RMS scale: 1000 x distance / ``diagonal``.

    Attributes:
        animation: the reference animation.
        reconstruction: RESULT's skinned points at the animation's time codes,
            shape [frame_count, vertex_count, 3], float64, world space.
        diagonal: the animation's rest bounding-box diagonal.
        e_rms: E_RMS over all frames.
        max_error: the largest vertex distance over all frames.
        max_error_vertex: the vertex of ``max_error``.
        max_error_time_code: the time code of ``max_error``.
        frame_e_rms: E_RMS of each frame, shape [frame_count].
        vertex_error: each vertex's own E_RMS over the frames, shape
            [vertex_count] (``e_rms`` is the RMS of these).
        result: where RESULT came from (a path), for messages and titles.
        rig: RESULT as a Decomposition (weights, skeleton), loaded on first use.
    """

    animation: MeshAnimation
    reconstruction: np.ndarray
    diagonal: float
    e_rms: float
    max_error: float
    max_error_vertex: int
    max_error_time_code: float
    frame_e_rms: np.ndarray
    vertex_error: np.ndarray
    result: str = ""
    result_mesh: str | None = None
    _rig: object = field(default=None, repr=False)

    @property
    def time_codes(self) -> np.ndarray:
        """The time code of each frame, shape [frame_count]."""
        return self.animation.time_codes

    @property
    def vertex_count(self) -> int:
        return self.animation.vertex_count

    @property
    def frame_count(self) -> int:
        return self.animation.frame_count

    def worst_frames(self, count: int = 5) -> list[tuple[float, float]]:
        """``(time code, E_RMS)`` of the ``count`` worst frames, worst first."""
        order = np.argsort(-self.frame_e_rms, kind="stable")[: max(count, 0)]
        return [(float(self.time_codes[i]), float(self.frame_e_rms[i])) for i in order]

    @property
    def rig(self):
        """RESULT as a :class:`~warpskin.model.Decomposition` (read with
        :func:`warpskin.io.load_skinned` on first use)."""
        if self._rig is None:
            from .io import load_skinned

            self._rig = load_skinned(self.result, mesh=self.result_mesh)
        return self._rig

    def summary(self, worst: int = 5) -> dict:
        """The figures as plain JSON-ready values (keys of ``warpskin evaluate --json``)."""
        return {
            "e_rms": self.e_rms,
            "max_error": self.max_error,
            "max_error_vertex": self.max_error_vertex,
            "max_error_time_code": self.max_error_time_code,
            "worst_frames": [{"time_code": t, "e_rms": e} for t, e in self.worst_frames(worst)],
            "vertices": self.vertex_count,
            "frames": self.frame_count,
            "diagonal": self.diagonal,
            "time_codes": [float(t) for t in self.time_codes],
            "frame_e_rms": [float(e) for e in self.frame_e_rms],
            "animation": self.animation.source,
            "result": self.result,
        }

    def dominant_bones(self) -> np.ndarray:
        """Each vertex's bone of largest weight in RESULT, shape [vertex_count], int64."""
        skinning = self.rig.skinning
        slot = np.argmax(skinning.weights, axis=1)
        return skinning.indices[np.arange(skinning.vertex_count), slot].astype(np.int64)

    def joint_positions(self) -> np.ndarray:
        """RESULT's joint rest positions placed on the animation's rest mesh, shape [joint_count, 3].

        Joints live in RESULT's skeleton space; where its rest points differ
        from the animation's (a skeleton transform, other units), the affine
        map that best takes one rest pose to the other carries them over.
        """
        rig = self.rig
        joints = np.asarray(rig.skeleton.bind_transforms, dtype=np.float64)[:, :3, 3]
        source = np.asarray(rig.skinning.rest, dtype=np.float64)
        target = self.animation.rest
        if source.shape == target.shape and np.abs(source - target).max() > REST_TOLERANCE * self.diagonal:
            homogeneous = np.concatenate([source, np.ones((source.shape[0], 1))], axis=1)
            affine, *_ = np.linalg.lstsq(homogeneous, target, rcond=None)  # [4, 3]
            joints = np.concatenate([joints, np.ones((joints.shape[0], 1))], axis=1) @ affine
        return joints

    def plot(self, path: str | os.PathLike, *, size: tuple[int, int] | None = None, title: str | None = None) -> Path:
        """Write the per-frame E_RMS curve as a PNG (see :func:`warpskin.render.plot_frame_curves`)."""
        from . import render

        label = Path(self.result).name if self.result else "result"
        if title is None:
            title = f"{label}: E_RMS per frame (overall {self.e_rms:.4g}, max error {self.max_error:.3g})"
        return render.plot_frame_curves(
            path, {label: (self.time_codes, self.frame_e_rms)}, size=size or render.DEFAULT_SIZE, title=title
        )

    def render(
        self,
        path: str | os.PathLike,
        *,
        size: tuple[int, int] | None = None,
        vmax: float | None = None,
        title: str | None = None,
    ) -> Path:
        """Write the rest mesh as a per-vertex error heat map beside its dominant bones (PNG).

        Joints and bones are drawn on the second panel when RESULT's skeleton
        has a hierarchy. See :func:`warpskin.render.render_error_and_bones`.
        """
        from . import render
        from .animation import triangulate

        rig = self.rig
        anim = self.animation
        if rig.skinning.vertex_count != anim.vertex_count:
            raise InputError(
                f"RESULT's mesh has {rig.skinning.vertex_count} points, the animation's {anim.vertex_count}",
                self.result,
            )
        if title is None:
            name = Path(self.result).name if self.result else "result"
            title = f"{name}: E_RMS {self.e_rms:.4g}, max error {self.max_error:.3g}"
        return render.render_error_and_bones(
            path,
            anim.rest,
            triangulate(anim.face_counts, anim.face_indices),
            self.vertex_error,
            self.dominant_bones(),
            bone_count=rig.skinning.bone_count,
            joints=self.joint_positions(),
            parents=np.asarray(rig.skeleton.parents),
            up_axis=anim.up_axis,
            size=size or render.DEFAULT_SIZE,
            vmax=vmax,
            title=title,
        )


def compare(animation: MeshAnimation, reconstruction: np.ndarray, *, result: str = "", rig=None) -> Evaluation:
    """The error of ``reconstruction`` (one pose per frame of ``animation``).

    Args:
        animation: the reference.
        reconstruction: poses, shape [frame_count, vertex_count, 3].
        result: a name for RESULT (its path).
        rig: RESULT as a Decomposition, if already in memory (for pictures).

    Returns:
        An :class:`Evaluation`.
    """
    reference = animation.frames.astype(np.float64)
    rec = np.asarray(reconstruction, dtype=np.float64)
    if rec.shape != reference.shape:
        raise InputError(f"RESULT has poses of shape {rec.shape}, the animation {reference.shape}", result or None)
    diagonal = animation.bbox_diagonal()
    stats = reconstruction_error(reference, rec, diagonal)
    d2 = ((reference - rec) ** 2).sum(axis=2)  # [T, N]
    worst = np.unravel_index(int(np.argmax(d2)), d2.shape)
    scale = 1000.0 / diagonal
    return Evaluation(
        animation=animation,
        reconstruction=rec,
        diagonal=diagonal,
        e_rms=stats.e_rms,
        max_error=stats.max_error,
        max_error_vertex=int(worst[1]),
        max_error_time_code=float(animation.time_codes[worst[0]]),
        frame_e_rms=stats.frame_e_rms,
        vertex_error=scale * np.sqrt(d2.mean(axis=0) / 3.0),
        result=result,
        _rig=rig,
    )


def match_time_codes(wanted: np.ndarray, available: np.ndarray, where: str) -> np.ndarray:
    """Index into ``available`` of each time code in ``wanted``.

    Raises:
        InputError: some wanted time codes are missing.
    """
    wanted = np.asarray(wanted, dtype=np.float64)
    available = np.asarray(available, dtype=np.float64)
    if available.size == 0:
        raise InputError("RESULT has no animated (time-sampled) skinned points", where)
    order = np.argsort(available, kind="stable")
    sorted_codes = available[order]
    right = np.clip(np.searchsorted(sorted_codes, wanted), 0, sorted_codes.size - 1)
    left = np.clip(right - 1, 0, sorted_codes.size - 1)
    pick = np.where(np.abs(sorted_codes[left] - wanted) <= np.abs(sorted_codes[right] - wanted), left, right)
    found = np.abs(sorted_codes[pick] - wanted) <= TIME_TOLERANCE * np.maximum(1.0, np.abs(wanted))
    if not found.all():
        missing = wanted[~found]
        shown = ", ".join(f"{t:g}" for t in missing[:5]) + (", ..." if missing.size > 5 else "")
        raise InputError(
            f"RESULT lacks {missing.size} of the animation's {wanted.size} time codes ({shown}); "
            f"its skinned points run {sorted_codes[0]:g}..{sorted_codes[-1]:g} ({sorted_codes.size} time codes)",
            where,
        )
    return order[pick]


def load_reference(
    path: str | os.PathLike, *, mesh: str | None = None, rest_frame: int | None = None, fps: float = 24.0
) -> MeshAnimation:
    """The animation to compare with: :func:`warpskin.io.load_animation`, or, for a
    UsdSkel asset with no time-sampled points (:func:`warpskin.io.has_animated_mesh`
    says so), its skinned points (so two rigs can be compared).

    When the stage is neither an animation nor a skinned asset,
    :func:`~warpskin.io.load_animation`'s error says why."""
    from .io import has_animated_mesh, load_animation
    from .io.load import USD_EXTENSIONS

    if Path(path).suffix.lower() in USD_EXTENSIONS and not has_animated_mesh(path, mesh=mesh):
        anim = _skinned_reference(path, mesh, rest_frame)
        if anim is not None:
            return anim
    return load_animation(path, mesh=mesh, rest_frame=rest_frame, fps=fps)


def _skinned_reference(path, mesh: str | None, rest_frame: int | None) -> MeshAnimation | None:
    """A UsdSkel asset's skinned points as the animation; None when it is not one."""
    from .io import load_skinned

    try:
        anim = load_skinned(path, mesh=mesh).animation
    except InputError:
        return None
    if rest_frame is not None:
        if not 0 <= rest_frame < anim.frame_count:
            raise InputError(
                f"rest frame {rest_frame} is out of range: the animation has frames 0..{anim.frame_count - 1}",
                str(path),
            )
        anim.rest = anim.frames[rest_frame].astype(np.float64)
    return anim.validate()


def evaluate(
    animation: MeshAnimation | str | os.PathLike,
    result,
    *,
    mesh: str | None = None,
    result_mesh: str | None = None,
    rest_frame: int | None = None,
    fps: float = 24.0,
) -> Evaluation:
    """Measure how well RESULT, skinned by OpenUSD, reproduces an animation.

    Args:
        animation: a :class:`MeshAnimation`, or a path for :func:`load_reference`
            (a USD stage, an OBJ/PLY/OFF sequence, or a UsdSkel asset).
        result: a UsdSkel-skinned asset (path), skinned with
            ``UsdSkel.BakeSkinning``; or a :class:`~warpskin.model.Decomposition`
            in memory, skinned with its numpy LBS.
        mesh: prim path of the animation's mesh (stages with several).
        result_mesh: prim path of RESULT's skinned mesh (stages with several).
        rest_frame: frame of the animation used as rest pose (sets the diagonal;
            use the one given to ``decompose``).
        fps: frame rate of a mesh sequence.

    Returns:
        An :class:`Evaluation`: E_RMS, max error, per-frame and per-vertex errors.

    Raises:
        InputError: unreadable inputs, differing vertex counts, or RESULT
            lacking some of the animation's time codes.

    Example:
        >>> from warpskin.evaluate import evaluate
        >>> ev = evaluate("horse_gallop.usdc", "horse_rig.usdc")  # doctest: +SKIP
        >>> ev.e_rms, ev.worst_frames(3)  # doctest: +SKIP
        (1.6078, [(26.0, 2.0502), (2.0, 2.0502), (3.0, 1.8169)])
    """
    anim = animation if isinstance(animation, MeshAnimation) else load_reference(
        animation, mesh=mesh, rest_frame=rest_frame, fps=fps
    )
    from .model import Decomposition

    if isinstance(result, Decomposition):
        codes = np.asarray(result.animation.time_codes, dtype=np.float64)
        points = result.skinning.skin() if result.correctives is None else result.correctives.skin(result.skinning)
        where, rig = result.animation.source or "result", result
    else:
        from .io import bake_points

        where, rig = str(result), None
        if not Path(where).exists():
            raise InputError("file not found", where)
        codes, points = bake_points(where, mesh=result_mesh)
    if points.shape[1] != anim.vertex_count:
        raise InputError(
            f"RESULT's mesh has {points.shape[1]} points but the animation's has {anim.vertex_count}", where
        )
    pick = match_time_codes(anim.time_codes, codes, where)
    ev = compare(anim, points[pick], result=where, rig=rig)
    ev.result_mesh = result_mesh
    return ev
