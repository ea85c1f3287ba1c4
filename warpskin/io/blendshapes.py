"""Corrective blend shapes in USD: UsdSkel BlendShapes on an already-authored rig.

:func:`author_correctives` adds a decomposition's
:class:`~warpskin.model.Correctives` to the stage that
:func:`~warpskin.io.usd_write.author_rig` authored for it, found
through the skinned mesh's binding (as :mod:`warpskin.io.clips` finds the
takes)::

    <mesh>/corrective_00 ...     BlendShape: offsets (float3[], rest space), and
                                 pointIndices where the shape moves few vertices
    <mesh>                       skel:blendShapes (tokens), skel:blendShapeTargets (rel)
    <SkelAnimation> (each take)  blendShapes (tokens), blendShapeWeights (float[])
                                 sampled at every time code of its take

UsdSkel applies the offsets to the rest points before skinning, weighted by
the animation's ``blendShapeWeights``: exactly the correction warpskin
fitted, so ``UsdSkel.BakeSkinning`` reproduces the corrected model. The
SkelRoot's extent is recomputed with the correction.
"""

from __future__ import annotations

import numpy as np
from pxr import Usd, UsdGeom, UsdSkel, Vt

from ..model import Correctives, Decomposition
from .usd_common import extent, vec3f

#: A shape is written sparse (``pointIndices``) when it moves fewer than this
#: fraction of the vertices (below 3/4, the indices cost less than the zeros).
SPARSE_FRACTION = 0.75


def author_correctives(stage: Usd.Stage, mesh: Usd.Prim, result: Decomposition) -> None:
    """Write ``result.correctives`` onto the rig authored for ``result`` (see the module docstring).

    Raises:
        ValueError: the shapes do not match the mesh or the frames, or hold NaN.
    """
    shapes: Correctives = result.correctives
    anim = result.animation
    n, t_count = anim.vertex_count, anim.frame_count
    if shapes.offsets.shape[1:] != (n, 3) or shapes.weights.shape != (t_count, shapes.rank):
        raise ValueError(f"corrective shapes {shapes.offsets.shape} / weights {shapes.weights.shape} do not match "
                         f"{n} vertices and {t_count} frames")  # fmt: skip
    if not (np.isfinite(shapes.offsets).all() and np.isfinite(shapes.weights).all()):
        raise ValueError("the corrective shapes hold NaN or infinite values")
    names = Vt.TokenArray(shapes.names)
    targets = []
    for s, name in enumerate(shapes.names):
        shape = UsdSkel.BlendShape.Define(stage, mesh.GetPath().AppendChild(name))
        moved = shapes.point_indices(s)
        if moved.size < SPARSE_FRACTION * n:
            shape.CreateOffsetsAttr(vec3f(shapes.offsets[s, moved]))
            shape.CreatePointIndicesAttr(Vt.IntArray.FromNumpy(moved))
        else:
            shape.CreateOffsetsAttr(vec3f(shapes.offsets[s]))
        targets.append(shape.GetPath())
    binding = UsdSkel.BindingAPI(mesh)
    binding.CreateBlendShapesAttr(names)
    binding.CreateBlendShapeTargetsRel().SetTargets(targets)

    for animation, frames in _animations(stage, mesh, result):
        animation.CreateBlendShapesAttr(names)
        attr = animation.CreateBlendShapeWeightsAttr()
        for f in range(frames.start, frames.stop):
            attr.Set(Vt.FloatArray.FromNumpy(shapes.weights[f].astype(np.float32)), Usd.TimeCode(float(anim.time_codes[f])))
    _author_extent(stage, mesh, result)


def _animations(stage: Usd.Stage, mesh: Usd.Prim, result: Decomposition) -> list[tuple[UsdSkel.Animation, range]]:
    """Each SkelAnimation of the rig with the frames it plays (one per take)."""
    skeleton = stage.GetPrimAtPath(UsdSkel.BindingAPI(mesh).GetSkeletonRel().GetTargets()[0])
    clips = result.animation.clips
    if clips:
        return [(UsdSkel.Animation.Get(stage, skeleton.GetPath().AppendChild(c.name)), range(c.start, c.stop))
                for c in clips]  # fmt: skip
    source = UsdSkel.BindingAPI(skeleton).GetAnimationSourceRel().GetTargets()[0]
    return [(UsdSkel.Animation.Get(stage, source), range(result.animation.frame_count))]


def _author_extent(stage: Usd.Stage, mesh: Usd.Prim, result: Decomposition) -> None:
    """The SkelRoot's extent around the corrected points (per time code; one box for several takes)."""
    root = UsdGeom.Boundable(UsdSkel.Root.Find(mesh).GetPrim())
    posed = result.correctives.skin(result.skinning)
    attr = root.GetExtentAttr()
    if result.animation.clips:
        attr.Clear()
        attr.Set(extent(posed.reshape(-1, 3)))
        return
    for f, time in enumerate(result.animation.time_codes):
        attr.Set(extent(posed[f]), Usd.TimeCode(float(time)))
