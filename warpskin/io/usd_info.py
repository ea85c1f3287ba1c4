"""What a USD stage holds, as plain figures: meshes, time codes, skeletons, skinning.

:func:`usd_stage_info` reads a stage without skinning or solving anything
(so it is quick on large files); :mod:`warpskin.info` dispatches to it and
writes the figures as text. Skin bindings are resolved through
``UsdSkel.Cache``, so an inherited ``skel:skeleton`` counts.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from pxr import Tf, Usd, UsdGeom, UsdSkel

from ..errors import InputError
from .usd_common import tf_message
from .usd_read import open_stage


def usd_stage_info(path: str | os.PathLike) -> dict:
    """Figures of a USD stage, as plain JSON-ready values (see :func:`warpskin.info.stage_info`).

    Raises:
        InputError: missing, empty or unreadable file.
    """
    file = Path(path)
    stage = open_stage(file)
    try:
        default = stage.GetDefaultPrim()
        info = {
            "file": str(file),
            "format": file.suffix.lower().lstrip("."),
            "bytes": file.stat().st_size,
            "default_prim": str(default.GetPath()) if default else None,
            "up_axis": str(UsdGeom.GetStageUpAxis(stage)),
            "meters_per_unit": float(UsdGeom.GetStageMetersPerUnit(stage)),
            "time_codes_per_second": float(stage.GetTimeCodesPerSecond()),
            "start_time_code": float(stage.GetStartTimeCode()) if stage.HasAuthoredTimeCodeRange() else None,
            "end_time_code": float(stage.GetEndTimeCode()) if stage.HasAuthoredTimeCodeRange() else None,
        }
        skinned = _skin_bindings(stage)
        prims = list(stage.Traverse(Usd.TraverseInstanceProxies()))
        info["meshes"] = [_mesh_info(p, skinned.get(p.GetPath())) for p in prims if p.IsA(UsdGeom.Mesh)]
        info["skeletons"] = [_skeleton_info(p) for p in prims if p.IsA(UsdSkel.Skeleton)]
        info["warpskin"] = _warpskin_report(prims)
    except Tf.ErrorException as exc:
        raise InputError(f"cannot read the stage: {tf_message(exc)}", str(file)) from None
    return info


def _skin_bindings(stage: Usd.Stage) -> dict:
    """Mesh prim path -> (skeleton prim, skinning query) for every mesh UsdSkel will skin."""
    found = {}
    cache = UsdSkel.Cache()
    for root in (p for p in stage.Traverse(Usd.TraverseInstanceProxies()) if p.IsA(UsdSkel.Root)):
        skel_root = UsdSkel.Root(root)
        cache.Populate(skel_root, Usd.PrimDefaultPredicate)
        for binding in cache.ComputeSkelBindings(skel_root, Usd.PrimDefaultPredicate):
            for target in binding.GetSkinningTargets():
                if target.GetPrim().IsA(UsdGeom.Mesh):
                    found[target.GetPrim().GetPath()] = (binding.GetSkeleton().GetPrim(), target)
    return found


def _mesh_info(prim: Usd.Prim, binding) -> dict:
    """One mesh's figures; ``binding`` is its (skeleton prim, skinning query) or None."""
    geom = UsdGeom.Mesh(prim)
    points_attr = geom.GetPointsAttr()
    samples = points_attr.GetTimeSamples()
    points = points_attr.Get(Usd.TimeCode.Default())
    if points is None and samples:
        points = points_attr.Get(Usd.TimeCode(samples[0]))
    p = np.asarray(points if points is not None else [], dtype=np.float64).reshape(-1, 3)
    counts = np.asarray(geom.GetFaceVertexCountsAttr().Get() or [], dtype=np.int64)
    sizes = np.bincount(counts) if counts.size else np.zeros(0, np.int64)
    info = {
        "path": str(prim.GetPath()),
        "vertices": int(p.shape[0]),
        "faces": int(counts.size),
        "triangles": int(np.maximum(counts - 2, 0).sum()),
        "face_sizes": {str(k): int(n) for k, n in enumerate(sizes) if n},
        "time_samples": len(samples),
        "first_time_code": float(samples[0]) if samples else None,
        "last_time_code": float(samples[-1]) if samples else None,
        "bbox_diagonal": float(np.linalg.norm(p.max(axis=0) - p.min(axis=0))) if p.size else 0.0,
        "skeleton": None,
        "influences_per_vertex": None,
        "influences_used": None,
        "skinning_interpolation": None,
    }
    if binding is not None:
        skeleton, query = binding
        k = int(query.GetNumInfluencesPerComponent())
        info["skeleton"] = str(skeleton.GetPath())
        info["influences_per_vertex"] = k
        info["skinning_interpolation"] = str(query.GetInterpolation())
        influences = query.ComputeJointInfluences()
        if influences:
            weights = np.asarray(influences[1], dtype=np.float64).reshape(-1, max(k, 1))
            used = (weights > 0).sum(axis=1) if weights.size else np.zeros(1)
            info["influences_used"] = {"max": int(used.max()), "mean": float(used.mean())}
    return info


def _skeleton_info(prim: Usd.Prim) -> dict:
    """One Skeleton's figures: joints, roots, depth, its animation."""
    skel = UsdSkel.Skeleton(prim)
    query = UsdSkel.Cache().GetSkelQuery(skel)
    joints = list(skel.GetJointsAttr().Get() or [])
    parents = np.asarray(query.GetTopology().GetParentIndices(), dtype=np.int64) if query else np.full(len(joints), -1)
    depth = np.zeros(len(parents), np.int64)
    for j, parent in enumerate(parents):  # UsdSkel orders parents before children
        depth[j] = depth[parent] + 1 if 0 <= parent < j else 1
    anim_query = query.GetAnimQuery() if query else None
    return {
        "path": str(prim.GetPath()),
        "joints": len(joints),
        "roots": int((parents < 0).sum()),
        "depth": int(depth.max()) if depth.size else 0,
        "joint_names": [str(j).rsplit("/", 1)[-1] for j in joints],
        "animation": str(anim_query.GetPrim().GetPath()) if anim_query else None,
        "animation_time_samples": len(anim_query.GetJointTransformTimeSamples()) if anim_query else 0,
    }


def _warpskin_report(prims: list[Usd.Prim]) -> dict:
    """``warpskin:*`` attributes (the report figures warpskin writes on its SkelRoot)."""
    report = {}
    for prim in prims:
        for attr in prim.GetAttributes():
            name = attr.GetName()
            if name.startswith("warpskin:") and attr.HasAuthoredValue():
                value = attr.Get()
                if isinstance(value, (bool, int, float, str)):
                    report[name.split(":", 1)[1]] = value
                elif value is not None and not hasattr(value, "__len__"):
                    report[name.split(":", 1)[1]] = str(value)
    return report
