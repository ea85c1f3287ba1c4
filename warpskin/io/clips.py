"""Several takes, one rig: a SkelAnimation per clip and a ``clip`` variant set.

A decomposition of joined takes (:func:`warpskin.animation.join_clips`) has
one rest pose, one skeleton and one set of weights, and per take its own
bone motion on its own timeline. It is written as the rig of the first take
(:func:`warpskin.io.usd_write.author_rig`), whose single
SkelAnimation is then replaced by one per take, as siblings::

    <Skeleton>/<clip name>      SkelAnimation, sampled at the take's own time codes

and the SkelRoot gets a variant set ``clip`` with one variant per take (their
input order in its customData ``warpskin:clipOrder``), each
setting ``skel:animationSource`` of the Skeleton (and of the skinned meshes,
for consumers that look there) to its take's animation; the first take is
the default selection. The stage's time range covers every take, and the
SkelRoot's extent is one box around every frame of every take.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from pxr import Usd, UsdGeom, UsdSkel, Vt

from ..model import Decomposition, Skinning
from .usd_common import extent
from .usd_write import author_rig, joint_animation

#: Name of the variant set that picks a take.
VARIANT_SET = "clip"
#: SkelRoot customData key holding the takes' names in their input order.
ORDER_KEY = "warpskin:clipOrder"


def clip_view(result: Decomposition, index: int) -> Decomposition:
    """The decomposition restricted to take ``index``: its frames, time codes and motion."""
    anim, sk = result.animation, result.skinning
    clip = anim.clips[index]
    frames = slice(clip.start, clip.stop)
    view = replace(anim, frames=anim.frames[frames], time_codes=anim.time_codes[frames], clips=[],
                   source=clip.source or anim.source)  # fmt: skip
    skinning = Skinning(sk.rest, sk.indices, sk.weights, sk.transforms[frames])
    bounds = None if result.bounds is None else result.bounds[frames]
    return Decomposition(view, skinning, result.skeleton, result.report, bounds=bounds)


def author_clips(result: Decomposition) -> tuple[Usd.Stage, Usd.Prim]:
    """The rig of every take in one in-memory stage (see the module docstring).

    Returns:
        (the stage, the skinned mesh prim), as
        :func:`~warpskin.io.usd_write.author_rig` returns them.
    """

    clips = result.animation.clips
    stage, mesh = author_rig(clip_view(result, 0))
    skeleton_prim = _bound_skeleton(mesh)
    first = UsdSkel.BindingAPI(skeleton_prim).GetAnimationSourceRel().GetTargets()[0]
    folder = first.GetParentPath()
    diagonal = result.animation.bbox_diagonal()
    joints = Vt.TokenArray(result.skeleton.joint_paths())
    paths = []
    stage.RemovePrim(first)
    for index, clip in enumerate(clips):
        view = clip_view(result, index)
        translations, rotations, scales = joint_animation(view.skinning, view.skeleton, diagonal)
        animation = UsdSkel.Animation.Define(stage, folder.AppendChild(clip.name))
        animation.CreateJointsAttr(joints)
        t_attr, r_attr, s_attr = (animation.CreateTranslationsAttr(), animation.CreateRotationsAttr(),
                                  animation.CreateScalesAttr())  # fmt: skip
        for f, time in enumerate(view.animation.time_codes):
            code = Usd.TimeCode(float(time))
            t_attr.Set(Vt.Vec3fArray.FromNumpy(translations[f]), code)
            r_attr.Set(Vt.QuatfArray.FromNumpy(rotations[f]), code)
            s_attr.Set(Vt.Vec3hArray.FromNumpy(scales[f]), code)
        paths.append(animation.GetPath())
    # The take is the variant's choice alone: no opinion outside the variants.
    targets = [skeleton_prim] + [p for p in stage.Traverse() if p.HasAPI(UsdSkel.BindingAPI)
                                 and UsdSkel.BindingAPI(p).GetAnimationSourceRel().HasAuthoredTargets()]  # fmt: skip
    targets = list(dict.fromkeys(targets))
    for prim in targets:
        prim.RemoveProperty(UsdSkel.Tokens.skelAnimationSource)
    root = UsdSkel.Root.Find(mesh).GetPrim()
    variants = root.GetVariantSets().AddVariantSet(VARIANT_SET)
    for clip, path in zip(clips, paths):
        variants.AddVariant(clip.name)
        variants.SetVariantSelection(clip.name)
        with variants.GetVariantEditContext():
            for prim in targets:
                UsdSkel.BindingAPI(prim).CreateAnimationSourceRel().SetTargets([path])
    variants.SetVariantSelection(clips[0].name)
    # Variant names list sorted; the takes' order is kept beside them.
    root.SetCustomDataByKey(ORDER_KEY, Vt.StringArray([clip.name for clip in clips]))
    codes = result.animation.time_codes
    stage.SetStartTimeCode(float(codes.min()))
    stage.SetEndTimeCode(float(codes.max()))
    _author_union_extent(UsdGeom.Boundable(root), result.skinning)
    return stage, mesh


def _offers_takes(prim: Usd.Prim) -> bool:
    """A SkelRoot with a ``clip`` variant set, or a prim warpskin gave one (its takes' order beside it:
    in a production asset the set sits on the topmost ancestor whose transform differs between takes)."""
    return prim.GetVariantSets().HasVariantSet(VARIANT_SET) and (
        prim.IsA(UsdSkel.Root) or prim.GetCustomDataByKey(ORDER_KEY) is not None)


def clip_names(stage: Usd.Stage) -> list[str]:
    """The takes a stage offers (the ``clip`` variants of its SkelRoots, or of the prim warpskin put
    them on), in order; empty if none."""
    for prim in stage.Traverse():
        if _offers_takes(prim):
            names = list(prim.GetVariantSet(VARIANT_SET).GetVariantNames())
            order = [str(n) for n in (prim.GetCustomDataByKey(ORDER_KEY) or []) if str(n) in names]
            return order + [n for n in names if n not in order]
    return []


def select_clip(stage: Usd.Stage, name: str) -> None:
    """Select take ``name`` on every prim that offers it (see :func:`clip_names`; in the stage's
    current edit target)."""
    found = False
    for prim in stage.Traverse():
        if _offers_takes(prim):
            variants = prim.GetVariantSet(VARIANT_SET)
            if name in variants.GetVariantNames():
                variants.SetVariantSelection(name)
                found = True
    if not found:
        from ..errors import InputError

        known = ", ".join(clip_names(stage)) or "none"
        raise InputError(f"no clip named {name!r} (clips: {known})")


def _bound_skeleton(mesh: Usd.Prim) -> Usd.Prim:
    targets = UsdSkel.BindingAPI(mesh).GetSkeletonRel().GetTargets()
    if not targets:
        raise ValueError(f"{mesh.GetPath()} is bound to no Skeleton")
    return mesh.GetStage().GetPrimAtPath(targets[0])


def _author_union_extent(root: UsdGeom.Boundable, skinning: Skinning) -> None:
    """One extent around every frame of every take (takes share time codes, so no samples)."""
    rest_h = np.concatenate([skinning.rest, np.ones((skinning.vertex_count, 1))], axis=1)
    indices = skinning.indices.clip(0, skinning.bone_count - 1)
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for frame in skinning.transforms:
        blended = np.einsum("nk,nkij->nij", skinning.weights, frame[indices, :3, :])
        posed = np.einsum("nij,nj->ni", blended, rest_h)
        lo, hi = np.minimum(lo, posed.min(axis=0)), np.maximum(hi, posed.max(axis=0))
    attr = root.GetExtentAttr()
    attr.Clear()
    attr.Set(extent(np.stack([lo, hi])))
