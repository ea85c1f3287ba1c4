"""Reading a UsdSkel-skinned asset back as points: what any UsdSkel consumer sees.

:func:`bake_points` runs OpenUSD's reference skinning (``UsdSkel.BakeSkinning``)
on an in-memory copy of the stage, so the file is never touched.
"""

from __future__ import annotations

import os

import numpy as np
from pxr import Sdf, Tf, Usd, UsdGeom, UsdSkel

from ..errors import InputError


def bake_points(path: str | os.PathLike, times=None, mesh: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Skinned mesh points computed by ``UsdSkel.BakeSkinning``.

    Args:
        path: a stage with a mesh bound to a Skeleton with a SkelAnimation.
        times: time codes to return (default: every time code BakeSkinning wrote).
        mesh: prim path of the skinned mesh; default: the only skinned mesh.

    Returns:
        (time codes [T], points [T, N, 3] float64), in world space.
    """
    where = str(path)
    try:
        layer = Sdf.Layer.FindOrOpen(where)
    except Tf.ErrorException:
        layer = None
    if layer is None:
        raise InputError("cannot open the stage", where)
    copy = Sdf.Layer.CreateAnonymous(".usda")
    copy.TransferContent(layer)
    stage = Usd.Stage.Open(copy)
    prim = _skinned_mesh(stage, mesh, where)
    if not UsdSkel.BakeSkinning(stage.Traverse()):
        raise InputError("UsdSkel could not skin the stage", where)
    points = UsdGeom.Mesh(prim).GetPointsAttr()
    written = np.array(points.GetTimeSamples(), dtype=np.float64)
    codes = written if times is None else np.asarray(times, dtype=np.float64)
    missing = set(codes.tolist()) - set(written.tolist())
    if missing:
        raise InputError(f"no skinned points at time codes {sorted(missing)[:5]}", where)
    cache = UsdGeom.XformCache()
    out = []
    for t in codes:
        cache.SetTime(Usd.TimeCode(float(t)))
        local = np.asarray(points.Get(float(t)), dtype=np.float64)
        m = np.array(cache.GetLocalToWorldTransform(prim), dtype=np.float64)
        out.append(local @ m[:3, :3] + m[3, :3])
    return codes, np.stack(out)


def _skinned_mesh(stage: Usd.Stage, mesh: str | None, where: str) -> Usd.Prim:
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
        raise InputError(f"{len(found)} skinned meshes; name one with --mesh", where)
    return found[0]
