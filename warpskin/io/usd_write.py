"""Writing USD: a Decomposition as a UsdSkel rig, a MeshAnimation as an animated mesh.

Every writer here first authors the whole result into an in-memory stage
(:func:`author_rig`, :func:`author_animation_stage`), then exports
it once through :func:`~warpskin.io.atomic.atomic_output`
(:func:`export_stage`), so OUT is either complete or untouched; the output
path is checked before any work. :mod:`warpskin.io.twolayer` adds its
factors to the same in-memory stage before its one export.

:func:`validation_errors` runs OpenUSD's own validators (:data:`VALIDATORS`)
on a stage or file. :func:`report_figures` reads a run's report (a
:class:`~warpskin.report.Report`, a plain dict, or ``None``) as a dict.
Matrix conventions: see :mod:`warpskin.io.usd_common`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdSkel, UsdValidation, Vt

from ..animation import MeshAnimation
from ..errors import SolveError
from ..model import Decomposition, Skeleton, Skinning
from .atomic import atomic_output, check_output_path, write_failed
from .usd_common import extent, float_array, from_gf, int_array, tf_message, to_gf, vec3f
from .usd_read import open_stage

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


def write_animation(anim: MeshAnimation, path: str | os.PathLike) -> Path:
    """Write an animation as a plain animated UsdGeom mesh stage, atomically.

    The layout is :func:`author_animation_stage`'s. The animation is not
    validated: tests write broken data (NaN points) on purpose.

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
    export_stage(author_animation_stage(anim), out)
    return out


def author_animation_stage(anim: MeshAnimation) -> Usd.Stage:
    """An animation as a plain animated UsdGeom mesh, in a new in-memory stage.

    The layout of the files in ``shared/data``: ``/<name>`` (Xform,
    defaultPrim) holding ``/<name>/mesh`` with the rest pose as default
    ``points``, one points and extent time sample per frame, and the
    animation's timeCodesPerSecond, start/end time codes, upAxis and
    metersPerUnit.

    Raises:
        ValueError: frames and time codes do not match.
    """
    if anim.frames.ndim != 3 or anim.frames.shape[0] != anim.time_codes.shape[0]:
        raise ValueError(f"frames {anim.frames.shape} do not match {anim.time_codes.shape[0]} time codes")
    stage = new_stage(anim)
    root = UsdGeom.Xform.Define(stage, f"/{identifier(anim.name)}")
    stage.SetDefaultPrim(root.GetPrim())
    mesh = _define_mesh(stage, root.GetPath().AppendChild("mesh"), anim.rest, anim)
    points = mesh.GetPointsAttr()
    extents = mesh.GetExtentAttr()
    for time, frame in zip(anim.time_codes, anim.frames):
        code = Usd.TimeCode(float(time))
        points.Set(vec3f(frame), code)
        extents.Set(extent(frame), code)
    return stage


def author_rig(result: Decomposition) -> tuple[Usd.Stage, Usd.Prim]:
    """A decomposition as a UsdSkel rig, in a new in-memory stage.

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
    :meth:`Skinning.skin`. The report figures (:data:`REPORT_ATTRIBUTES`) are
    written when ``result.report`` holds them (none for a rig read from a file).

    Args:
        result: the model, its skeleton and the animation it was fitted to.

    Returns:
        (the stage, its skinned mesh prim ``/<name>/mesh``).

    Raises:
        SolveError: NaN or infinite weights or transforms.
        ValueError: inconsistent shapes, joints not parents-first, or bone
            transforms that translate/rotate/scale cannot express.
    """
    anim, skinning, skeleton = result.animation, result.skinning, result.skeleton
    indices = check_decomposition(anim, skinning, skeleton)

    stage = new_stage(anim)
    root = UsdSkel.Root.Define(stage, f"/{identifier(anim.name)}")
    stage.SetDefaultPrim(root.GetPrim())
    skel, animation = author_skeleton(
        stage, root.GetPath().AppendChild("Skeleton"), skinning, skeleton, anim.time_codes, anim.bbox_diagonal()
    )

    mesh = _define_mesh(stage, root.GetPath().AppendChild("mesh"), skinning.rest, anim)
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    # Redundant for UsdSkel (which ignores it here), but some consumers
    # (Apple's RealityKit) look for the animation on the skinned mesh itself.
    binding.CreateAnimationSourceRel().SetTargets([animation.GetPath()])
    k = skinning.max_influences
    binding.CreateJointIndicesPrimvar(False, k).Set(int_array(indices))
    binding.CreateJointWeightsPrimvar(False, k).Set(float_array(skinning.weights))
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))

    _author_root_extent(root, skinning, anim.time_codes, result.bounds)
    author_report(root.GetPrim(), report_figures(result.report))
    return stage, mesh.GetPrim()


