"""Writing a decomposition back into the production asset it came from.

The input of :func:`write_production` is a
:class:`~warpskin.model.Decomposition` of an animation read by
:func:`~warpskin.io.usd_scene.load_scene` (``animation.parts`` set). Two
forms of output:

* **whole asset** (default): the source stage flattened (its whole layer
  stack, references and payloads composed into one layer: every prim,
  property and metadata is copied, materials included), with the edits
  below; asset paths the flattening made absolute are made relative to
  OUT's folder again.
* **layer** (``layer=True``): a small layer whose only sublayer is IN, by
  a path relative to OUT's folder, holding ``over``\\ s with the same edits:
  everything else (materials too) is IN's own, referenced, never copied.
  IN is never written.

The edits, the same in both: the meshes' common ancestor prim
(``animation.space_path``) becomes the SkelRoot (its transforms kept, not
baked); a Skeleton (+ ``Animation``) is defined under it, one joint per
bone plus one per rigidly moving mesh; each mesh, at its own path, gets
SkelBindingAPI, ``skel:skeleton``, its own joint indices and weights (a
rigid mesh: one joint, weight 1, constant), ``primvars:skel:geomBindTransform``
(mesh-local rest to SkelRoot space), its rest points as the default value of
``points`` (and of ``extent``, ``normals`` and ``primvars:normals``, at the
rest time: UsdSkel skins rest normals) whose time samples no longer show
(cleared in the whole asset, hidden by the stronger default in a layer).
Everything else the meshes carry stays as it was.

Takes (``animation.clips``) and corrective shapes (``result.correctives``)
are added by :mod:`warpskin.io.production_extras`; a given rig (``rig``)
keeps its joints (:func:`~warpskin.io.rigs.keep_rig_values`) and places the
Skeleton under the SkelRoot by RIG's own transform; ``rigid_skeletons``
binds each rigid mesh to its own one-joint Skeleton under its parent (the
layout Blender plays right: docs/production_blender.md).
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdSkel, UsdUtils

from ..animation import MeshAnimation
from ..errors import InputError, SolveError
from ..model import Decomposition, Skeleton, Skinning
from .atomic import atomic_output, check_output_path, write_failed
from .production_extras import author_production_correctives, author_rigid_skeleton, author_takes
from .rigs import WEIGHT_COPY, copy_raw, keep_rig_values, place_skeleton
from .usd_common import extent, float_array, int_array, tf_message, vec3f
from .usd_read import open_stage
from .usd_write import author_report, author_skeleton, report_figures


def relative_source_path(source: str | os.PathLike, out: str | os.PathLike) -> str:
    """IN's path relative to OUT's folder, as a layer's sublayer path (``./in.usda``, ``../shots/in.usd``).

    Raises:
        InputError: no relative path from OUT's folder to IN exists (another drive).
    """
    try:
        relative = os.path.relpath(os.path.abspath(source), os.path.dirname(os.path.abspath(out)))
    except ValueError:
        raise InputError(
            "`layer` needs a relative path from the output's folder to the input, and there is none "
            "(another drive); write the layer next to the input",
            str(source),
        ) from None
    relative = relative.replace(os.sep, "/")
    return relative if relative.startswith("../") else f"./{relative}"


def write_production(result: Decomposition, path: str | os.PathLike, *, layer: bool = False, rig=None,
                     kept: np.ndarray | None = None, rigid_skeletons: bool = False) -> Path:  # fmt: skip
    """Write a decomposition into its source asset (see the module docstring), atomically.

    Args:
        result: a decomposition of an animation from :func:`~warpskin.io.usd_scene.load_scene`.
        path: OUT (``.usd``, ``.usda``, ``.usdc``); never the input.
        layer: write a layer over IN instead of the whole asset.
        rig: a :class:`~warpskin.io.rigs.GivenRig` whose joints the result uses
            (``skeleton_from`` / ``weights_from``): ``result.skinning`` is then in
            RIG's skeleton space and ``rig.to_world`` maps it to the SkelRoot's space
            at each frame; the Skeleton carries that as its transform and keeps
            RIG's joint tokens, bind and rest transforms (:func:`~warpskin.io.rigs.keep_rig_values`).
        kept: with ``rig``, [B] bool: RIG joints whose animation is copied exactly.
        rigid_skeletons: bind each rigid mesh to its own one-joint Skeleton under its
            parent prim instead of a joint of the shared one
            (:func:`~warpskin.io.production_extras.author_rigid_skeleton`: the layout Blender plays right).

    Returns:
        The path written.

    Raises:
        InputError: ``layer`` and no relative path from OUT to IN.
        OutputError: bad output path or the write failed.
        SolveError: NaN or infinite weights or transforms.
    """
    anim = result.animation
    out = check_output_path(path, inputs=(anim.source,))
    relative = relative_source_path(anim.source, out) if layer else None
    layer_out = author_production_layer(result, out, relative, rig=rig, kept=kept, rigid_skeletons=rigid_skeletons)
    with atomic_output(out) as tmp:
        try:
            ok = layer_out.Export(str(tmp))
        except Tf.ErrorException as exc:
            raise write_failed(f"cannot write the USD file: {tf_message(exc)}", str(out)) from None
        if not ok:
            raise write_failed("cannot write the USD file", str(out))
    return out


def author_production_layer(result: Decomposition, out: str | os.PathLike, relative: str | None = None, *,
                            rig=None, kept: np.ndarray | None = None, rigid_skeletons: bool = False) -> Sdf.Layer:  # fmt: skip
    """The output in memory, one layer: the flattened asset (``relative`` None) or a layer over IN.

    Args:
        result: see :func:`write_production`.
        out: where it will be written (relative asset paths are made for it).
        relative: IN's path relative to OUT's folder: author a layer over IN.
        rig, kept, rigid_skeletons: see :func:`write_production`.
    """
    anim = result.animation
    if not anim.parts:
        raise ValueError("the animation has no parts: it was not read by load_scene")
    # Skeleton space to the SkelRoot's, per frame and at bind time (identity without a given rig).
    place = rig.to_world if rig is not None else None
    bind_at = place[0] if place is not None else np.eye(4)
    if rigid_skeletons and anim.clips:
        raise InputError("`rigid_skeletons` cannot be used with several takes: the rigid meshes' parents keep "
                         "the first take's motion", anim.source)  # fmt: skip
    rigid = [] if rigid_skeletons else anim.rigid_parts
    skinning, skeleton = _with_rigid_joints(replace(result, animation=replace(anim, rigid_parts=rigid)), place)
    source = open_stage(anim.source)
    if relative is None:
        flat = source.Flatten()
        _relative_asset_paths(flat, Path(out).resolve().parent)
        stage = Usd.Stage.Open(flat)
    else:
        root_layer = Sdf.Layer.CreateAnonymous(".usda")
        root_layer.subLayerPaths.append(str(Path(anim.source).resolve()))
        stage = Usd.Stage.Open(root_layer)
        _copy_stage_metadata(source, stage)
    _stage_defaults(stage, anim)
    with Sdf.ChangeBlock():
        root = stage.GetPrimAtPath(anim.space_path)
        if not root.IsA(UsdSkel.Root):
            root.SetTypeName("SkelRoot")
    skel_path = _free_child(stage, root.GetPath(), "Skeleton")
    skel, animation = author_skeleton(stage, skel_path, skinning, skeleton, anim.time_codes, anim.bbox_diagonal())
    k = skinning.max_influences
    rest_code = _rest_code(anim)
    with Sdf.ChangeBlock():
        for part in anim.parts:
            rows = part.vertices()
            root_rest = skinning.rest[rows] @ bind_at[:3, :3].T + bind_at[:3, 3]
            local = _to_local(root_rest, part.geom_bind)
            prim = stage.GetPrimAtPath(part.path)
            _rest_state(UsdGeom.Mesh(prim), local, rest_code, clear=relative is None)
            _bind(prim, skel, animation, skinning.indices[rows], skinning.weights[rows], k,
                  np.linalg.solve(bind_at, part.geom_bind))  # fmt: skip
        bones = result.skinning.bone_count
        for r, part in enumerate(rigid):
            prim = stage.GetPrimAtPath(part.path)
            _bind(prim, skel, animation, np.array([[bones + r]]), np.ones((1, 1)), 1,
                  np.linalg.solve(bind_at, part.geom_bind), constant=True)  # fmt: skip
    if rigid_skeletons:
        for part in anim.rigid_parts:
            name = Tf.MakeValidIdentifier(f"rigid_{part.path.rsplit('/', 1)[-1]}")
            author_rigid_skeleton(stage, stage.GetPrimAtPath(part.path), anim.time_codes, name)
    animations = [(animation, range(anim.frame_count))]
    if anim.clips:
        bound = [stage.GetPrimAtPath(p.path) for p in [*anim.parts, *anim.rigid_parts]]
        animations = author_takes(stage, root, skel, animation, skinning, skeleton, anim, bound)
    if getattr(result, "correctives", None) is not None:
        author_production_correctives(stage, anim.parts, result.correctives, animations, anim.time_codes)
    if rig is not None:
        keep_rig_values(skel, animations, rig, skeleton, anim.time_codes,
                        kept if kept is not None else np.zeros(len(rig.joint_tokens), bool))  # fmt: skip
        place_skeleton(skel, place, anim.time_codes)
        if rig.mesh is not None and rig.mesh.raws:  # weights_from: RIG's weights, verbatim, mesh by mesh
            for part in anim.parts:
                copy_raw(stage.GetPrimAtPath(part.path), rig.mesh.raws[part.path], WEIGHT_COPY)
        elif rig.mesh is not None and len(anim.parts) == 1:
            copy_raw(stage.GetPrimAtPath(anim.parts[0].path), rig.mesh.raw, WEIGHT_COPY)
    author_report(root, report_figures(result.report))
    if relative is None:
        return stage.GetRootLayer()
    # A copy that no stage composes: the relative path would not resolve from an anonymous layer.
    layer = Sdf.Layer.CreateAnonymous(".usda")
    layer.TransferContent(stage.GetRootLayer())
    layer.subLayerPaths[0] = relative
    return layer


def _with_rigid_joints(result: Decomposition, place: np.ndarray | None = None) -> tuple[Skinning, Skeleton]:
    """The model with one more joint per rigid part (appended as roots), checked for NaN.

    ``place`` [T, 4, 4]: skeleton space to the SkelRoot's (a given rig's); the rigid parts' rest
    points and motion, in the SkelRoot's space, are taken into skeleton space.
    """
    anim, skinning, skeleton = result.animation, result.skinning, result.skeleton
    for name, values in (("weights", skinning.weights), ("bone transforms", skinning.transforms),
                         ("bind transforms", skeleton.bind_transforms)):  # fmt: skip
        if not np.isfinite(values).all():
            raise SolveError(f"the {name} hold NaN or infinite values; nothing was written", anim.source or None)
    indices = np.where(skinning.weights != 0, skinning.indices, 0).astype(np.int32)
    if not anim.rigid_parts:
        return Skinning(skinning.rest, indices, skinning.weights, skinning.transforms), skeleton
    names, binds, motions = list(skeleton.joint_names), [skeleton.bind_transforms], [skinning.transforms]
    rests = [skinning.rest]
    for part in anim.rigid_parts:
        base = Tf.MakeValidIdentifier(f"rigid_{part.path.rsplit('/', 1)[-1]}")
        name, n = base, 1
        while name in names:
            name, n = f"{base}_{n}", n + 1
        names.append(name)
        rest, motion = part.rest, part.transforms
        if place is not None:  # S(t) = inverse(place(t)) T(t) place(0), rest in skeleton space
            inverse = np.linalg.inv(place[0])
            rest = rest @ inverse[:3, :3].T + inverse[:3, 3]
            motion = np.linalg.solve(place, motion) @ place[0]
        bind = np.eye(4)
        bind[:3, 3] = rest.mean(axis=0)
        binds.append(bind[None])
        motions.append(motion[:, None])
        rests.append(rest)
    extra = len(anim.rigid_parts)
    parents = np.concatenate([np.asarray(skeleton.parents, np.int32), np.full(extra, -1, np.int32)])
    combined = Skinning(np.concatenate(rests), indices, skinning.weights, np.concatenate(motions, axis=1))
    return combined, Skeleton(names, parents, np.concatenate(binds))


def _to_local(points: np.ndarray, geom_bind: np.ndarray) -> np.ndarray:
    """Points of the SkelRoot's space back to the mesh's own space (inverse geomBindTransform)."""
    inverse = np.linalg.inv(geom_bind)
    return points @ inverse[:3, :3].T + inverse[:3, 3]


def _rest_code(anim: MeshAnimation) -> Usd.TimeCode:
    """When the rest normals are read: the rest frame's time code, else default (or the first sample)."""
    index = anim.metadata.get("rest_frame")
    return Usd.TimeCode(float(anim.time_codes[int(index)])) if index is not None else Usd.TimeCode.Default()


