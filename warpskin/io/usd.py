"""USD in and out: an animated UsdGeom mesh in, a UsdSkel rig out.

Reading (:func:`load_usd`): one UsdGeom.Mesh whose ``points`` are
time-sampled; every sample is taken to world space, the rest pose is the
authored default ``points`` (else the first sample).

Writing (:func:`write_animation`, :func:`write_usd`): the stage is authored in
memory, then exported once through :func:`~warpskin.io.atomic.atomic_output`,
so OUT is either complete or untouched.

Matrices: warpskin uses column vectors (``p' = M @ [p; 1]``, see
:mod:`warpskin.model`); Gf matrices act on row vectors (``p' = [p, 1] @ G``),
so ``G = M.T`` at every boundary, handled by :func:`_to_gf` / :func:`_from_gf`.
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdSkel, UsdValidation, Vt

from ..animation import MeshAnimation
from ..errors import InputError, SolveError
from ..model import Decomposition, Skeleton, Skinning
from ..resources import check_host_bytes
from .atomic import atomic_output, check_output_path, write_failed

#: Report figures copied onto the SkelRoot as ``warpskin:<key>`` attributes.
REPORT_ATTRIBUTES: tuple[str, ...] = ("e_rms", "max_error", "bones", "max_influences", "iterations", "device")

#: Largest skinned-position error (fraction of the rest bbox diagonal) that
#: storing bone motion as UsdSkel translate/rotate(quatf)/scale(half) may add.
#: Rigid transforms lose ~1e-7; more means shear or a reflection.
TRS_TOLERANCE = 1e-4

#: OpenUSD validators that warpskin's output must pass (DESIGN.md, Contracts).
VALIDATORS: tuple[str, ...] = (
    "usdSkelValidators:SkelBindingApiAppliedValidator",
    "usdSkelValidators:SkelBindingApiValidator",
    "usdGeomValidators:StageMetadataChecker",
    "usdValidation:StageMetadataChecker",
)


# --------------------------------------------------------------------- reading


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
    stage = _open_stage(file)
    try:
        geom = _select_mesh(stage, mesh, str(file))
        return _read_mesh(stage, geom, file, rest_frame).validate()
    except Tf.ErrorException as exc:
        # Crate data is read lazily: a damaged file can fail here, after Open.
        raise InputError(f"cannot read the stage: {_tf_message(exc)}", str(file)) from None


def _open_stage(file: Path) -> Usd.Stage:
    """Open a stage, turning every way it can fail into an :class:`InputError`."""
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
        raise InputError(f"not a readable USD file: {_tf_message(exc)}", where) from None
    if stage is None:
        raise InputError("not a readable USD file", where)
    return stage


def _select_mesh(stage: Usd.Stage, mesh: str | None, where: str) -> UsdGeom.Mesh:
    """The mesh to read: the one asked for, else the only animated one."""
    if mesh is not None:
        if not Sdf.Path.IsValidPathString(mesh) or not Sdf.Path(mesh).IsAbsolutePath():
            raise InputError(f"'{mesh}' is not an absolute prim path (like /root/mesh)", where)
        prim = stage.GetPrimAtPath(mesh)
        if not prim:
            known = _listing(_animated_meshes(stage), " (animated meshes: ", ")")
            raise InputError(f"no prim at {mesh}{known}", where)
        if not prim.IsA(UsdGeom.Mesh):
            kind = prim.GetTypeName() or "typeless prim"
            raise InputError(f"{mesh} is a {kind}, not a Mesh", where)
        return UsdGeom.Mesh(prim)
    animated = _animated_meshes(stage)
    if not animated:
        raise InputError("no animated mesh: no Mesh prim has time-sampled points", where)
    if len(animated) > 1:
        raise InputError(
            f"{len(animated)} animated meshes{_listing(animated, ' (', ')')}; choose one with --mesh PRIM_PATH",
            where,
        )
    return animated[0]


def _animated_meshes(stage: Usd.Stage) -> list[UsdGeom.Mesh]:
    """Every Mesh prim (instance proxies included) with at least one points time sample."""
    found = []
    for prim in stage.Traverse(Usd.TraverseInstanceProxies()):
        if prim.IsA(UsdGeom.Mesh):
            geom = UsdGeom.Mesh(prim)
            if geom.GetPointsAttr().GetNumTimeSamples() >= 1:
                found.append(geom)
    return found


def _listing(meshes: Sequence[UsdGeom.Mesh], before: str, after: str, limit: int = 6) -> str:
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
    counts, indices = _topology(geom, times, where)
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
        local = _points_array(value, f"the points at time code {time:g}", where)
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
        frames[f] = _apply_gf(cache.GetLocalToWorldTransform(prim), local)
    assert frames is not None
    return frames


def _points_array(value, what: str, where: str) -> np.ndarray:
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


def _apply_gf(matrix: Gf.Matrix4d, local: np.ndarray) -> np.ndarray:
    """Points [N, 3] times a row-vector Gf matrix, in float64."""
    m = np.array(matrix, dtype=np.float64)
    with np.errstate(invalid="ignore", over="ignore"):  # NaN/inf points are refused by validate()
        return local.astype(np.float64) @ m[:3, :3] + m[3, :3]


def _topology(geom: UsdGeom.Mesh, times: np.ndarray, where: str) -> tuple[np.ndarray, np.ndarray]:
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
    local = _points_array(value, "the default points", where)
    if local.shape[0] != frames.shape[1]:
        raise InputError(
            f"the default points (the rest pose) have {local.shape[0]} points but the time samples have "
            f"{frames.shape[1]}; choose a rest frame instead",
            where,
        )
    cache = UsdGeom.XformCache(Usd.TimeCode.Default())
    return _apply_gf(cache.GetLocalToWorldTransform(prim), local)


def _animation_name(stage: Usd.Stage, prim: Usd.Prim) -> str:
    """A short identifier: the mesh's parent, else the default prim, else the mesh."""
    parent = prim.GetParent()
    if parent and not parent.IsPseudoRoot():
        return parent.GetName()
    default = stage.GetDefaultPrim()
    return default.GetName() if default else prim.GetName()


