"""Takes and corrective shapes in the production layout (:mod:`warpskin.io.usd_production`).

The plain rig's writers (:mod:`warpskin.io.clips`, :mod:`warpskin.io.blendshapes`)
know one mesh at ``/<name>/mesh``; here the meshes stay at their source paths,
several of them, each in its own local space. Both run on the stage that
:func:`~warpskin.io.usd_production.author_production_layer` authors, after
the Skeleton and the bindings.

Takes (``animation.clips``, one source stage per take)::

    <Skeleton>/<clip name>   SkelAnimation per take, sampled at the take's own time codes
    <holder>                 variant set ``clip``: each variant sets ``skel:animationSource``
                             (Skeleton and meshes) and, where the takes move them differently,
                             the transforms of the SkelRoot and its ancestors

The SkelRoot's ancestors carry each take's own motion (root motion differs
between a walk and a run): a prim whose local transform differs between the
takes gets, in the output, the single op ``xformOp:transform:warpskinClip``
(its ``xformOpOrder`` authored locally, so it beats IN's own in a
``--layer`` too) whose time samples are in the variants, the take's own
local transforms. The variant set is then on the topmost such prim
(``<holder>``), since a variant can hold opinions only at and below its prim;
else on the SkelRoot. Other animated prims (a camera) keep the first
take's motion.

Corrective shapes: per skinned mesh, one BlendShape per shape under the mesh
(offsets taken into the mesh's own space through its geomBindTransform,
sparse ``pointIndices`` where a shape moves few of its points),
``skel:blendShapes`` / ``skel:blendShapeTargets`` on the mesh, and the
weights on every SkelAnimation (each take's frames).
"""

from __future__ import annotations

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

from ..model import Correctives, Skeleton, Skinning
from .blendshapes import SPARSE_FRACTION
from .clips import ORDER_KEY, VARIANT_SET
from .usd_common import vec3f
from .usd_read import open_stage
from .usd_write import author_skeleton, joint_animation

#: The op that carries a take's own transform of a SkelRoot ancestor.
CLIP_OP_SUFFIX = "warpskinClip"
#: Two takes' local transforms of one prim agree within this (matrix entries, relative).
SAME_TRANSFORM = 1e-9


def define_animation(stage: Usd.Stage, path: Sdf.Path, skinning: Skinning, skeleton: Skeleton,
                     time_codes: np.ndarray, diagonal: float) -> UsdSkel.Animation:  # fmt: skip
    """A SkelAnimation at ``path`` playing ``skinning.transforms`` (one per time code)."""
    translations, rotations, scales = joint_animation(skinning, skeleton, diagonal)
    animation = UsdSkel.Animation.Define(stage, path)
    animation.CreateJointsAttr(Vt.TokenArray(skeleton.joint_paths()))
    t_attr, r_attr, s_attr = (animation.CreateTranslationsAttr(), animation.CreateRotationsAttr(),
                              animation.CreateScalesAttr())  # fmt: skip
    for f, time in enumerate(time_codes):
        code = Usd.TimeCode(float(time))
        t_attr.Set(Vt.Vec3fArray.FromNumpy(translations[f]), code)
        r_attr.Set(Vt.QuatfArray.FromNumpy(rotations[f]), code)
        s_attr.Set(Vt.Vec3hArray.FromNumpy(scales[f]), code)
    return animation