def _rest_state(mesh: UsdGeom.Mesh, local: np.ndarray, rest_code: Usd.TimeCode, *, clear: bool) -> None:
    """Rest points (and extent, normals) as default values; their time samples cleared or hidden."""
    normals = [a for a in (mesh.GetNormalsAttr(), mesh.GetPrim().GetAttribute("primvars:normals")) if a]
    rest_normals = []
    for attr in normals:
        code = rest_code
        if code.IsDefault() and attr.GetResolveInfo(code).GetSource() != Usd.ResolveInfoSourceDefault:
            samples = attr.GetTimeSamples()
            code = Usd.TimeCode(samples[0]) if samples else code
        rest_normals.append(attr.Get(code))
    for attr, value in [(mesh.GetPointsAttr(), vec3f(local)), (mesh.GetExtentAttr(), extent(local))]:
        if clear:
            attr.Clear()
        attr.Set(value)
    for attr, value in zip(normals, rest_normals):
        if value is None:
            continue
        if clear:
            attr.Clear()
        attr.Set(value)


def _bind(prim: Usd.Prim, skel, animation, indices, weights, k: int, geom_bind: np.ndarray,
          constant: bool = False) -> None:  # fmt: skip
    binding = UsdSkel.BindingAPI.Apply(prim)
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    # Redundant for UsdSkel, but some consumers (RealityKit) look for it on the mesh.
    binding.CreateAnimationSourceRel().SetTargets([animation.GetPath()])
    binding.CreateJointIndicesPrimvar(constant, k).Set(int_array(indices))
    binding.CreateJointWeightsPrimvar(constant, k).Set(float_array(weights))
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(*np.asarray(geom_bind, np.float64).T.reshape(-1).tolist()))