# --------------------------------------------------------------------- writing


def write_animation(anim: MeshAnimation, path: str | os.PathLike) -> Path:
    """Write an animation as a plain animated UsdGeom mesh stage, atomically.

    The layout of the files in ``shared/data``: ``/<name>`` (Xform,
    defaultPrim) holding ``/<name>/mesh`` with the rest pose as default
    ``points``, one points and extent time sample per frame, and the
    animation's timeCodesPerSecond, start/end time codes, upAxis and
    metersPerUnit. The animation is not validated: tests write broken data
    (NaN points) on purpose.

    Args:
        anim: the animation; ``anim.name`` is made a valid identifier.
        path: a ``.usd``, ``.usda`` or ``.usdc`` file.

    Returns:
        The path written.

    Raises:
        OutputError: bad output path (see :func:`check_output_path`) or the
            write failed.
    """
    out = check_output_path(path, inputs=(anim.source,))
    if anim.frames.ndim != 3 or anim.frames.shape[0] != anim.time_codes.shape[0]:
        raise ValueError(f"frames {anim.frames.shape} do not match {anim.time_codes.shape[0]} time codes")
    stage = _new_stage(anim)
    root = UsdGeom.Xform.Define(stage, f"/{_identifier(anim.name)}")
    stage.SetDefaultPrim(root.GetPrim())
    mesh = _define_mesh(stage, root.GetPath().AppendChild("mesh"), anim.rest, anim)
    points = mesh.GetPointsAttr()
    extent = mesh.GetExtentAttr()
    for time, frame in zip(anim.time_codes, anim.frames):
        code = Usd.TimeCode(float(time))
        points.Set(_vec3f(frame), code)
        extent.Set(_extent(frame), code)
    _export(stage, out)
    return out


