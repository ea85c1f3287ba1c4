"""Mesh sequences: one OBJ / PLY / OFF file per frame, read with trimesh.

Every file must hold the same vertices in the same order with the same
triangles, so vertex i of one frame is vertex i of every other. trimesh is
imported inside :func:`load_mesh_sequence` only: it is slow to import and USD
users never need it.
"""

from __future__ import annotations

import glob
import os
import re
from pathlib import Path

import numpy as np

from ..animation import MeshAnimation, Primvar
from ..errors import InputError
from ..resources import check_host_bytes

#: File extensions read as mesh frames (lower case).
MESH_EXTENSIONS: tuple[str, ...] = (".obj", ".ply", ".off")

_DIGITS = re.compile(r"(\d+)")


def natural_key(text: str) -> tuple:
    """Sort key that orders numbers by value: "frame2" before "frame10".

    Args:
        text: a file name or path.

    Returns:
        A tuple alternating lower-cased text and integers.
    """
    parts = _DIGITS.split(text)
    # Text at even positions, digits at odd ones: tuples compare element-wise
    # without ever comparing a str with an int.
    return tuple(int(p) if i % 2 else p.lower() for i, p in enumerate(parts))


def sequence_files(source: str | os.PathLike) -> list[Path]:
    """The frame files of a sequence, in natural order.

    Args:
        source: a folder (every .obj/.ply/.off file in it), a glob pattern
            (``"frames/horse_*.obj"``) or a single file.

    Returns:
        The files, sorted by :func:`natural_key` of their path.

    Raises:
        InputError: no matching mesh files.
    """
    text = os.fspath(source)
    folder = Path(text)
    if folder.is_dir():
        found = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in MESH_EXTENSIONS]
        if not found:
            raise InputError(f"no {'/'.join(e[1:].upper() for e in MESH_EXTENSIONS)} files in the folder", text)
    else:
        # A literal file name may contain glob characters ("[1].obj"): try it as is first.
        candidates = [folder] if folder.is_file() else [Path(p) for p in glob.glob(text)]
        found = [p for p in candidates if p.is_file() and p.suffix.lower() in MESH_EXTENSIONS]
        if not found:
            what = "file not found" if not glob.has_magic(text) else "no OBJ/PLY/OFF files match the pattern"
            raise InputError(what, text)
    return sorted(found, key=lambda p: natural_key(str(p)))


def load_mesh_sequence(
    source: str | os.PathLike, rest_frame: int | None = None, fps: float = 24.0
) -> MeshAnimation:
    """Load one mesh per file as the frames of an animation.

    Args:
        source: a folder, a glob pattern or a file (see :func:`sequence_files`).
        rest_frame: index of the frame used as rest pose (default: the first).
        fps: playback rate; time codes are 0..frame_count-1.

    Returns:
        A validated :class:`MeshAnimation` with triangle faces (trimesh
        triangulates polygons), frames in natural file order, upAxis Y and
        metersPerUnit 0.01 (these formats carry neither).

    Raises:
        InputError: no files, an unreadable file, or a file whose vertex
            count or faces differ from the first file's (named in the message).
        SolveError: the frames would not fit in the host memory available.
    """
    import trimesh  # lazy: ~0.5 s to import, and only sequences need it

    files = sequence_files(source)
    count = len(files)
    rest_index = 0 if rest_frame is None else int(rest_frame)
    if not 0 <= rest_index < count:
        raise InputError(
            f"rest frame {rest_index} is out of range: the sequence has frames 0..{count - 1}", os.fspath(source)
        )
    frames: np.ndarray | None = None
    first_faces = rest = np.zeros((0, 3))
    for f, file in enumerate(files):
        vertices, faces = _read_mesh(trimesh, file)
        if frames is None:
            what = f"reading {count} frames of {vertices.shape[0]} points"
            check_host_bytes(12 * count * vertices.shape[0], what, os.fspath(source))
            frames = np.empty((count, vertices.shape[0], 3), dtype=np.float32)
            first_faces = faces
        elif vertices.shape[0] != frames.shape[1]:
            raise InputError(
                f"{vertices.shape[0]} vertices but {files[0].name} has {frames.shape[1]}: "
                "every frame needs the same vertices",
                str(file),
            )
        elif not np.array_equal(faces, first_faces):
            raise InputError(
                f"the faces differ from those of {files[0].name}: every frame needs the same topology", str(file)
            )
        frames[f] = vertices
        if f == rest_index:
            rest = vertices  # float64 as read, not the float32 frame copy
    assert frames is not None
    anim = MeshAnimation(
        rest=rest,
        frames=frames,
        face_counts=np.full(first_faces.shape[0], 3, dtype=np.int32),
        face_indices=first_faces.reshape(-1),
        time_codes=np.arange(count, dtype=np.float64),
        time_codes_per_second=float(fps),
        name=_sequence_name(source, files),
        source=os.fspath(source),
    )
    if files[rest_index].suffix.lower() == ".obj":
        st = obj_texture_coordinates(files[rest_index], first_faces)
        if st is not None:
            anim.primvars["st"] = st
    return anim.validate()