def author_takes(stage: Usd.Stage, root: Usd.Prim, skel: UsdSkel.Skeleton, animation: UsdSkel.Animation,
                 skinning: Skinning, skeleton: Skeleton, anim, bound: list[Usd.Prim]) -> list:  # fmt: skip
    """Replace the one SkelAnimation by one per take and add the ``clip`` variant set (module docstring).

    Args:
        root: the SkelRoot; skel, animation: what was authored under it.
        skinning, skeleton: the model with every joint (rigid ones too), frames of every take.
        anim: the joined animation (``clips``, ``time_codes``).
        bound: the meshes bound to ``skel``.

    Returns:
        ``[(SkelAnimation, range of frames)]``, one per take.
    """
    clips = anim.clips
    diagonal = anim.bbox_diagonal()
    stage.RemovePrim(animation.GetPath())
    made = []
    for clip in clips:
        frames = slice(clip.start, clip.stop)
        view = Skinning(skinning.rest, skinning.indices, skinning.weights, skinning.transforms[frames])
        made.append((define_animation(stage, skel.GetPath().AppendChild(clip.name), view, skeleton,
                                      anim.time_codes[frames], diagonal), range(clip.start, clip.stop)))  # fmt: skip
    moved = _moved_ancestors(stage, root, anim)
    holder = moved[0] if moved else root
    targets = [skel.GetPrim(), *bound]
    for prim in targets:  # the take is the variant's choice alone
        prim.RemoveProperty(UsdSkel.Tokens.skelAnimationSource)
    ops = {}
    for prim in moved:
        xformable = UsdGeom.Xformable(prim)
        reset = xformable.GetResetXformStack()
        xformable.ClearXformOpOrder()
        ops[prim.GetPath()] = xformable.AddTransformOp(opSuffix=CLIP_OP_SUFFIX)
        if reset:
            xformable.SetResetXformStack(True)
    variants = holder.GetVariantSets().AddVariantSet(VARIANT_SET)
    for clip, (take_animation, _) in zip(clips, made):
        variants.AddVariant(clip.name)
        variants.SetVariantSelection(clip.name)
        local = _local_transforms(clip.source or anim.source, list(ops), anim.time_codes[clip.start:clip.stop])
        with variants.GetVariantEditContext():
            for prim in targets:
                UsdSkel.BindingAPI(prim).CreateAnimationSourceRel().SetTargets([take_animation.GetPath()])
            for path, op in ops.items():
                for time, matrix in local[path]:
                    op.Set(matrix, Usd.TimeCode(time))
    variants.SetVariantSelection(clips[0].name)
    holder.SetCustomDataByKey(ORDER_KEY, Vt.StringArray([clip.name for clip in clips]))
    codes = anim.time_codes
    layer = stage.GetRootLayer()
    start = min(codes.min(), layer.startTimeCode) if layer.HasStartTimeCode() else codes.min()
    end = max(codes.max(), layer.endTimeCode) if layer.HasEndTimeCode() else codes.max()
    stage.SetStartTimeCode(float(start))
    stage.SetEndTimeCode(float(end))
    return made


def _moved_ancestors(stage: Usd.Stage, root: Usd.Prim, anim) -> list[Usd.Prim]:
    """The SkelRoot and its ancestors whose local transform differs between the takes (topmost first)."""
    chain = []
    prim = root
    while prim and not prim.IsPseudoRoot():
        if prim.IsA(UsdGeom.Xformable):
            chain.append(prim)
        prim = prim.GetParent()
    chain.reverse()
    paths = [p.GetPath() for p in chain]
    moved = set()
    for clip in anim.clips:
        codes = anim.time_codes[clip.start:clip.stop]
        theirs = _local_transforms(clip.source or anim.source, paths, codes)
        for prim in chain:
            xformable = UsdGeom.Xformable(prim)
            for time, matrix in theirs[prim.GetPath()]:
                ours = xformable.GetLocalTransformation(Usd.TimeCode(time))
                scale = max(1.0, max(abs(x) for row in ours for x in row))
                if any(abs(a - b) > SAME_TRANSFORM * scale for r1, r2 in zip(ours, matrix) for a, b in zip(r1, r2)):
                    moved.add(prim.GetPath())
                    break
    return [p for p in chain if p.GetPath() in moved]


def _local_transforms(source: str, paths: list[Sdf.Path], codes: np.ndarray) -> dict:
    """``{path: [(time, local Gf.Matrix4d)]}`` of the prims ``paths`` in the take's stage ``source``."""
    stage = open_stage(source)
    out = {}
    for path in paths:
        prim = stage.GetPrimAtPath(path)
        xformable = UsdGeom.Xformable(prim) if prim else None
        out[path] = [(float(t), Gf.Matrix4d(xformable.GetLocalTransformation(Usd.TimeCode(float(t))))
                      if xformable else Gf.Matrix4d(1.0)) for t in codes]  # fmt: skip
    return out