def write_usd(result: Decomposition, path: str | os.PathLike) -> Path:
    """Write a decomposition as a UsdSkel stage, atomically.

    Layout (``name`` = ``result.animation.name``)::

        /<name>                     SkelRoot, defaultPrim, warpskin:* report figures
        /<name>/Skeleton            Skeleton: joints, bindTransforms, restTransforms,
                                    skel:animationSource -> Animation
        /<name>/Skeleton/Animation  SkelAnimation: translations, rotations, scales
                                    sampled at every input time code
        /<name>/mesh                Mesh: rest points, faces, SkelBindingAPI,
                                    skel:skeleton, joint indices/weights primvars

    Joint j's world transform at frame t is ``transforms[t, j] @ bind[j]``, so
    UsdSkel's skinning transform ``world(t) @ inverse(bind)`` is exactly the
    model's ``transforms[t, j]`` and :func:`UsdSkel.BakeSkinning` reproduces
    :meth:`Skinning.skin`.

    Args:
        result: the model, its skeleton and the animation it was fitted to.
        path: a ``.usd``, ``.usda`` or ``.usdc`` file; not the input file.

    Returns:
        The path written.

    Raises:
        OutputError: bad output path (checked before any work) or the write failed.
        SolveError: NaN or infinite weights or transforms (nothing is written).
        ValueError: inconsistent shapes, joints not parents-first, or bone
            transforms that translate/rotate/scale cannot express (shear,
            reflection).
    """
    out = check_output_path(path, inputs=(result.animation.source,))
    anim, skinning, skeleton = result.animation, result.skinning, result.skeleton
    indices = _check_decomposition(anim, skinning, skeleton)
    translations, rotations, scales = _joint_animation(skinning, skeleton, anim.bbox_diagonal())

    stage = _new_stage(anim)
    root = UsdSkel.Root.Define(stage, f"/{_identifier(anim.name)}")
    stage.SetDefaultPrim(root.GetPrim())
    joints = Vt.TokenArray(skeleton.joint_paths())

    skel = UsdSkel.Skeleton.Define(stage, root.GetPath().AppendChild("Skeleton"))
    skel.CreateJointsAttr(joints)
    skel.CreateBindTransformsAttr(_to_gf(skeleton.bind_transforms))
    skel.CreateRestTransformsAttr(_to_gf(_local_transforms(skeleton.bind_transforms[None], skeleton.parents)[0]))

    animation = UsdSkel.Animation.Define(stage, skel.GetPath().AppendChild("Animation"))
    animation.CreateJointsAttr(joints)
    t_attr = animation.CreateTranslationsAttr()
    r_attr = animation.CreateRotationsAttr()
    s_attr = animation.CreateScalesAttr()
    for f, time in enumerate(anim.time_codes):
        code = Usd.TimeCode(float(time))
        t_attr.Set(Vt.Vec3fArray.FromNumpy(translations[f]), code)
        r_attr.Set(Vt.QuatfArray.FromNumpy(rotations[f]), code)
        s_attr.Set(Vt.Vec3hArray.FromNumpy(scales[f]), code)
    # UsdSkel reads skel:animationSource on the Skeleton (it is inherited by
    # Skeletons at or below the prim that holds it); a prim carrying skel:*
    # properties needs SkelBindingAPI applied, or validators complain.
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([animation.GetPath()])

    mesh = _define_mesh(stage, root.GetPath().AppendChild("mesh"), skinning.rest, anim)
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    # Redundant for UsdSkel (which ignores it here), but some consumers
    # (Apple's RealityKit) look for the animation on the skinned mesh itself.
    binding.CreateAnimationSourceRel().SetTargets([animation.GetPath()])
    k = skinning.max_influences
    binding.CreateJointIndicesPrimvar(False, k).Set(_int_array(indices))
    binding.CreateJointWeightsPrimvar(False, k).Set(
        Vt.FloatArray.FromNumpy(np.ascontiguousarray(skinning.weights, dtype=np.float32).reshape(-1))
    )
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))

    _write_root_extent(root, skinning, anim.time_codes)
    _write_report(root.GetPrim(), result.report)
    _export(stage, out)
    return out


