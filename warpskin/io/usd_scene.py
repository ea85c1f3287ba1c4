"""Reading a production stage: every animated mesh of it, in the space its skeleton will have.

:func:`load_scene` reads the meshes to skin (by default every animated mesh
of the stage: time-sampled ``points``, or static points under a transform
that moves) into one :class:`~warpskin.animation.MeshAnimation` for the
solver, the meshes concatenated (:class:`~warpskin.animation.MeshPart` keeps
each one's vertex and face ranges).

Spaces. The SkelRoot will be the meshes' deepest common ancestor prim A
(:func:`skel_root_path`) and the Skeleton its child, so UsdSkel plays the
skinned points in A's space and then applies A's own (possibly animated,
non-uniformly scaled) local-to-world transform ``R(t)``. The points are
therefore read in A's space: frame t of a mesh is
``C(t) @ points(t)`` with ``C(t) = inverse(R(t)) @ L(t)`` (``L`` the mesh's
local-to-world, ``!resetXformStack!`` honoured), so transforms between A and
the mesh are absorbed by the bones, and ones above A are kept as they are
(``MeshAnimation.to_world`` holds ``R(t)``). The rest pose is the mesh's
default ``points`` (else its first sample, or ``rest_frame``) through
``C`` at rest, where each prim's transform is read at the default time only
if its time-sampled ops have default values too (else at the first frame:
see :func:`~warpskin.io.usd_read.rest_local_to_world`). ``C`` at rest is the
mesh's geomBindTransform.

A mesh with static points whose ``C(t)`` moves is a
:class:`~warpskin.animation.RigidPart`: not solved, played by one joint.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom

from ..animation import MeshAnimation, MeshPart, RigidPart
from ..errors import InputError
from ..resources import check_host_bytes
from .usd_common import tf_message
from .usd_read import check_prim_path, mesh_topology, open_stage, points_array, prim_listing, rest_local_to_world


def load_scene(
    path: str | os.PathLike, meshes: Sequence[str] | str | None = None, rest_frame: int | None = None
) -> MeshAnimation:
    """Load the animated meshes of a USD stage for one shared skeleton.

    Args:
        path: a USD stage.
        meshes: prim paths of the meshes to skin (one or several); default:
            every animated mesh (time-sampled points, or a moving transform).
        rest_frame: index of the frame whose points are the rest pose.

    Returns:
        A validated :class:`MeshAnimation` in the SkelRoot's space
        (``space_path``) with ``parts``, ``rigid_parts``, ``to_world`` and
        ``rest_to_world`` set; ``mesh_path`` is the first part's.

    Raises:
        InputError: no animated mesh; a mesh asked for is missing, not a
            Mesh, or not animated; an instanced mesh (it cannot be skinned);
            meshes with no common ancestor prim; changing point counts or
            topology; fewer than 2 time codes; NaN points.
    """
    file = Path(path)
    stage = open_stage(file)
    where = str(file)
    try:
        selected = _select(stage, meshes, where)
        paths = [m.GetPath() for m in selected]
        if len(paths) == 1 and paths[0].GetParentPath() == Sdf.Path.absoluteRootPath:
            # A lone mesh at the root has no prim above it to become the SkelRoot: read it as before.
            from .usd_read import load_usd

            return load_usd(file, mesh=str(paths[0]), rest_frame=rest_frame)
        root = stage.GetPrimAtPath(skel_root_path(paths, where))
        return _read(stage, selected, root, file, rest_frame).validate()
    except Tf.ErrorException as exc:
        raise InputError(f"cannot read the stage: {tf_message(exc)}", where) from None


def skel_root_path(paths: Sequence[Sdf.Path], where: str) -> Sdf.Path:
    """The deepest prim above every mesh of ``paths`` (where the SkelRoot goes).

    Raises:
        InputError: the meshes share no ancestor prim (only the stage's root).
    """
    common = paths[0].GetParentPath()
    for p in paths[1:]:
        common = common.GetCommonPrefix(p.GetParentPath())
    if common == Sdf.Path.absoluteRootPath:
        names = ", ".join(str(p) for p in paths[:6])
        raise InputError(
            f"the meshes to skin ({names}) have no ancestor prim to hold the SkelRoot; "
            "put them under one prim or choose others with `mesh`",
            where,
        )
    return common


def is_deforming(geom: UsdGeom.Mesh) -> bool:
    """Whether the mesh's points are time-sampled."""
    return geom.GetPointsAttr().GetNumTimeSamples() >= 1


def transform_moves(prim: Usd.Prim, stop: Usd.Prim | None = None) -> bool:
    """Whether a transform between ``prim`` (included) and ``stop`` (excluded) may change over time."""
    current = prim
    while current and not current.IsPseudoRoot() and current != stop:
        if current.IsA(UsdGeom.Xformable):
            xformable = UsdGeom.Xformable(current)
            if xformable.TransformMightBeTimeVarying():
                return True
            if xformable.GetResetXformStack():
                return False
        current = current.GetParent()
    return False


def _select(stage: Usd.Stage, meshes: Sequence[str] | str | None, where: str) -> list[UsdGeom.Mesh]:
    """The meshes to skin: those asked for (checked), else every animated one."""
    if isinstance(meshes, str):
        meshes = [meshes]
    if meshes:
        chosen = []
        for text in meshes:
            check_prim_path(text, where)
            prim = stage.GetPrimAtPath(text)
            if not prim:
                raise InputError(f"no prim at {text}{_known(stage)}", where)
            if not prim.IsA(UsdGeom.Mesh):
                raise InputError(f"{text} is a {prim.GetTypeName() or 'typeless prim'}, not a Mesh", where)
            geom = UsdGeom.Mesh(prim)
            if not (is_deforming(geom) or transform_moves(prim)):
                raise InputError(f"{text} is not animated: its points have no time samples and it does not move", where)
            chosen.append(geom)
        if len({m.GetPath() for m in chosen}) != len(chosen):
            raise InputError("a mesh is named twice in `mesh`", where)
    else:
        chosen = _animated(stage)
        if not chosen:
            raise InputError("no animated mesh: no Mesh prim has time-sampled points or a moving transform", where)
    instanced = [m for m in chosen if m.GetPrim().IsInstanceProxy() or m.GetPrim().IsInstance()]
    if instanced:
        prim = instanced[0].GetPrim()
        holder = prim
        while holder and not holder.IsInstance():
            holder = holder.GetParent()
        raise InputError(
            f"{prim.GetPath()} is an instanced mesh (inside the instanceable prim {holder.GetPath()}) and cannot be "
            "skinned: make that prim not instanceable, or choose other meshes with `mesh`",
            where,
        )
    return chosen


def _animated(stage: Usd.Stage) -> list[UsdGeom.Mesh]:
    found = []
    for prim in stage.Traverse(Usd.TraverseInstanceProxies()):
        if prim.IsA(UsdGeom.Mesh):
            geom = UsdGeom.Mesh(prim)
            if is_deforming(geom) or transform_moves(prim):
                found.append(geom)
    return found


def _known(stage: Usd.Stage) -> str:
    return prim_listing(_animated(stage), " (animated meshes: ", ")")


def _chain_times(prim: Usd.Prim, stop: Usd.Prim) -> set[float]:
    """Time samples of every transform op between ``prim`` and ``stop``."""
    times: set[float] = set()
    current = prim
    while current and not current.IsPseudoRoot() and current != stop:
        if current.IsA(UsdGeom.Xformable):
            xformable = UsdGeom.Xformable(current)
            times.update(xformable.GetTimeSamples())
            if xformable.GetResetXformStack():
                break
        current = current.GetParent()
    return times


def _gf(matrix: Gf.Matrix4d) -> np.ndarray:
    """A row-convention Gf matrix as a column-convention numpy matrix."""
    return np.array(matrix, dtype=np.float64).T


@np.errstate(invalid="ignore", over="ignore")  # NaN/inf points are refused by validate()
def _read(
    stage: Usd.Stage, selected: list[UsdGeom.Mesh], root: Usd.Prim, file: Path, rest_frame: int | None
) -> MeshAnimation:
    where = str(file)
    deforming = [m for m in selected if is_deforming(m)]
    times_set: set[float] = set()
    for geom in selected:
        if is_deforming(geom):
            times_set.update(geom.GetPointsAttr().GetTimeSamples())
        times_set.update(_chain_times(geom.GetPrim(), root))
    times = np.array(sorted(times_set), dtype=np.float64)
    if times.size < 2:
        raise InputError(
            f"the meshes have {times.size} time sample{'s' if times.size != 1 else ''}; an animation needs at least 2",
            where,
        )
    if rest_frame is not None and not 0 <= int(rest_frame) < times.size:
        raise InputError(f"rest frame {rest_frame} is out of range: the animation has frames 0..{times.size - 1}", where)
    first = float(times[0])
    cache = UsdGeom.XformCache()
    to_world = np.empty((times.size, 4, 4))
    for f, t in enumerate(times):
        cache.SetTime(Usd.TimeCode(float(t)))
        to_world[f] = _gf(cache.GetLocalToWorldTransform(root))
    rest_to_world = _gf(rest_local_to_world(root, first))
    if rest_frame is not None:
        rest_to_world = to_world[int(rest_frame)]

    total = sum(_point_count(m, first, where) for m in deforming)
    check_host_bytes(12 * times.size * total, f"reading {times.size} frames of {total} points", where)
    frames = np.empty((times.size, total, 3), dtype=np.float32)
    rests, counts, indices, parts, rigid = [], [], [], [], []
    start = face_start = 0
    for geom in selected:
        prim = geom.GetPrim()
        mesh_where = f"{file}:{prim.GetPath()}"
        local_rest, bind = _rest(geom, root, times, rest_frame, rest_to_world, mesh_where)
        motion = np.empty((times.size, 4, 4))
        for f, t in enumerate(times):
            cache.SetTime(Usd.TimeCode(float(t)))
            motion[f] = np.linalg.solve(to_world[f], _gf(cache.GetLocalToWorldTransform(prim)))
        rest_space = local_rest @ bind[:3, :3].T + bind[:3, 3]
        if not is_deforming(geom):
            rigid.append(RigidPart(str(prim.GetPath()), rest_space, motion @ np.linalg.inv(bind), bind))
            continue
        n = local_rest.shape[0]
        points = geom.GetPointsAttr()
        for f, t in enumerate(times):
            value = points.Get(Usd.TimeCode(float(t)))
            if value is None:
                raise InputError(f"no points at time code {t:g} (blocked value)", mesh_where)
            local = points_array(value, f"the points at time code {t:g}", mesh_where)
            if local.shape[0] != n:
                raise InputError(
                    f"the point count changes at time code {t:g}: {local.shape[0]} points, {n} at rest", mesh_where
                )
            m = motion[f]
            frames[f, start:start + n] = local.astype(np.float64) @ m[:3, :3].T + m[:3, 3]
        face_counts, face_indices = mesh_topology(geom, times, mesh_where)
        if face_indices.size and (face_indices.min() < 0 or face_indices.max() >= n):
            raise InputError(f"face indices out of range [0, {n})", mesh_where)
        rests.append(rest_space)
        counts.append(face_counts)
        indices.append(face_indices + start)
        parts.append(MeshPart(str(prim.GetPath()), start, n, face_start, int(face_counts.size), bind))
        start += n
        face_start += int(face_counts.size)
    if not parts:
        raise InputError(
            "no deforming mesh: every mesh to skin moves rigidly (time-sampled transforms, static points); "
            "warpskin needs at least one mesh with time-sampled points",
            where,
        )
    return MeshAnimation(
        rest=np.concatenate(rests),
        frames=frames,
        face_counts=np.concatenate(counts),
        face_indices=np.concatenate(indices),
        time_codes=times,
        time_codes_per_second=float(stage.GetTimeCodesPerSecond()),
        up_axis=str(UsdGeom.GetStageUpAxis(stage)),
        meters_per_unit=float(UsdGeom.GetStageMetersPerUnit(stage)),
        name=root.GetName(),
        source=str(file),
        mesh_path=parts[0].path,
        parts=parts,
        rigid_parts=rigid,
        space_path=str(root.GetPath()),
        to_world=to_world,
        rest_to_world=rest_to_world,
        metadata={} if rest_frame is None else {"rest_frame": int(rest_frame)},
    )


def _point_count(geom: UsdGeom.Mesh, first: float, where: str) -> int:
    value = geom.GetPointsAttr().Get(Usd.TimeCode(first))
    return 0 if value is None else len(value)


def _rest(
    geom: UsdGeom.Mesh, root: Usd.Prim, times: np.ndarray, rest_frame: int | None, rest_to_world: np.ndarray,
    where: str,
) -> tuple[np.ndarray, np.ndarray]:
    """The mesh-local rest points [N, 3] float64 and the geomBindTransform [4, 4] (column convention)."""
    prim = geom.GetPrim()
    points = geom.GetPointsAttr()
    if rest_frame is not None:
        code = Usd.TimeCode(float(times[int(rest_frame)]))
        cache = UsdGeom.XformCache(code)
        bind = np.linalg.solve(rest_to_world, _gf(cache.GetLocalToWorldTransform(prim)))
        value = points.Get(code)
    else:
        bind = np.linalg.solve(rest_to_world, _gf(rest_local_to_world(prim, float(times[0]))))
        authored = points.GetResolveInfo(Usd.TimeCode.Default()).GetSource() == Usd.ResolveInfoSourceDefault
        value = points.Get(Usd.TimeCode.Default()) if authored else None
        if value is None:
            value = points.Get(Usd.TimeCode(float(times[0])))
    if value is None:
        raise InputError("the mesh has no points", where)
    local = points_array(value, "the rest points", where).astype(np.float64)
    samples = points.GetTimeSamples()
    if samples:
        first = points_array(points.Get(Usd.TimeCode(samples[0])), "the points", where)
        if first.shape[0] != local.shape[0]:
            raise InputError(
                f"the default points (the rest pose) have {local.shape[0]} points but the time samples have "
                f"{first.shape[0]}; choose a rest frame instead",
                where,
            )
    if not np.isfinite(bind).all() or abs(np.linalg.det(bind[:3, :3])) < 1e-300:
        raise InputError("the mesh's transform is singular (a zero scale) at rest", where)
    return local, bind