def author_skeleton(
    stage: Usd.Stage, path: Sdf.Path | str, skinning: Skinning, skeleton: Skeleton, time_codes: np.ndarray,
    diagonal: float,
) -> tuple[UsdSkel.Skeleton, UsdSkel.Animation]:
    """Define a Skeleton at ``path`` and its SkelAnimation ``path/Animation`` from a model.

    Joint j's world transform (in the Skeleton's space) at frame t is
    ``transforms[t, j] @ bind[j]``, so UsdSkel's skinning transform is the
    model's ``transforms[t, j]``. ``skel:animationSource`` is set on the
    Skeleton (SkelBindingAPI applied).

    Args:
        stage: where to author (its edit target).
        path: the Skeleton's prim path.
        skinning: transforms [T, B, 4, 4] and rest points (the TRS check's bounding box).
        skeleton: joints, parents, bind transforms.
        time_codes: one per frame of ``skinning.transforms``.
        diagonal: rest bounding-box diagonal (scale of the TRS check).

    Raises:
        ValueError: transforms that translate/rotate/scale cannot express.
    """
    translations, rotations, scales = joint_animation(skinning, skeleton, diagonal)
    joints = Vt.TokenArray(skeleton.joint_paths())
    skel = UsdSkel.Skeleton.Define(stage, Sdf.Path(str(path)))
    skel.CreateJointsAttr(joints)
    skel.CreateBindTransformsAttr(to_gf(skeleton.bind_transforms))
    skel.CreateRestTransformsAttr(to_gf(_local_transforms(skeleton.bind_transforms[None], skeleton.parents)[0]))

    animation = UsdSkel.Animation.Define(stage, skel.GetPath().AppendChild("Animation"))
    animation.CreateJointsAttr(joints)
    t_attr = animation.CreateTranslationsAttr()
    r_attr = animation.CreateRotationsAttr()
    s_attr = animation.CreateScalesAttr()
    for f, time in enumerate(time_codes):
        code = Usd.TimeCode(float(time))
        t_attr.Set(Vt.Vec3fArray.FromNumpy(translations[f]), code)
        r_attr.Set(Vt.QuatfArray.FromNumpy(rotations[f]), code)
        s_attr.Set(Vt.Vec3hArray.FromNumpy(scales[f]), code)
    # UsdSkel reads skel:animationSource on the Skeleton (it is inherited by
    # Skeletons at or below the prim that holds it); a prim carrying skel:*
    # properties needs SkelBindingAPI applied, or validators complain.
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([animation.GetPath()])
    return skel, animation


def report_figures(report) -> dict:
    """A run's report as a plain dict, whatever form it has.

    Args:
        report: a :class:`~warpskin.report.Report` (read with its
            ``to_dict()``), a plain dict (copied), or ``None`` (a rig read
            from a file: no figures).

    Returns:
        The figures by name; empty for ``None``.
    """
    if report is None:
        return {}
    to_dict = getattr(report, "to_dict", None)
    if callable(to_dict):
        return dict(to_dict())
    if isinstance(report, Mapping):
        return dict(report)
    raise TypeError(f"a report must be a Report, a dict or None, not {type(report).__name__}")


def check_decomposition(anim: MeshAnimation, skinning: Skinning, skeleton: Skeleton) -> np.ndarray:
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