def _check_decomposition(anim: MeshAnimation, skinning: Skinning, skeleton: Skeleton) -> np.ndarray:
    """Check that the parts agree; return joint indices safe to write, shape [vertex_count, K], int32.

    Unused slots (weight 0) may hold any index; UsdSkel wants every index in
    range, so those become 0.
    """
    frames, bones = skinning.transforms.shape[:2]
    if skinning.transforms.shape[2:] != (4, 4):
        raise ValueError(f"transforms must have shape [T, B, 4, 4], got {skinning.transforms.shape}")
    if frames != anim.time_codes.shape[0]:
        raise ValueError(f"{frames} frames of transforms but {anim.time_codes.shape[0]} time codes")
    if skeleton.joint_count != bones or skeleton.bind_transforms.shape != (bones, 4, 4):
        raise ValueError(f"{skeleton.joint_count} joints for {bones} bones")
    if skinning.indices.shape != skinning.weights.shape or skinning.indices.shape[0] != skinning.vertex_count:
        raise ValueError(f"indices {skinning.indices.shape} and weights {skinning.weights.shape} do not match")
    if skinning.vertex_count != anim.vertex_count:
        raise ValueError(f"{skinning.vertex_count} skinned vertices but the mesh has {anim.vertex_count}")
    # A solver failure must never reach a file: refuse NaN/inf before anything is written.
    arrays = (("rest points", skinning.rest), ("weights", skinning.weights),
              ("bone transforms", skinning.transforms), ("bind transforms", skeleton.bind_transforms))
    for name, values in arrays:
        if not np.isfinite(values).all():
            raise SolveError(f"the {name} hold NaN or infinite values; nothing was written", anim.source or None)
    parents = np.asarray(skeleton.parents).reshape(-1)
    if parents.shape[0] != bones or (parents >= np.arange(bones)).any() or (parents < -1).any():
        raise ValueError("skeleton parents must be -1 or an earlier joint (parents before children)")
    for name in skeleton.joint_names:
        if not Sdf.Path.IsValidIdentifier(name):
            raise ValueError(f"joint name {name!r} is not a valid USD identifier")
    if len(set(skeleton.joint_paths())) != bones:
        raise ValueError("joint paths are not unique")
    indices = np.asarray(skinning.indices, dtype=np.int64)
    used = skinning.weights != 0
    if ((indices < 0) | (indices >= bones))[used].any():
        raise ValueError(f"a weighted joint index is outside [0, {bones})")
    return np.where(used, indices, 0).astype(np.int32)


