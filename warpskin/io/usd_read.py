"""Reading USD: an animated UsdGeom mesh in, as a :class:`~warpskin.animation.MeshAnimation`.

:func:`load_usd` reads one UsdGeom.Mesh whose ``points`` are time-sampled;
every sample is taken to world space, the rest pose is the authored default
``points`` (else the first sample). :func:`has_animated_mesh` says, without
reading any points, whether a stage holds such a mesh; :func:`animated_meshes`
lists them. :func:`open_stage` opens a stage for every reader here, turning
each way it can fail into an :class:`~warpskin.errors.InputError`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom

from ..animation import MeshAnimation
from ..errors import InputError
from ..resources import check_host_bytes
from .usd_common import apply_gf, tf_message


def load_usd(path: str | os.PathLike, mesh: str | None = None, rest_frame: int | None = None) -> MeshAnimation:
    """Load an animated mesh from a USD stage, in world space.

    Args:
        path: a ``.usd``, ``.usda``, ``.usdc`` or ``.usdz`` file.
        mesh: prim path of the mesh to read (e.g. ``"/horse/mesh"``); needed
            only when the stage has several animated meshes.
        rest_frame: index of the frame to use as rest pose; default: the
            mesh's authored default ``points``, else the first frame.

    Returns:
        A validated :class:`MeshAnimation`: one frame per time sample of
        ``points`` (time codes kept), faces from ``faceVertexCounts`` /
        ``faceVertexIndices``, the stage's timeCodesPerSecond, upAxis and
        metersPerUnit (0.01 where unauthored).

    Raises:
        InputError: the file is missing, empty or not USD; no (or several,
            without ``mesh``) animated meshes; fewer than 2 time samples;
            changing point counts; NaN points; bad face indices.
        SolveError: the frames would not fit in the host memory available.
    """
    file = Path(path)
    stage = open_stage(file)
    try:
        geom = _select_mesh(stage, mesh, str(file))
        return _read_mesh(stage, geom, file, rest_frame).validate()
    except Tf.ErrorException as exc:
        # Crate data is read lazily: a damaged file can fail here, after Open.
        raise InputError(f"cannot read the stage: {tf_message(exc)}", str(file)) from None


def has_animated_mesh(path: str | os.PathLike, mesh: str | None = None) -> bool:
    """Whether :func:`load_usd` would find an animated mesh to read, without reading any points.

    Args:
        path: a USD stage.
        mesh: a prim path: is it a Mesh with time-sampled ``points``? Default:
            does any Mesh prim (instance proxies included) have them?

    Returns:
        True when there is such a mesh (with several and no ``mesh``,
        :func:`load_usd` still asks for one).

    Raises:
        InputError: the file is missing, empty or not readable USD; ``mesh``
            is not an absolute prim path.
    """
    file = Path(path)
    stage = open_stage(file)
    try:
        if mesh is None:
            return any(True for _ in _iter_animated_meshes(stage))
        check_prim_path(mesh, str(file))
        prim = stage.GetPrimAtPath(mesh)
        return bool(prim) and prim.IsA(UsdGeom.Mesh) and _is_animated(UsdGeom.Mesh(prim))
    except Tf.ErrorException as exc:
        raise InputError(f"cannot read the stage: {tf_message(exc)}", str(file)) from None


def animated_meshes(stage: Usd.Stage) -> list[UsdGeom.Mesh]:
    """Every Mesh prim (instance proxies included) with at least one points time sample."""
    return list(_iter_animated_meshes(stage))


def open_stage(path: str | os.PathLike) -> Usd.Stage:
    """Open a stage (every layer loaded), turning every way it can fail into an :class:`InputError`.

    A layer still cached from an earlier read is reloaded first (unless it
    holds unsaved edits), so a file replaced since is read as it is now.
    """
    file = Path(path)
    where = str(file)
    if not file.exists():
        raise InputError("file not found", where)
    if file.is_dir():
        raise InputError("a folder, not a USD file", where)
    if file.stat().st_size == 0:
        raise InputError("the file is empty", where)
    # Sdf caches open layers by path: a layer still held from an earlier read
    # would hide a file replaced since (e.g. by atomic_output), so refresh it,
    # unless it holds someone's unsaved edits (Reload is a no-op if unchanged).
    cached = Sdf.Layer.Find(str(file))
    try:
        if cached and not cached.dirty:
            cached.Reload()
        stage = Usd.Stage.Open(str(file), Usd.Stage.LoadAll)
    except Tf.ErrorException as exc:
        raise InputError(f"not a readable USD file: {tf_message(exc)}", where) from None
    if stage is None:
        raise InputError("not a readable USD file", where)
    return stage


def _select_mesh(stage: Usd.Stage, mesh: str | None, where: str) -> UsdGeom.Mesh:
    """The mesh to read: the one asked for, else the only animated one."""
    if mesh is not None:
        check_prim_path(mesh, where)
        prim = stage.GetPrimAtPath(mesh)
        if not prim:
            known = prim_listing(animated_meshes(stage), " (animated meshes: ", ")")
            raise InputError(f"no prim at {mesh}{known}", where)
        if not prim.IsA(UsdGeom.Mesh):
            kind = prim.GetTypeName() or "typeless prim"
            raise InputError(f"{mesh} is a {kind}, not a Mesh", where)
        return UsdGeom.Mesh(prim)
    animated = animated_meshes(stage)
    if not animated:
        raise InputError("no animated mesh: no Mesh prim has time-sampled points", where)
    if len(animated) > 1:
        raise InputError(
            f"{len(animated)} animated meshes{prim_listing(animated, ' (', ')')}; choose one with `mesh`",
            where,
        )
    return animated[0]


def check_prim_path(mesh: str, where: str) -> None:
    """Refuse a ``mesh`` that is not an absolute prim path (pxr would only warn on stderr)."""
    if not Sdf.Path.IsValidPathString(mesh) or not Sdf.Path(mesh).IsAbsolutePath():
        raise InputError(f"'{mesh}' is not an absolute prim path (like /root/mesh)", where)


def _iter_animated_meshes(stage: Usd.Stage):
    """The Mesh prims of :func:`animated_meshes`, one at a time."""
    for prim in stage.Traverse(Usd.TraverseInstanceProxies()):
        if prim.IsA(UsdGeom.Mesh):
            geom = UsdGeom.Mesh(prim)
            if _is_animated(geom):
                yield geom


def _is_animated(geom: UsdGeom.Mesh) -> bool:
    return geom.GetPointsAttr().GetNumTimeSamples() >= 1


def prim_listing(meshes: Sequence[UsdGeom.Mesh], before: str, after: str, limit: int = 6) -> str:
    """Prim paths for a message, e.g. " (/a/mesh, /b/mesh)"; empty when there are none."""
    if not meshes:
        return ""
    names = [str(m.GetPath()) for m in meshes[:limit]]
    more = f", ... {len(meshes) - limit} more" if len(meshes) > limit else ""
    return f"{before}{', '.join(names)}{more}{after}"


def _read_mesh(stage: Usd.Stage, geom: UsdGeom.Mesh, file: Path, rest_frame: int | None) -> MeshAnimation:
    """Read frames, topology and rest pose of one mesh (checks left to ``validate``)."""
    prim = geom.GetPrim()
    where = f"{file}:{prim.GetPath()}"
    points = geom.GetPointsAttr()
    times = np.asarray(points.GetTimeSamples(), dtype=np.float64)
    if times.size < 2:
        raise InputError(
            f"points have {times.size} time sample{'s' if times.size != 1 else ''}; an animation needs at least 2",
            where,
        )
    frames = _world_frames(prim, points, times, where)
    counts, indices = mesh_topology(geom, times, where)
    rest = _rest_pose(prim, points, frames, rest_frame, where)
    return MeshAnimation(
        rest=rest,
        frames=frames,
        face_counts=counts,
        face_indices=indices,
        time_codes=times,
        time_codes_per_second=float(stage.GetTimeCodesPerSecond()),
        up_axis=str(UsdGeom.GetStageUpAxis(stage)),
        # The fallback is 0.01 (centimetres) where unauthored, as warpskin wants.
        meters_per_unit=float(UsdGeom.GetStageMetersPerUnit(stage)),
        name=_animation_name(stage, prim),
        source=str(file),
        mesh_path=str(prim.GetPath()),
    )


def _world_frames(prim: Usd.Prim, points: Usd.Attribute, times: np.ndarray, where: str) -> np.ndarray:
    """Points at every time code in world space, shape [frame_count, vertex_count, 3], float32."""
    cache = UsdGeom.XformCache()
    frames: np.ndarray | None = None
    for f, time in enumerate(times):
        code = Usd.TimeCode(float(time))
        value = points.Get(code)
        if value is None:
            raise InputError(f"no points at time code {time:g} (blocked value)", where)
        local = points_array(value, f"the points at time code {time:g}", where)
        if frames is None:
            what = f"reading {times.size} frames of {local.shape[0]} points"
            check_host_bytes(12 * times.size * local.shape[0], what, where)
            frames = np.empty((times.size, local.shape[0], 3), dtype=np.float32)
        elif local.shape[0] != frames.shape[1]:
            raise InputError(
                f"the point count changes at time code {time:g}: {local.shape[0]} points, "
                f"{frames.shape[1]} at time code {times[0]:g}",
                where,
            )
        cache.SetTime(code)
        frames[f] = apply_gf(cache.GetLocalToWorldTransform(prim), local)
    assert frames is not None
    return frames


def points_array(value, what: str, where: str) -> np.ndarray:
    """A Vt array of 3D points as float32 [N, 3]; :class:`InputError` for any other value.

    A damaged file can hold a value of another type (a list op, flat floats):
    never reshape those into points.
    """
    try:
        array = np.asarray(value, dtype=np.float32)
    except (TypeError, ValueError):
        array = None
    if array is None or array.ndim != 2 or array.shape[1] != 3:
        raise InputError(f"{what} are not an array of 3D points (found {type(value).__name__})", where)
    return array


def _index_array(value, name: str, where: str) -> np.ndarray:
    """A Vt int array as int32 [M]; :class:`InputError` for a value of another type."""
    try:
        array = np.asarray(value, dtype=np.int32)
    except (TypeError, ValueError, OverflowError):
        array = None
    if array is None or array.ndim > 1:
        raise InputError(f"{name} is not an array of integers (found {type(value).__name__})", where)
    return array.reshape(-1)


def mesh_topology(geom: UsdGeom.Mesh, times: np.ndarray, where: str) -> tuple[np.ndarray, np.ndarray]:
    """Face vertex counts and indices; refused if they are time-sampled and change."""
    arrays = []
    for attr in (geom.GetFaceVertexCountsAttr(), geom.GetFaceVertexIndicesAttr()):
        first = attr.Get(Usd.TimeCode(float(times[0])))
        values = _index_array(first if first is not None else [], attr.GetName(), where)
        # Varying topology is rare but real (fluid sims); frames would not line up.
        for time in attr.GetTimeSamples():
            other = attr.Get(Usd.TimeCode(time))
            if other is None or not np.array_equal(_index_array(other, attr.GetName(), where), values):
                raise InputError(f"the mesh topology ({attr.GetName()}) changes at time code {time:g}", where)
        arrays.append(values)
    return arrays[0], arrays[1]


def _rest_pose(
    prim: Usd.Prim, points: Usd.Attribute, frames: np.ndarray, rest_frame: int | None, where: str
) -> np.ndarray:
    """The rest pose, shape [vertex_count, 3], float64, in world space."""
    count = frames.shape[0]
    if rest_frame is not None:
        index = int(rest_frame)
        if not 0 <= index < count:
            raise InputError(f"rest frame {index} is out of range: the animation has frames 0..{count - 1}", where)
        return frames[index].astype(np.float64)
    # Get(Default) alone cannot tell an authored default from "nothing": ask
    # where the value resolves from, so time samples never pose as a rest pose.
    source = points.GetResolveInfo(Usd.TimeCode.Default()).GetSource()
    if source != Usd.ResolveInfoSourceDefault:
        return frames[0].astype(np.float64)
    value = points.Get(Usd.TimeCode.Default())
    if value is None:
        return frames[0].astype(np.float64)
    local = points_array(value, "the default points", where)
    if local.shape[0] != frames.shape[1]:
        raise InputError(
            f"the default points (the rest pose) have {local.shape[0]} points but the time samples have "
            f"{frames.shape[1]}; choose a rest frame instead",
            where,
        )
    return apply_gf(rest_local_to_world(prim, float(frames_time0(points))), local)


def frames_time0(points: Usd.Attribute) -> float:
    """The first time sample of an attribute (0 when it has none)."""
    times = points.GetTimeSamples()
    return float(times[0]) if times else 0.0


def rest_local_to_world(prim: Usd.Prim, first_time: float) -> Gf.Matrix4d:
    """The local-to-world transform (row convention) that goes with the rest pose: the first frame's.

    Not the default-time transform: DCC exports often author transform ops
    only as time samples (the default-time transform is then the identity),
    or defaults that differ from the samples; the frames are in the space of
    the per-time transforms, and the rest pose must be in the same space, or
    a scale of an ancestor could not be absorbed by rigid bones.
    ``!resetXformStack!`` is honoured (UsdGeom.XformCache).
    """
    return UsdGeom.XformCache(Usd.TimeCode(first_time)).GetLocalToWorldTransform(prim)


def _animation_name(stage: Usd.Stage, prim: Usd.Prim) -> str:
    """A short identifier: the mesh's parent, else the default prim, else the mesh."""
    parent = prim.GetParent()
    if parent and not parent.IsPseudoRoot():
        return parent.GetName()
    default = stage.GetDefaultPrim()
    return default.GetName() if default else prim.GetName()