def obj_texture_coordinates(file: Path, faces: np.ndarray) -> Primvar | None:
    """An OBJ's ``vt`` coordinates as a faceVarying, indexed ``st`` primvar, or ``None``.

    Read from the file's own ``f v/vt`` corners, which must be the
    triangles trimesh read, corner for corner (``None`` when the file has no
    ``vt``, a corner lacks one, or the faces are not those triangles, e.g.
    polygons that trimesh split).

    Args:
        file: the OBJ file.
        faces: the triangles read from it, shape [face_count, 3].
    """
    uvs: list[tuple[float, float]] = []
    corners: list[tuple[int, int]] = []
    vertex_count = 0
    try:
        with open(file, encoding="utf-8", errors="replace") as handle:
            for line in handle:
                parts = line.split()
                if not parts:
                    continue
                if parts[0] == "v":
                    vertex_count += 1
                elif parts[0] == "vt" and len(parts) >= 3:
                    uvs.append((float(parts[1]), float(parts[2])))
                elif parts[0] == "f":
                    if len(parts) != 4:
                        return None
                    for token in parts[1:]:
                        fields = token.split("/")
                        if len(fields) < 2 or not fields[1]:
                            return None
                        v, t = int(fields[0]), int(fields[1])
                        corners.append((v - 1 if v > 0 else vertex_count + v, t - 1 if t > 0 else len(uvs) + t))
    except (OSError, ValueError):
        return None
    if not uvs or len(corners) != faces.size:
        return None
    corner = np.asarray(corners, dtype=np.int64)
    if not np.array_equal(corner[:, 0], faces.reshape(-1)) or corner[:, 1].min() < 0 or corner[:, 1].max() >= len(uvs):
        return None
    return Primvar(np.asarray(uvs, np.float32), corner[:, 1].astype(np.int32), "faceVarying", "texCoord2f[]")


def _read_mesh(trimesh, file: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices [N, 3] float64 and triangles [F, 3] int32 of one file, in file order."""
    try:
        # process=False + maintain_order=True: no merging or reordering of
        # vertices, so frames line up vertex for vertex.
        mesh = trimesh.load(str(file), process=False, maintain_order=True, force="mesh")
    except Exception as exc:  # trimesh raises many types for a bad file
        raise InputError(f"cannot read the mesh: {exc}".splitlines()[0], str(file)) from None
    try:
        vertices = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64)
        faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int32)
    except (TypeError, ValueError) as exc:
        raise InputError(f"cannot read the mesh: {exc}".splitlines()[0], str(file)) from None
    if vertices.size == 0:
        raise InputError("the file holds no vertices", str(file))
    # "v 1 2" lines give trimesh 2-column vertices: refuse them, never reshape them into other points.
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise InputError(f"vertices need 3 coordinates, found an array of shape {vertices.shape}", str(file))
    if faces.size and (faces.ndim != 2 or faces.shape[1] != 3):
        raise InputError(f"faces need 3 vertex indices, found an array of shape {faces.shape}", str(file))
    return vertices, faces.reshape(-1, 3)


def _sequence_name(source: str | os.PathLike, files: list[Path]) -> str:
    """A short name: the folder's name, or the files' stem without the frame number."""
    folder = Path(os.fspath(source))
    name = ""
    if not folder.is_dir():
        name = re.sub(r"[\d_.\-\s]+$", "", files[0].stem)
        folder = files[0].parent
    name = name or folder.resolve().name
    # A valid USD identifier, as writers use it as a prim name.
    name = re.sub(r"\W", "_", name, flags=re.ASCII) or "mesh"
    return f"_{name}" if name[0].isdigit() else name