def _local_transforms(world: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """Joint transforms relative to their parents (roots unchanged), column convention.

    Args:
        world: joint world transforms, shape [T, B, 4, 4].
        parents: parent index per joint, -1 for roots, shape [B].

    Returns:
        ``inverse(world[:, parent]) @ world``, shape [T, B, 4, 4].
    """
    parents = np.asarray(parents).reshape(-1)
    local = world.copy()
    child = np.nonzero(parents >= 0)[0]
    if child.size:
        local[:, child] = np.linalg.inv(world[:, parents[child]]) @ world[:, child]
    return local


def _joint_animation(
    skinning: Skinning, skeleton: Skeleton, diagonal: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame joint-local translate/rotate/scale, checked to reproduce the model.

    Args:
        skinning: model whose ``transforms`` [T, B, 4, 4] map rest to posed points.
        skeleton: joints with ``bind_transforms`` [B, 4, 4] and ``parents``.
        diagonal: rest bbox diagonal, the scale of the allowed error.

    Returns:
        (translations [T, B, 3] float32, rotations [T, B, 4] float32 as
        imaginary xyz then real w (Gf's memory order), scales [T, B, 3] float16).

    Raises:
        ValueError: a transform that TRS cannot hold (error above
            ``TRS_TOLERANCE * diagonal`` on the rest bounding box).
    """
    frames, bones = skinning.transforms.shape[:2]
    world = skinning.transforms @ skeleton.bind_transforms[None]
    local = _local_transforms(world, skeleton.parents)
    # One call for all frames: UsdSkel decomposes any array of matrices.
    t, r, s = UsdSkel.DecomposeTransforms(_to_gf(local.reshape(-1, 4, 4)))
    # What a UsdSkel reader will rebuild, after float32 / quatf / half rounding.
    rebuilt = _from_gf(UsdSkel.MakeTransforms(t, r, s)).reshape(frames, bones, 4, 4)
    world_rebuilt = rebuilt.copy()
    for j, p in enumerate(np.asarray(skeleton.parents).reshape(-1)):
        if p >= 0:
            world_rebuilt[:, j] = world_rebuilt[:, p] @ rebuilt[:, j]
    skin_rebuilt = world_rebuilt @ np.linalg.inv(skeleton.bind_transforms)[None]
    # LBS is affine in the rest point and convex in the bones, so the worst
    # error inside the rest bounding box is at one of its corners.
    corners = _bbox_corners(skinning.rest)
    moved = np.einsum("tbij,cj->tbci", skin_rebuilt - skinning.transforms, corners)[..., :3]
    error = np.abs(moved).max(axis=(2, 3))
    worst = np.unravel_index(int(np.argmax(error)), error.shape)
    if error[worst] > TRS_TOLERANCE * max(diagonal, 1e-30):
        raise ValueError(
            f"bone {worst[1]} at frame {worst[0]}: its transform is not a rotation + translation "
            f"(+ scale) and cannot be written as UsdSkel joint animation (error {error[worst]:.3g})"
        )
    return (
        np.asarray(t, dtype=np.float32).reshape(frames, bones, 3),
        np.asarray(r, dtype=np.float32).reshape(frames, bones, 4),
        np.asarray(s, dtype=np.float16).reshape(frames, bones, 3),
    )


def _bbox_corners(points: np.ndarray) -> np.ndarray:
    """The 8 corners of the bounding box of points [N, 3], homogeneous, shape [8, 4]."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    pick = np.array([[(c >> a) & 1 for a in range(3)] for c in range(8)], dtype=bool)
    return np.concatenate([np.where(pick, hi, lo), np.ones((8, 1))], axis=1)


def _write_root_extent(root: UsdSkel.Root, skinning: Skinning, times: np.ndarray) -> None:
    """Time-sampled extent of the skinned mesh on the SkelRoot (lets renderers cull unskinned)."""
    rest_h = np.concatenate([skinning.rest, np.ones((skinning.vertex_count, 1))], axis=1)
    extent = root.CreateExtentAttr()
    indices = skinning.indices.clip(0, skinning.bone_count - 1)
    # One frame at a time ([N, K, 3, 4], never [T, N, K, 3, 4]); blending the
    # matrices first, then applying them, is ~10x faster than one 3-operand einsum.
    for f, time in enumerate(times):
        blended = np.einsum("nk,nkij->nij", skinning.weights, skinning.transforms[f][indices, :3, :])
        posed = np.einsum("nij,nj->ni", blended, rest_h)
        extent.Set(_extent(posed), Usd.TimeCode(float(time)))


def _write_report(prim: Usd.Prim, report: dict) -> None:
    """Copy the scalar report figures onto ``prim`` as custom ``warpskin:*`` attributes."""
    for key in REPORT_ATTRIBUTES:
        value = report.get(key)
        if isinstance(value, np.generic):
            value = value.item()
        # bool before int: bool is an int subclass.
        if isinstance(value, bool):
            type_name = Sdf.ValueTypeNames.Bool
        elif isinstance(value, int):
            type_name = Sdf.ValueTypeNames.Int if -(2**31) <= value < 2**31 else Sdf.ValueTypeNames.Int64
        elif isinstance(value, float):
            type_name = Sdf.ValueTypeNames.Double
        elif isinstance(value, str):
            type_name = Sdf.ValueTypeNames.String
        else:
            continue  # None, lists, dicts: not scalars
        prim.CreateAttribute(f"warpskin:{key}", type_name, custom=True).Set(value)


def validation_errors(stage: Usd.Stage | str | os.PathLike, validators: Sequence[str] = VALIDATORS) -> list[str]:
    """Run OpenUSD's own validators on a stage; one line per error found.

    Warnings and infos are left out: the contract is "no errors".

    Args:
        stage: an open stage or the path of a USD file.
        validators: registered validator names (default :data:`VALIDATORS`).

    Returns:
        ``"<validator>.<error>: <message>"`` per error; empty when the stage passes.
    """
    if not isinstance(stage, Usd.Stage):
        stage = _open_stage(Path(stage))
    registry = UsdValidation.ValidationRegistry()
    context = UsdValidation.ValidationContext([registry.GetOrLoadValidatorByName(n) for n in validators])
    return [
        f"{error.GetValidator().GetMetadata().name}.{error.GetName()}: {error.GetMessage()}"
        for error in context.Validate(stage)
        if error.GetType() == UsdValidation.ValidationErrorType.Error
    ]


# --------------------------------------------------------------------- helpers


def _new_stage(anim: MeshAnimation) -> Usd.Stage:
    """An in-memory stage with the animation's time range, rate, upAxis and units."""
    stage = Usd.Stage.CreateInMemory()
    # Validators want upAxis and metersPerUnit: always author them.
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if str(anim.up_axis).upper() == "Z" else UsdGeom.Tokens.y)
    meters = float(anim.meters_per_unit)
    UsdGeom.SetStageMetersPerUnit(stage, meters if np.isfinite(meters) and meters > 0 else 0.01)
    rate = float(anim.time_codes_per_second)
    stage.SetTimeCodesPerSecond(rate)
    stage.SetFramesPerSecond(rate)
    if anim.time_codes.size:
        stage.SetStartTimeCode(float(anim.time_codes.min()))
        stage.SetEndTimeCode(float(anim.time_codes.max()))
    return stage


def _define_mesh(stage: Usd.Stage, path: Sdf.Path, rest: np.ndarray, anim: MeshAnimation) -> UsdGeom.Mesh:
    """A polygon mesh with the rest points as default value and the animation's faces."""
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(_vec3f(rest))
    mesh.CreateExtentAttr(_extent(rest))
    mesh.CreateFaceVertexCountsAttr(_int_array(anim.face_counts))
    mesh.CreateFaceVertexIndicesAttr(_int_array(anim.face_indices))
    # Scanned / simulated meshes are final polygons, not subdivision cages.
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    return mesh


def _export(stage: Usd.Stage, out: Path) -> None:
    """Export the stage's root layer to ``out`` in one go (format from the extension)."""
    with atomic_output(out) as tmp:
        try:
            ok = stage.GetRootLayer().Export(str(tmp))
        except Tf.ErrorException as exc:
            raise write_failed(f"cannot write the USD file: {_tf_message(exc)}", str(out)) from None
        if not ok:
            raise write_failed("cannot write the USD file", str(out))


def _to_gf(matrices: np.ndarray) -> Vt.Matrix4dArray:
    """Column-convention matrices [M, 4, 4] to a row-convention Vt.Matrix4dArray."""
    return Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(np.swapaxes(matrices, -1, -2), dtype=np.float64))


def _from_gf(matrices: Vt.Matrix4dArray) -> np.ndarray:
    """A row-convention Vt.Matrix4dArray to column-convention matrices [M, 4, 4]."""
    return np.swapaxes(np.asarray(matrices, dtype=np.float64).reshape(-1, 4, 4), -1, -2)


def _int_array(values: np.ndarray) -> Vt.IntArray:
    """Integers as a Vt.IntArray (USD face and joint indices are int32)."""
    return Vt.IntArray.FromNumpy(np.ascontiguousarray(values, dtype=np.int32).reshape(-1))


def _vec3f(points: np.ndarray) -> Vt.Vec3fArray:
    """Points [N, 3] as a Vt.Vec3fArray (USD points are float32)."""
    return Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3))


