"""What a stage holds: meshes, counts, time codes, skeletons, skinning.

:func:`stage_info` gathers plain JSON-ready figures of a USD stage (read by
:func:`warpskin.io.usd_info.usd_stage_info`) or of an OBJ/PLY/OFF sequence
(read with :func:`warpskin.io.load_animation`); :func:`format_info` writes
them as a short readable summary. Nothing is skinned or solved, so it is
quick on large files. No pxr here: all reading is :mod:`warpskin.io`'s.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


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

    if Path(path).suffix.lower() in USD_EXTENSIONS:
        # Imported here so that mesh-sequence users never pay for pxr.
        from .io.usd_info import usd_stage_info

        return usd_stage_info(path)
    return _sequence_info(path, fps)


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