def _free_child(stage: Usd.Stage, parent: Sdf.Path, name: str) -> Sdf.Path:
    """``parent/name``, or ``parent/name_1`` ... when that is taken."""
    path, n = parent.AppendChild(name), 1
    while stage.GetPrimAtPath(path):
        path, n = parent.AppendChild(f"{name}_{n}"), n + 1
    return path


def _copy_stage_metadata(source: Usd.Stage, stage: Usd.Stage) -> None:
    """Stage metadata lives on the root layer only: carry IN's over to the layer (same time scale too)."""
    src, dst = source.GetRootLayer(), stage.GetRootLayer()
    for key in ("defaultPrim", "upAxis", "metersPerUnit", "timeCodesPerSecond", "framesPerSecond",
                "startTimeCode", "endTimeCode"):  # fmt: skip
        if src.pseudoRoot.HasInfo(key):
            dst.pseudoRoot.SetInfo(key, src.pseudoRoot.GetInfo(key))
    # A sublayer with another timeCodesPerSecond would be rescaled: always author IN's rate.
    dst.timeCodesPerSecond = source.GetTimeCodesPerSecond()


def _stage_defaults(stage: Usd.Stage, anim: MeshAnimation) -> None:
    """What the validators want where the input had none: upAxis, metersPerUnit, defaultPrim; a time range."""
    layer = stage.GetRootLayer()
    if not layer.pseudoRoot.HasInfo("upAxis"):
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if str(anim.up_axis).upper() == "Z" else UsdGeom.Tokens.y)
    if not layer.pseudoRoot.HasInfo("metersPerUnit"):
        UsdGeom.SetStageMetersPerUnit(stage, float(anim.meters_per_unit))
    if not stage.GetDefaultPrim():
        stage.SetDefaultPrim(stage.GetPrimAtPath("/" + anim.space_path.split("/")[1]))
    if not layer.HasStartTimeCode() and not layer.HasEndTimeCode():
        stage.SetStartTimeCode(float(anim.time_codes.min()))
        stage.SetEndTimeCode(float(anim.time_codes.max()))


def _relative_asset_paths(layer: Sdf.Layer, folder: Path) -> None:
    """Flattening anchors every asset path (absolute): make those relative to OUT's folder again."""

    def relative(asset: str) -> str:
        if not asset or not os.path.isabs(asset):
            return asset
        try:
            text = os.path.relpath(asset, folder).replace(os.sep, "/")
        except ValueError:
            return asset
        return text if text.startswith("../") else f"./{text}"

    UsdUtils.ModifyAssetPaths(layer, relative)