def _extent(points: np.ndarray) -> Vt.Vec3fArray:
    """Axis-aligned bounds [(min), (max)] of points [N, 3]."""
    if points.shape[0] == 0:
        return Vt.Vec3fArray(2)
    return Vt.Vec3fArray.FromNumpy(np.stack([points.min(axis=0), points.max(axis=0)]).astype(np.float32))


def _identifier(name: str) -> str:
    """A valid prim name from any string (``Tf.MakeValidIdentifier``: "horse-gallop" -> "horse_gallop")."""
    return Tf.MakeValidIdentifier(str(name) or "mesh")


_TF_MESSAGE = re.compile(r":\s*'(.*)'\s*$")


def _tf_message(exc: Exception) -> str:
    """The first, most specific message of a pxr ``Tf.ErrorException``, on one line.

    A damaged text file can put bytes that are not UTF-8 into pxr's messages,
    and then even ``str(exc)`` raises: such messages are skipped.
    """
    for error in getattr(exc, "args", ()):
        try:
            text = str(error.commentary)
        except (AttributeError, UnicodeError):
            continue
        if text.strip():
            return _one_line(text)
    try:
        full = str(exc)
    except UnicodeError:
        return "the file holds bytes that are not valid UTF-8 text"
    for line in full.splitlines():
        found = _TF_MESSAGE.search(line)
        if found:
            return _one_line(found.group(1))
    return _one_line(full) or type(exc).__name__


def _one_line(text: str) -> str:
    """``text`` on one line of printable characters (file contents can end up in messages)."""
    text = "".join(c if c.isprintable() else "?" for c in " ".join(text.split()))
    if "bad_alloc" in text:
        text += " (out of memory: the file may be damaged and claim huge arrays)"
    return text
