"""Reading a UsdSkel-skinned asset back as points: what any UsdSkel consumer sees.

:func:`bake_points` runs OpenUSD's reference skinning (``UsdSkel.BakeSkinning``)
on an in-memory copy of the stage, so the file is never touched.
"""

from __future__ import annotations

import os

import numpy as np
from pxr import Tf, Usd, UsdGeom, UsdSkel, Vt

from ..errors import InputError


def bake_points(
    path: str | os.PathLike, times=None, mesh: str | None = None, clip: str | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Skinned mesh points computed by ``UsdSkel.BakeSkinning``.

    Args:
        path: a stage with a mesh bound to a Skeleton with a SkelAnimation.
        times: time codes to return (default: every time code BakeSkinning wrote).
        mesh: prim path of the skinned mesh; default: the only skinned mesh.
        clip: the take to play, where the stage offers several (its ``clip``
            variant set, see :mod:`warpskin.io.clips`); default: the selected one.

    Returns:
        (time codes [T], points [T, N, 3] float64), in world space.
    """
    where = str(path)
    try:
        stage = Usd.Stage.Open(where)
    except Tf.ErrorException:
        stage = None
    if stage is None:
        raise InputError("cannot open the stage", where)
    # BakeSkinning writes to the edit target: the session layer, never saved,
    # so the file is untouched (and relative sublayers still resolve).
    # The session layer must share the root layer's time scale, or samples land rescaled.
    stage.GetSessionLayer().timeCodesPerSecond = stage.GetTimeCodesPerSecond()
    stage.SetEditTarget(Usd.EditTarget(stage.GetSessionLayer()))
    if clip is not None:
        from .clips import select_clip

        select_clip(stage, clip)
    prim = skinned_mesh(stage, mesh, where)
    if not UsdSkel.BakeSkinning(stage.Traverse()):
        raise InputError("UsdSkel could not skin the stage", where)
    points = UsdGeom.Mesh(prim).GetPointsAttr()
    written = np.array(points.GetTimeSamples(), dtype=np.float64)
    if written.size == 0:
        # A rigidly bound mesh (constant joint influences): BakeSkinning moves its transform instead.
        written = np.array(UsdGeom.Xformable(prim).GetTimeSamples(), dtype=np.float64)
    codes = written if times is None else np.asarray(times, dtype=np.float64)
    missing = set(codes.tolist()) - set(written.tolist())
    if missing:
        raise InputError(f"no skinned points at time codes {sorted(missing)[:5]}", where)
    cache = UsdGeom.XformCache()
    out = []
    for t in codes:
        cache.SetTime(Usd.TimeCode(float(t)))
        local = np.asarray(points.Get(Usd.TimeCode(float(t))), dtype=np.float64)
        m = np.array(cache.GetLocalToWorldTransform(prim), dtype=np.float64)
        out.append(local @ m[:3, :3] + m[3, :3])
    return codes, np.stack(out)


def skinned_mesh(stage: Usd.Stage, mesh: str | None, where: str) -> Usd.Prim:
    if mesh is not None:
        prim = stage.GetPrimAtPath(mesh)
        if not prim or not prim.IsA(UsdGeom.Mesh):
            raise InputError(f"no mesh at {mesh}", where)
        return prim
    # Bindings resolve through UsdSkel's own cache, so inherited skel:skeleton works too.
    cache = UsdSkel.Cache()
    found = []
    for root in (p for p in stage.Traverse() if p.IsA(UsdSkel.Root)):
        skel_root = UsdSkel.Root(root)
        cache.Populate(skel_root, Usd.PrimDefaultPredicate)
        for binding in cache.ComputeSkelBindings(skel_root, Usd.PrimDefaultPredicate):
            found += [t.GetPrim() for t in binding.GetSkinningTargets() if t.GetPrim().IsA(UsdGeom.Mesh)]
    if not found:
        raise InputError("no mesh bound to a skeleton under a SkelRoot", where)
    if len(found) > 1:
        raise InputError(f"{len(found)} skinned meshes; name one with `mesh`", where)
    return found[0]


def load_skinned(path: str | os.PathLike, mesh: str | None = None):
    """Read a UsdSkel-skinned asset (warpskin's or any other tool's) as a Decomposition.

    The mesh's rest points are taken to skeleton space with its
    geomBindTransform; ``skinning.transforms[t]`` are UsdSkel's skinning
    transforms at the animation's time codes, composed with the Skeleton's
    local-to-world transform, so ``Skinning.skin()`` gives the world-space
    points any UsdSkel consumer shows. ``animation.frames`` holds exactly those.

    Args:
        path: a stage with a mesh bound to a Skeleton with a SkelAnimation.
        mesh: prim path of the skinned mesh; default: the only skinned mesh.

    Returns:
        A :class:`~warpskin.model.Decomposition` with no report (``None``:
        nothing was solved).

    Raises:
        InputError: not a stage, no (or several) skinned meshes, no animation.
    """
    from ..animation import MeshAnimation
    from ..model import Decomposition, Skeleton, Skinning

    where = str(path)
    try:
        stage = Usd.Stage.Open(where)
    except Tf.ErrorException:
        stage = None
    if stage is None:
        raise InputError("cannot open the stage", where)
    prim = skinned_mesh(stage, mesh, where)
    cache = UsdSkel.Cache()
    root = UsdSkel.Root.Find(prim)
    cache.Populate(root, Usd.PrimDefaultPredicate)
    skinning_query = cache.GetSkinningQuery(prim)
    skel_query = None
    for binding in cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate):
        if any(t.GetPrim() == prim for t in binding.GetSkinningTargets()):
            skel_query = cache.GetSkelQuery(binding.GetSkeleton())
    if skel_query is None or not skinning_query:
        raise InputError("the mesh is not bound to a skeleton", f"{where}:{prim.GetPath()}")
    anim_query = skel_query.GetAnimQuery()
    if not anim_query:
        raise InputError("the skeleton has no SkelAnimation", f"{where}:{prim.GetPath()}")
    times = np.array(anim_query.GetJointTransformTimeSamples(), dtype=np.float64)
    if times.size == 0:
        times = np.array([stage.GetStartTimeCode()], dtype=np.float64)

    geom = UsdGeom.Mesh(prim)
    points = np.asarray(geom.GetPointsAttr().Get(Usd.TimeCode.Default()), dtype=np.float64)
    bind = np.array(skinning_query.GetGeomBindTransform(), dtype=np.float64)  # row convention
    rest = points @ bind[:3, :3] + bind[3, :3]
    indices, weights = mesh_influences(skinning_query, skel_query, rest.shape[0])

    skel_prim = skel_query.GetSkeleton().GetPrim()
    xforms = UsdGeom.XformCache()
    transforms = []
    for t in times:
        code = Usd.TimeCode(float(t))
        skin_xf = np.asarray(skel_query.ComputeSkinningTransforms(code), dtype=np.float64).reshape(-1, 4, 4)
        xforms.SetTime(code)
        to_world = np.array(xforms.GetLocalToWorldTransform(skel_prim), dtype=np.float64)
        transforms.append(np.swapaxes(skin_xf @ to_world, -1, -2))
    transforms = np.stack(transforms)

    order = [str(j) for j in skel_query.GetJointOrder()]
    parents = np.asarray(skel_query.GetTopology().GetParentIndices(), dtype=np.int32)
    bind_world = np.swapaxes(
        np.asarray(skel_query.GetSkeleton().GetBindTransformsAttr().Get(), dtype=np.float64).reshape(-1, 4, 4), -1, -2
    )
    names = [Tf.MakeValidIdentifier(p.rsplit("/", 1)[-1]) for p in order]
    skinning = Skinning(rest=rest, indices=indices, weights=weights, transforms=transforms)
    counts = np.asarray(geom.GetFaceVertexCountsAttr().Get() or [], dtype=np.int32)
    faces = np.asarray(geom.GetFaceVertexIndicesAttr().Get() or [], dtype=np.int32)
    anim = MeshAnimation(
        rest=rest,
        frames=skinning.skin().astype(np.float32),
        face_counts=counts,
        face_indices=faces,
        time_codes=times,
        time_codes_per_second=float(stage.GetTimeCodesPerSecond()),
        up_axis=str(UsdGeom.GetStageUpAxis(stage)),
        meters_per_unit=float(UsdGeom.GetStageMetersPerUnit(stage)),
        name=Tf.MakeValidIdentifier(root.GetPrim().GetName()),
        source=where,
        mesh_path=str(prim.GetPath()),
    )
    return Decomposition(anim, skinning, Skeleton(names, parents, bind_world), None)


def mesh_influences(skinning_query, skel_query, vertex_count: int) -> tuple[np.ndarray, np.ndarray]:
    """A skinned mesh's influences as ``(indices, weights)`` [N, K] in the Skeleton's joint
    order (the mesh's own ``skel:joints`` remapped), each row's weights scaled to sum to one;
    a constant (one for the whole mesh) set of influences is repeated per vertex."""
    k = skinning_query.GetNumInfluencesPerComponent()
    indices, weights = skinning_query.ComputeJointInfluences()
    indices = np.asarray(indices, dtype=np.int32).reshape(-1, k)
    weights = np.asarray(weights, dtype=np.float64).reshape(-1, k)
    if indices.shape[0] == 1 and vertex_count != 1:
        # Constant interpolation: one set of influences for the whole mesh.
        indices = np.repeat(indices, vertex_count, axis=0)
        weights = np.repeat(weights, vertex_count, axis=0)
    mapper = skinning_query.GetJointMapper()
    if mapper and not mapper.IsIdentity():
        indices = _remap(indices, mapper, len(skel_query.GetJointOrder()))
    totals = weights.sum(axis=1, keepdims=True)
    weights = np.where(totals > 0, weights / np.where(totals > 0, totals, 1.0), weights)

    return indices, weights


def _remap(indices: np.ndarray, mapper, joint_count: int) -> np.ndarray:
    """Mesh-local joint indices (the mesh's own skel:joints order) to skeleton order.

    The binding's mapper carries skeleton-ordered data to the mesh's order, so
    remapping ``arange(joint_count)`` gives, per mesh joint, its skeleton index.
    """
    lookup = np.asarray(mapper.Remap(Vt.IntArray.FromNumpy(np.arange(joint_count, dtype=np.int32))), dtype=np.int32)
    return lookup[np.clip(indices, 0, max(lookup.size - 1, 0))]