def author_production_correctives(stage: Usd.Stage, parts, shapes: Correctives, animations, time_codes) -> None:
    """Each skinned mesh's share of the corrective shapes, in its own space (module docstring).

    Args:
        parts: the :class:`~warpskin.animation.MeshPart` s (rows of ``shapes.offsets``, geomBindTransform).
        animations: ``[(SkelAnimation, range of frames)]``: every animation that plays them.
        time_codes: the time code of every frame.
    """
    names = Vt.TokenArray(shapes.names)
    for part in parts:
        prim = stage.GetPrimAtPath(part.path)
        linear = np.linalg.inv(part.geom_bind)[:3, :3]
        offsets = shapes.offsets[:, part.vertices()] @ linear.T
        n = part.vertex_count
        targets = []
        for s, name in enumerate(shapes.names):
            shape = UsdSkel.BlendShape.Define(stage, prim.GetPath().AppendChild(name))
            moved = np.flatnonzero(np.any(offsets[s] != 0.0, axis=1)).astype(np.int32)
            if moved.size < SPARSE_FRACTION * n:
                shape.CreateOffsetsAttr(vec3f(offsets[s, moved]))
                shape.CreatePointIndicesAttr(Vt.IntArray.FromNumpy(moved))
            else:
                shape.CreateOffsetsAttr(vec3f(offsets[s]))
            targets.append(shape.GetPath())
        binding = UsdSkel.BindingAPI(prim)
        binding.CreateBlendShapesAttr(names)
        binding.CreateBlendShapeTargetsRel().SetTargets(targets)
    for animation, frames in animations:
        animation.CreateBlendShapesAttr(names)
        attr = animation.CreateBlendShapeWeightsAttr()
        for f in frames:
            attr.Set(Vt.FloatArray.FromNumpy(shapes.weights[f].astype(np.float32)), Usd.TimeCode(float(time_codes[f])))


def author_rigid_skeleton(stage: Usd.Stage, prim: Usd.Prim, time_codes: np.ndarray, name: str) -> UsdSkel.Skeleton:
    """A rigid mesh bound to its own one-joint Skeleton, a sibling under the mesh's parent prim.

    The layout that Blender's importer plays as OpenUSD does (docs/production_blender.md):
    nothing moves between this Skeleton and the mesh, so Blender's Armature modifier (which
    works in the mesh's current object space) and UsdSkel (which uses the geomBindTransform)
    agree. The motion above the parent stays in the transforms as authored; the joint plays
    only the mesh's own transform ``L(t)``: ``S(t) = L(t) inverse(G)`` with ``G = L`` at rest
    (the geomBindTransform), constant when the mesh's own ops are.

    Args:
        prim: the rigid mesh (its parent holds the Skeleton ``<parent>/<name>``, a free name).
        time_codes: when to sample the joint.
        name: the joint's name.
    """
    xformable = UsdGeom.Xformable(prim)

    def local(time) -> np.ndarray:
        return np.array(xformable.GetLocalTransformation(time), np.float64).T

    geom_bind = local(Usd.TimeCode.Default() if not xformable.TransformMightBeTimeVarying()
                      else Usd.TimeCode(float(time_codes[0])))  # fmt: skip
    motion = np.stack([local(Usd.TimeCode(float(t))) for t in time_codes]) @ np.linalg.inv(geom_bind)
    points = np.asarray(UsdGeom.Mesh(prim).GetPointsAttr().Get(Usd.TimeCode.Default()), np.float64)
    rest = points @ geom_bind[:3, :3].T + geom_bind[:3, 3]
    bind = np.eye(4)
    bind[:3, 3] = rest.mean(axis=0)
    skinning = Skinning(rest, np.zeros((rest.shape[0], 1), np.int32), np.ones((rest.shape[0], 1)), motion[:, None])
    path, n = prim.GetParent().GetPath().AppendChild("Skeleton"), 1
    while stage.GetPrimAtPath(path):
        path, n = prim.GetParent().GetPath().AppendChild(f"Skeleton_{n}"), n + 1
    diagonal = float(np.linalg.norm(np.ptp(rest, axis=0))) or 1.0
    skel, animation = author_skeleton(stage, path, skinning, Skeleton([name], np.array([-1], np.int32), bind[None]),
                                      time_codes, diagonal)  # fmt: skip
    binding = UsdSkel.BindingAPI.Apply(prim)
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    binding.CreateAnimationSourceRel().SetTargets([animation.GetPath()])
    binding.CreateJointIndicesPrimvar(True, 1).Set(Vt.IntArray([0]))
    binding.CreateJointWeightsPrimvar(True, 1).Set(Vt.FloatArray([1.0]))
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(*geom_bind.T.reshape(-1).tolist()))
    return skel
