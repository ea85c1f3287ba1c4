"""What a stage holds: meshes, counts, time codes, skeletons, skinning (pxr only).

:func:`stage_info` gathers plain JSON-ready figures of a USD stage (or of an
OBJ/PLY/OFF sequence, read with :func:`warpskin.io.load_animation`);
:func:`format_info` writes them as a short readable summary. Nothing is
skinned or solved, so it is quick on large files.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .errors import InputError


def stage_info(path: str | os.PathLike, *, fps: float = 24.0) -> dict:
    """Figures of a stage, as plain values.

    Args:
        path: a USD stage (``.usd``, ``.usda``, ``.usdc``, ``.usdz``), or a
            folder / glob / file of ``.obj``/``.ply``/``.off`` frames.
        fps: frame rate of a mesh sequence.

    Returns:
        A dict with ``file``, ``format``, ``bytes``, stage metadata
        (``default_prim``, ``up_axis``, ``meters_per_unit``,
        ``time_codes_per_second``, ``start_time_code``, ``end_time_code``),
        ``meshes`` (per mesh: ``path``, ``vertices``, ``faces``,
        ``triangles``, ``face_sizes``, ``time_samples``, ``first_time_code``,
        ``last_time_code``, ``bbox_diagonal``, ``skeleton``,
        ``influences_per_vertex``, ``influences_used``), ``skeletons`` (per
        skeleton: ``path``, ``joints``, ``roots``, ``depth``, ``animation``,
        ``animation_time_samples``) and ``warpskin`` (the report figures a
        warpskin SkelRoot carries; empty otherwise).

    Raises:
        InputError: missing or unreadable file, unsupported format.
    """
    from .io.load import USD_EXTENSIONS

    file = Path(path)
    if file.suffix.lower() in USD_EXTENSIONS:
        return _usd_info(file)
    return _sequence_info(path, fps)


# ------------------------------------------------------------------------ USD


def _usd_info(file: Path) -> dict:
    from pxr import Tf, Usd, UsdGeom, UsdSkel

    from .io.usd import _open_stage

    stage = _open_stage(file)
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
        raise InputError(f"cannot read the stage: {str(exc).strip().splitlines()[-1]}", str(file)) from None
    return info


def _skin_bindings(stage) -> dict:
    """Mesh prim path -> (skeleton prim, skinning query) for every mesh UsdSkel will skin."""
    from pxr import Usd, UsdGeom, UsdSkel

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


def _mesh_info(prim, binding) -> dict:
    from pxr import Usd, UsdGeom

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


def _skeleton_info(prim) -> dict:
    from pxr import UsdSkel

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


def _warpskin_report(prims) -> dict:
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


# ------------------------------------------------------------ mesh sequences


def _sequence_info(path, fps: float) -> dict:
    from .io import load_animation

    anim = load_animation(path, fps=fps)
    counts = anim.face_counts.astype(np.int64)
    sizes = np.bincount(counts) if counts.size else np.zeros(0, np.int64)
    return {
        "file": str(path),
        "format": "mesh sequence",
        "bytes": None,
        "default_prim": None,
        "up_axis": anim.up_axis,
        "meters_per_unit": anim.meters_per_unit,
        "time_codes_per_second": anim.time_codes_per_second,
        "start_time_code": float(anim.time_codes[0]),
        "end_time_code": float(anim.time_codes[-1]),
        "meshes": [
            {
                "path": anim.name,
                "vertices": anim.vertex_count,
                "faces": anim.face_count,
                "triangles": int(np.maximum(counts - 2, 0).sum()),
                "face_sizes": {str(k): int(n) for k, n in enumerate(sizes) if n},
                "time_samples": anim.frame_count,
                "first_time_code": float(anim.time_codes[0]),
                "last_time_code": float(anim.time_codes[-1]),
                "bbox_diagonal": anim.bbox_diagonal(),
                "skeleton": None,
                "influences_per_vertex": None,
                "influences_used": None,
                "skinning_interpolation": None,
            }
        ],
        "skeletons": [],
        "warpskin": {},
    }


# ------------------------------------------------------------------ summary


def _size_text(count: int | None) -> str:
    if count is None:
        return ""
    for unit, step in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if count >= step:
            return f", {count / step:.1f} {unit}"
    return f", {count} bytes"


def _faces_text(mesh: dict) -> str:
    names = {"3": "triangles", "4": "quads"}
    parts = [f"{n} {names.get(k, k + '-gons')}" for k, n in mesh["face_sizes"].items()]
    if len(parts) > 3:
        parts = parts[:3] + ["..."]
    return f"{mesh['faces']} faces" + (f" ({', '.join(parts)})" if parts else "")


def _range(first, last, count, skinned: bool) -> str:
    if not count:
        return "rest points only (the skeleton moves them)" if skinned else "static"
    return f"animated, {count} time sample{'s' if count != 1 else ''} ({first:g}..{last:g})"


def format_info(info: dict) -> str:
    """A readable summary of :func:`stage_info`'s figures (a few lines, no trailing newline)."""
    lines = [f"{info['file']} ({info['format']}{_size_text(info.get('bytes'))})"]
    stage = [
        f"up axis {info['up_axis']}",
        f"{info['meters_per_unit']:g} m per unit",
        f"{info['time_codes_per_second']:g} time codes per second",
    ]
    if info.get("start_time_code") is not None:
        stage.append(f"time codes {info['start_time_code']:g}..{info['end_time_code']:g}")
    if info.get("default_prim"):
        stage.insert(0, f"defaultPrim {info['default_prim']}")
    lines.append("  stage: " + ", ".join(stage))
    meshes = info["meshes"]
    if not meshes:
        lines.append("  no meshes")
    for mesh in meshes:
        text = (
            f"  mesh {mesh['path']}: {mesh['vertices']} vertices, {_faces_text(mesh)}, "
            f"{_range(mesh['first_time_code'], mesh['last_time_code'], mesh['time_samples'], bool(mesh['skeleton']))}, "
            f"bbox diagonal {mesh['bbox_diagonal']:.4g}"
        )
        lines.append(text)
        if mesh["skeleton"]:
            used = mesh["influences_used"]
            used_text = f" ({used['max']} used at most, {used['mean']:.2f} on average)" if used else ""
            lines.append(
                f"    skinned by {mesh['skeleton']}: {mesh['influences_per_vertex']} influences per "
                f"{'vertex' if mesh['skinning_interpolation'] == 'vertex' else 'mesh (constant)'}{used_text}"
            )
    for skel in info["skeletons"]:
        shape = "no hierarchy (free joints)" if skel["roots"] == skel["joints"] else (
            f"{skel['roots']} root{'s' if skel['roots'] != 1 else ''}, depth {skel['depth']}"
        )
        anim = (
            f"animation {skel['animation']} ({skel['animation_time_samples']} time samples)"
            if skel["animation"]
            else "no animation"
        )
        names = skel["joint_names"]
        shown = ", ".join(names[:6]) + (", ..." if len(names) > 6 else "")
        lines.append(f"  skeleton {skel['path']}: {skel['joints']} joints ({shown}), {shape}; {anim}")
    if info.get("warpskin"):
        figures = ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in info["warpskin"].items())
        lines.append(f"  warpskin report: {figures}")
    return "\n".join(lines)
