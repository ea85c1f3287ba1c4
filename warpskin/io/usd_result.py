"""The whole result in one in-memory stage, then one file: :func:`write_usd`.

:func:`author_skinned_stage` is what every writer of a decomposition calls:
one rig and its animation (:func:`warpskin.io.usd_write.author_rig`), several
takes as a ``clip`` variant set (:mod:`warpskin.io.clips`), corrective shapes
as BlendShapes (:mod:`warpskin.io.blendshapes`).
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

from pxr import Usd

from ..model import Decomposition
from .atomic import check_output_path
from .blendshapes import author_correctives
from .clips import author_clips
from .usd_write import author_rig, export_stage


def author_skinned_stage(result: Decomposition) -> tuple[Usd.Stage, Usd.Prim]:
    """A decomposition as UsdSkel in a new in-memory stage: (the stage, its skinned mesh prim).

    The layout is :func:`~warpskin.io.usd_write.author_rig`'s, with one
    SkelAnimation per take and a ``clip`` variant set when the animation
    joins several, and the corrective BlendShapes when the result has them.
    """
    if getattr(result, "correctives", None) is not None:
        stage, mesh = author_skinned_stage(replace(result, correctives=None))
        author_correctives(stage, mesh, result)
        return stage, mesh
    if result.animation.clips:
        return author_clips(result)
    return author_rig(result)


def write_usd(result: Decomposition, path: str | os.PathLike) -> Path:
    """Write a decomposition as a UsdSkel stage, atomically.

    The output path is checked first, then the stage is authored in memory
    (:func:`author_skinned_stage`; the layout is documented at
    :func:`~warpskin.io.usd_write.author_rig`) and exported
    once.

    Args:
        result: the model, its skeleton and the animation it was fitted to.
        path: a ``.usd``, ``.usda`` or ``.usdc`` file; not the input file.

    Returns:
        The path written.

    Raises:
        OutputError: bad output path (checked before any work) or the write failed.
        SolveError: NaN or infinite weights or transforms (nothing is written).
        ValueError: inconsistent shapes, joints not parents-first, or bone
            transforms that translate/rotate/scale cannot express (shear,
            reflection).
    """
    out = check_output_path(path, inputs=(result.animation.source,))
    stage, _ = author_skinned_stage(result)
    export_stage(stage, out)
    return out