def joint_animation(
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
    t, r, s = UsdSkel.DecomposeTransforms(to_gf(local.reshape(-1, 4, 4)))
    # What a UsdSkel reader will rebuild, after float32 / quatf / half rounding.
    rebuilt = from_gf(UsdSkel.MakeTransforms(t, r, s)).reshape(frames, bones, 4, 4)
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


def _author_root_extent(root: UsdSkel.Root, skinning: Skinning, times: np.ndarray, bounds=None) -> None:
    """Time-sampled extent of the skinned mesh on the SkelRoot (lets renderers cull unskinned):
    ``bounds`` [T, 2, 3] where the job measured them, else :func:`skinned_bounds`."""
    if bounds is None:
        bounds = skinned_bounds(skinning)
    elif np.shape(bounds) != (skinning.frame_count, 2, 3):
        raise ValueError(f"bounds of shape {np.shape(bounds)} for {skinning.frame_count} frames")
    extents = root.CreateExtentAttr()
    for f, box in enumerate(np.asarray(bounds, np.float32)):
        extents.Set(Vt.Vec3fArray.FromNumpy(box), Usd.TimeCode(float(times[f])))


#: Bytes of float64 posed points the bounds of a chunk of frames hold at once.
BOUNDS_CHUNK_BYTES = 32 << 20


def skinned_bounds(skinning: Skinning) -> np.ndarray:
    """Per frame, the skinned mesh's axis-aligned bounds [(min), (max)]: float32 [T, 2, 3].

    Bone by bone rather than frame by frame: a bone's transforms of all the chunk's frames times
    the weighted rest points of its slots is one matrix product, added into those vertices'
    posed points: on the horse's rig 88 -> 38 ms against the frame-by-frame form (gather every
    slot's matrix, blend, apply), the same float32 bounds; at 100k vertices no faster (5.3 s for
    300 frames). The jobs hand the writer bounds from a Warp pass instead
    (:func:`warpskin.kernels.playback.frame_bounds`: 9 ms and 0.6 s;
    benchmarks/results/cpu_oneoffs_s27/bounds_ab.py); this is for results that come without.
    """
    n, t = skinning.vertex_count, skinning.transforms.shape[0]
    out = np.zeros((t, 2, 3), np.float32)
    if n == 0 or t == 0:
        return out
    rest_h = np.concatenate([skinning.rest, np.ones((n, 1))], axis=1)
    slot_v, slot_k = np.nonzero(skinning.weights != 0.0)  # vertex-major: a bone's vertices ascend
    bone = skinning.indices[slot_v, slot_k].clip(0, skinning.bone_count - 1)
    order = np.argsort(bone, kind="stable")
    starts = np.searchsorted(bone[order], np.arange(skinning.bone_count + 1))
    scaled = skinning.weights[slot_v, slot_k, None] * rest_h[slot_v]  # w * [v; 1] per slot
    chunk = max(1, BOUNDS_CHUNK_BYTES // (24 * n))
    for f0 in range(0, t, chunk):
        f1 = min(t, f0 + chunk)
        rows = skinning.transforms[f0:f1, :, :3, :]  # [F, B, 3, 4]
        posed = np.zeros((3 * (f1 - f0), n))
        for b in range(skinning.bone_count):
            sel = order[starts[b] : starts[b + 1]]
            if sel.size == 0:
                continue
            verts = slot_v[sel]
            part = rows[:, b].reshape(-1, 4) @ scaled[sel].T  # [3F, slots of b]
            if np.any(verts[1:] == verts[:-1]):
                np.add.at(posed, (slice(None), verts), part)  # a bone in two slots of a vertex
            else:
                posed[:, verts] += part
        posed = posed.reshape(f1 - f0, 3, n)
        out[f0:f1, 0] = posed.min(axis=2)
        out[f0:f1, 1] = posed.max(axis=2)
    return out


def author_report(prim: Usd.Prim, report: Mapping, keys: Sequence[str] = REPORT_ATTRIBUTES) -> None:
    """Copy the scalar report figures ``keys`` onto ``prim`` as custom ``warpskin:*`` attributes.

    Args:
        prim: where they go (warpskin's SkelRoot).
        report: figures by name (see :func:`report_figures`); keys it lacks,
            and values that are not scalars, are skipped.
        keys: the figures to copy.
    """
    for key in keys:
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
        stage = open_stage(stage)
    registry = UsdValidation.ValidationRegistry()
    context = UsdValidation.ValidationContext([registry.GetOrLoadValidatorByName(n) for n in validators])
    return [
        f"{error.GetValidator().GetMetadata().name}.{error.GetName()}: {error.GetMessage()}"
        for error in context.Validate(stage)
        if error.GetType() == UsdValidation.ValidationErrorType.Error
    ]


def new_stage(anim: MeshAnimation) -> Usd.Stage:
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
    mesh.CreatePointsAttr(vec3f(rest))
    mesh.CreateExtentAttr(extent(rest))
    mesh.CreateFaceVertexCountsAttr(int_array(anim.face_counts))
    mesh.CreateFaceVertexIndicesAttr(int_array(anim.face_indices))
    # Scanned / simulated meshes are final polygons, not subdivision cages.
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    author_primvars(mesh, anim.primvars)
    return mesh


def author_primvars(mesh: UsdGeom.Mesh, primvars: Mapping) -> None:
    """Author a MeshAnimation's carried primvars (name -> :class:`~warpskin.animation.Primvar`) on ``mesh``."""
    api = UsdGeom.PrimvarsAPI(mesh)
    for name, carried in primvars.items():
        type_name = Sdf.ValueTypeNames.Find(carried.type_name)
        primvar = api.CreatePrimvar(name, type_name, carried.interpolation)
        primvar.Set(type_name.type.pythonClass.FromNumpy(np.ascontiguousarray(carried.values)))
        if carried.indices is not None:
            primvar.SetIndices(int_array(carried.indices))


def export_stage(stage: Usd.Stage, out: str | os.PathLike) -> None:
    """Export the stage's root layer to ``out`` in one go, atomically (format from the extension).

    Raises:
        OutputError: the write failed (exit status 1); ``out`` is left as it was.
    """
    with atomic_output(out) as tmp:
        try:
            ok = stage.GetRootLayer().Export(str(tmp))
        except Tf.ErrorException as exc:
            raise write_failed(f"cannot write the USD file: {tf_message(exc)}", str(out)) from None
        if not ok:
            raise write_failed("cannot write the USD file", str(out))


def identifier(name: str) -> str:
    """A valid prim name from any string (``Tf.MakeValidIdentifier``: "horse-gallop" -> "horse_gallop")."""
    return Tf.MakeValidIdentifier(str(name) or "mesh")
