"""One entry point for every input warpskin reads: :func:`load_animation`."""

from __future__ import annotations

import glob
import os
from pathlib import Path

from ..animation import MeshAnimation
from ..errors import InputError
from .meshseq import MESH_EXTENSIONS

#: Single-file formats read by :func:`warpskin.io.usd_read.load_usd`.
USD_EXTENSIONS: tuple[str, ...] = (".usd", ".usda", ".usdc", ".usdz")


def load_animation(
    path: str | os.PathLike,
    mesh: str | None = None,
    rest_frame: int | None = None,
    *,
    fps: float = 24.0,
    scene: bool = False,
) -> MeshAnimation:
    """Load an animated mesh of fixed topology from a USD stage or a mesh sequence.

    What ``path`` is decides how it is read:

    * a ``.usd`` / ``.usda`` / ``.usdc`` / ``.usdz`` file: the UsdGeom.Mesh
      whose ``points`` are time-sampled, one frame per time sample, in world
      space; the rest pose is the mesh's default (unsampled) ``points`` if
      authored, else the first frame.
    * a folder, a glob pattern (``"frames/horse_*.obj"``) or an
      ``.obj`` / ``.ply`` / ``.off`` file: one frame per file in natural
      order (``frame2`` before ``frame10``), time codes 0..T-1 at ``fps``;
      the rest pose is the first frame.

    Args:
        path: the input (see above).
        mesh: USD only: prim path of the mesh, needed when the stage has
            several animated meshes (e.g. ``"/horse/mesh"``); with ``scene``
            one or several paths (default: every animated mesh).
        rest_frame: index of the frame to use as the rest pose instead.
        fps: mesh sequences only: frames per second (USD stages carry their own).
        scene: USD only: read the meshes for one shared skeleton in their
            SkelRoot's space, concatenated, as
            :func:`warpskin.io.usd_scene.load_scene` does (what ``decompose``
            reads); a lone mesh at the stage's root is read as without it.

    Returns:
        A validated :class:`~warpskin.animation.MeshAnimation`: rest
        [vertex_count, 3] float64, frames [frame_count, vertex_count, 3]
        float32, faces, time codes, rate, upAxis, metersPerUnit and a name.

    Raises:
        InputError: unsupported input, missing or unreadable file, no or
            several animated meshes, changing topology, fewer than 2 frames,
            NaN/inf points, face indices out of range.
        SolveError: the frames would not fit in the host memory available
            (checked before they are allocated).

    Example:
        >>> anim = warpskin.load_animation("horse_gallop.usdc")  # doctest: +SKIP
        >>> anim.vertex_count, anim.frame_count  # doctest: +SKIP
        (8431, 48)
    """
    text = os.fspath(path)
    source = Path(text)
    suffix = source.suffix.lower()
    if source.is_dir() or (not source.exists() and glob.has_magic(text)) or suffix in MESH_EXTENSIONS:
        if mesh is not None and (isinstance(mesh, str) or len(mesh)):
            raise InputError("`mesh` applies to USD stages only, not to mesh sequences", text)
        from .meshseq import load_mesh_sequence

        return load_mesh_sequence(text, rest_frame=rest_frame, fps=fps)
    if suffix in USD_EXTENSIONS:
        # Imported here so that mesh-sequence users never pay for pxr.
        if scene:
            from .usd_scene import load_scene

            return load_scene(text, meshes=mesh, rest_frame=rest_frame)
        from .usd_read import load_usd

        return load_usd(text, mesh=mesh, rest_frame=rest_frame)
    if not source.exists():
        raise InputError("file not found", text)
    raise InputError(
        f"unsupported input '{suffix or source.name}': expected a USD file (.usd, .usda, .usdc, .usdz), "
        "a folder or glob of .obj/.ply/.off frames",
        text,
    )
