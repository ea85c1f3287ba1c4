"""The input of every solver: one mesh of fixed topology over many frames.

Arrays only (numpy); loaders in :mod:`warpskin.io` fill it, solvers read it.
Points are in world space, in the units of the source file, unless
``space_path`` names the prim whose space they are in (a production stage:
see :class:`MeshPart`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .errors import InputError
from .resources import cpu_threads, thread_map


@dataclass
class MeshPart:
    """One source mesh inside a :class:`MeshAnimation` that holds several, concatenated.

    Solvers see one mesh; writers split the result back with :meth:`vertices`.

    Attributes:
        path: the mesh's prim path in the source stage.
        vertex_start, vertex_count: its rows of ``rest`` / ``frames``.
        face_start, face_count: its entries of ``face_counts`` (its corners in
            ``face_indices`` are offset by ``vertex_start``).
        geom_bind: mesh-local rest points to the animation's space, shape
            [4, 4], column convention (the UsdSkel geomBindTransform).
    """

    path: str
    vertex_start: int
    vertex_count: int
    face_start: int
    face_count: int
    geom_bind: np.ndarray

    def vertices(self) -> slice:
        """Its rows in the concatenated arrays."""
        return slice(self.vertex_start, self.vertex_start + self.vertex_count)


@dataclass
class RigidPart:
    """A mesh whose points are static but whose transform (relative to the animation's space) moves.

    It is not given to the solver: one joint with weight 1 plays it exactly.

    Attributes:
        path: the mesh's prim path in the source stage.
        rest: its rest points in the animation's space, shape [vertex_count, 3], float64.
        transforms: its motion in that space, rest to frame t, shape [frame_count, 4, 4]
            (column convention: a skinning transform).
        geom_bind: mesh-local points to the animation's space at rest, shape [4, 4].
    """

    path: str
    rest: np.ndarray
    transforms: np.ndarray
    geom_bind: np.ndarray


@dataclass
class MeshAnimation:
    """An animated mesh of fixed topology.

    Attributes:
        rest: rest pose, shape [vertex_count, 3], float64.
        frames: example poses, shape [frame_count, vertex_count, 3], float32.
        face_counts: vertices per face, shape [face_count], int32 (any polygon size).
        face_indices: flattened polygon vertex indices, shape [sum(face_counts)], int32.
        time_codes: the time code of each frame, shape [frame_count], float64.
        time_codes_per_second: playback rate of the time codes.
        up_axis: "Y" or "Z".
        meters_per_unit: length of one unit in metres.
        name: a short name (used for prim names on output).
        source: where the animation was loaded from, for messages.
        mesh_path: the prim path of the mesh in the source stage, if any.
        clips: the takes the frames are made of, in order, when several inputs
            were joined (:func:`join_clips`); empty for one input.
        metadata: free-form notes (generators record their settings here).
        parts: the source meshes concatenated here (empty: one mesh, or a sequence).
        rigid_parts: rigidly moving meshes that ride along (not solved; see :class:`RigidPart`).
        space_path: the prim whose space ``rest`` and ``frames`` are in ("" = world).
        to_world: that space to world at each frame, shape [frame_count, 4, 4]
            (column convention); ``None`` = identity.
        rest_to_world: that space to world for the rest pose, shape [4, 4]
            (``None``: ``to_world[0]``, or identity).
        primvars: mesh primvars to write with the mesh (``"st"`` from an OBJ's
            ``vt``): name -> :class:`Primvar`.
    """

    rest: np.ndarray
    frames: np.ndarray
    face_counts: np.ndarray
    face_indices: np.ndarray
    time_codes: np.ndarray
    time_codes_per_second: float = 24.0
    up_axis: str = "Y"
    meters_per_unit: float = 0.01
    name: str = "mesh"
    source: str = ""
    mesh_path: str = ""
    metadata: dict = field(default_factory=dict)
    clips: list["Clip"] = field(default_factory=list)
    parts: list[MeshPart] = field(default_factory=list)
    rigid_parts: list[RigidPart] = field(default_factory=list)
    space_path: str = ""
    to_world: np.ndarray | None = None
    rest_to_world: np.ndarray | None = None
    primvars: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.rest = np.ascontiguousarray(self.rest, dtype=np.float64)
        self.frames = np.ascontiguousarray(self.frames, dtype=np.float32)
        self.face_counts = np.ascontiguousarray(self.face_counts, dtype=np.int32).reshape(-1)
        self.face_indices = np.ascontiguousarray(self.face_indices, dtype=np.int32).reshape(-1)
        self.time_codes = np.ascontiguousarray(self.time_codes, dtype=np.float64).reshape(-1)

    @property
    def vertex_count(self) -> int:
        return int(self.rest.shape[0])

    @property
    def frame_count(self) -> int:
        return int(self.frames.shape[0])

    @property
    def face_count(self) -> int:
        return int(self.face_counts.shape[0])

    def world_frames(self) -> np.ndarray:
        """The frames in world space (``frames`` itself when ``to_world`` is ``None``)."""
        return self.in_world(self.frames)

    def world_rest(self) -> np.ndarray:
        """The rest pose in world space (through ``rest_to_world``)."""
        m = self.rest_to_world if self.rest_to_world is not None else (
            self.to_world[0] if self.to_world is not None else None)
        if m is None:
            return self.rest
        return self.rest @ m[:3, :3].T + m[:3, 3]

    def in_world(self, poses: np.ndarray) -> np.ndarray:
        """Poses [frame_count, vertex_count, 3] of this animation's space taken to world space (float64)."""
        if self.to_world is None:
            return poses
        m = self.to_world
        return np.einsum("tij,tnj->tni", m[:, :3, :3], np.asarray(poses, np.float64)) + m[:, None, :3, 3]

    def bbox_diagonal(self) -> float:
        """Diagonal of the rest pose's axis-aligned bounding box (the E_RMS scale)."""
        if self.vertex_count == 0:
            return 0.0
        return float(np.linalg.norm(self.rest.max(axis=0) - self.rest.min(axis=0)))

    def refuse_frames(self, bad: np.ndarray) -> None:
        """Raise :class:`InputError` naming the first frame flagged in ``bad`` (bool [T]) as
        holding NaN or infinite points; nothing when none is."""
        if bad.any():
            first = int(np.argmax(bad))
            raise InputError(
                f"frame {first} (time code {self.time_codes[first]:g}) has NaN or infinite points",
                self.source or self.name,
            )

    def validate(self, frames: bool = True) -> "MeshAnimation":
        """Check shapes, finiteness and face indices; raise :class:`InputError` if unusable.

        ``frames=False`` leaves out the frames' finiteness (a pass over all of them), for a
        caller that checks them on the way to the device (:func:`warpskin.problem.upload`).
        """
        where = self.source or self.name
        if self.rest.ndim != 2 or self.rest.shape[1] != 3:
            raise InputError(f"rest points must have shape [N, 3], got {self.rest.shape}", where)
        if self.frames.ndim != 3 or self.frames.shape[2] != 3:
            raise InputError(f"frames must have shape [T, N, 3], got {self.frames.shape}", where)
        if self.vertex_count == 0:
            raise InputError("the mesh has no vertices", where)
        if self.frames.shape[1] != self.vertex_count:
            raise InputError(
                f"frames have {self.frames.shape[1]} points but the rest pose has {self.vertex_count}", where
            )
        if self.frame_count < 2:
            raise InputError(f"need at least 2 frames, found {self.frame_count}", where)
        if self.time_codes.shape[0] != self.frame_count:
            raise InputError("one time code per frame is required", where)
        if not np.isfinite(self.time_codes).all():
            raise InputError("a time code is NaN or infinite", where)
        rate = float(self.time_codes_per_second)
        if not 0.0 < rate < float("inf"):
            raise InputError(f"timeCodesPerSecond must be a positive number, got {rate:g}", where)
        if not np.isfinite(self.rest).all():
            raise InputError("the rest pose has NaN or infinite points", where)
        if frames:
            self.refuse_frames(~_finite_frames(self.frames.reshape(self.frame_count, -1)))
        if int(self.face_counts.sum()) != self.face_indices.shape[0]:
            raise InputError("face vertex counts do not add up to the number of face indices", where)
        if (self.face_counts < 3).any():
            raise InputError("a face has fewer than 3 vertices", where)
        if self.face_indices.size and (
            self.face_indices.min() < 0 or self.face_indices.max() >= self.vertex_count
        ):
            raise InputError(
                f"face indices out of range [0, {self.vertex_count}) "
                f"(found {int(self.face_indices.min())}..{int(self.face_indices.max())})",
                where,
            )
        if self.bbox_diagonal() <= 0.0:
            raise InputError("the rest pose has zero extent (all points coincide)", where)
        return self


@dataclass(frozen=True)
class Clip:
    """One take of a character among several joined into one animation.

    Attributes:
        name: a valid identifier, unique among the takes (the ``clip`` variant's name).
        start, stop: its frames in the joined animation, ``frames[start:stop]``;
            their time codes (the take's own timeline) are ``time_codes[start:stop]``.
        source: the file it came from.
    """

    name: str
    start: int
    stop: int
    source: str = ""


#: Rest poses of two takes of one character agree within this fraction of the rest diagonal.
REST_TOLERANCE = 1e-4


#: Fewest values a thread of the finiteness check gets (smaller inputs: one thread).
CHECK_BLOCK = 1 << 24


def _finite_frames(flat: np.ndarray) -> np.ndarray:
    """Per frame (row of ``flat``), whether all its values are finite.

    Per-frame max and min: NaN spreads through both, +inf shows in the max, -inf in
    the min. Exact, and about 3x faster than ``isfinite().all()`` (no mask as big as the
    frames). Blocks of frames go to the cores side by side (numpy's reductions release the
    GIL): two single passes over 11 GiB took 2.4 s of a 1M x 1000 solve on the H100's host.
    """
    def finite(rows: np.ndarray) -> np.ndarray:
        return np.isfinite(rows.max(axis=1)) & np.isfinite(rows.min(axis=1))

    workers = min(cpu_threads(), max(1, flat.size // CHECK_BLOCK), flat.shape[0])
    return np.concatenate(thread_map(finite, np.array_split(flat, workers), workers, "warpskin-check"))


def join_clips(takes: "list[MeshAnimation]", names: "list[str] | None" = None) -> MeshAnimation:
    """Several takes of one character as one animation: the frames of all, one after the other.

    The takes must share topology and rest pose (the first take's rest pose is
    kept); each keeps its own time codes, recorded with its frame range in
    :attr:`MeshAnimation.clips`. One set of weights fitted to the joined frames
    serves every take.

    Args:
        takes: the animations, in order (at least one).
        names: a name per take (made valid identifiers and unique); default
            the takes' own names.

    Raises:
        InputError: different vertex counts, faces or rest poses.
    """
    if not takes:
        raise InputError("no takes to join")
    if len(takes) == 1 and not names:
        return takes[0]
    first = takes[0]
    diagonal = first.bbox_diagonal()
    for take in takes[1:]:
        where = take.source or take.name
        if take.vertex_count != first.vertex_count:
            raise InputError(
                f"the takes differ: {take.vertex_count} vertices here, {first.vertex_count} in "
                f"{first.source or first.name}", where,
            )  # fmt: skip
        if not (np.array_equal(take.face_counts, first.face_counts)
                and np.array_equal(take.face_indices, first.face_indices)):  # fmt: skip
            raise InputError(f"the takes differ: the faces are not those of {first.source or first.name}", where)
        gap = float(np.abs(take.rest - first.rest).max()) if take.vertex_count else 0.0
        if gap > REST_TOLERANCE * max(diagonal, 1e-30):
            raise InputError(
                f"the takes differ: the rest pose is {gap:.3g} away from that of {first.source or first.name} "
                f"(more than {REST_TOLERANCE:g} of its diagonal); give takes of one character", where,
            )  # fmt: skip
        if [(q.path, q.vertex_count) for q in take.parts] != [(q.path, q.vertex_count) for q in first.parts] or [
                q.path for q in take.rigid_parts] != [q.path for q in first.rigid_parts]:  # fmt: skip
            raise InputError(
                f"the takes differ: their meshes are not those of {first.source or first.name} "
                f"({', '.join(q.path for q in first.parts + first.rigid_parts) or first.mesh_path})", where,
            )  # fmt: skip
        if take.space_path != first.space_path:
            raise InputError(f"the takes differ: the meshes' common prim is {take.space_path}, not "
                             f"{first.space_path}", where)  # fmt: skip
    labels = [identifier(n) for n in (names or [t.name for t in takes])]
    seen: dict[str, int] = {}
    unique = []
    for label in labels:
        count = seen.get(label, 0)
        seen[label] = count + 1
        unique.append(label if count == 0 else f"{label}_{count}")
    clips, start = [], 0
    for take, label in zip(takes, unique):
        clips.append(Clip(label, start, start + take.frame_count, take.source))
        start += take.frame_count
    # The first take's mesh, parts and spaces; every take's frames (and spaces over time).
    moving = [t.to_world for t in takes]
    to_world = None if all(m is None for m in moving) else np.concatenate(
        [np.broadcast_to(np.eye(4), (t.frame_count, 4, 4)) if m is None else m for t, m in zip(takes, moving)])
    # A rigid mesh moves in every take: its motion over every take's frames.
    rigid = [replace(part, transforms=np.concatenate([t.rigid_parts[r].transforms for t in takes]))
             for r, part in enumerate(first.rigid_parts)]  # fmt: skip
    return replace(first, frames=np.concatenate([t.frames for t in takes]),
                   time_codes=np.concatenate([t.time_codes for t in takes]), to_world=to_world,
                   metadata=dict(first.metadata), clips=clips, rigid_parts=rigid)  # fmt: skip


def as_animation(anim: "MeshAnimation | list[MeshAnimation]") -> MeshAnimation:
    """One animation, or several takes joined with :func:`join_clips` (what every solver takes)."""
    if isinstance(anim, MeshAnimation):
        return anim
    return join_clips(list(anim))


def identifier(text: str) -> str:
    """A valid USD identifier from any text: other characters become ``_``, a leading digit gets ``_``."""
    out = "".join(c if (c.isascii() and (c.isalnum() or c == "_")) else "_" for c in str(text)) or "clip"
    return f"_{out}" if out[0].isdigit() else out


@dataclass
class Primvar:
    """A mesh primvar carried from the input to the output (e.g. OBJ texture coordinates).

    Attributes:
        values: the values, shape [value_count, ...].
        indices: per-element indices into ``values`` (``None``: not indexed).
        interpolation: a UsdGeom interpolation token (``"faceVarying"``, ``"vertex"``, ...).
        type_name: the Sdf value type name (``"texCoord2f[]"``).
    """

    values: np.ndarray
    indices: np.ndarray | None = None
    interpolation: str = "faceVarying"
    type_name: str = "texCoord2f[]"


def vertex_adjacency(face_counts: np.ndarray, face_indices: np.ndarray, vertex_count: int):
    """One-ring neighbours of every vertex from polygon edges, in CSR form.

    Returns:
        (offsets, neighbours): offsets shape [vertex_count + 1], neighbours shape
        [offsets[-1]], both int32; vertex i's neighbours are
        ``neighbours[offsets[i]:offsets[i + 1]]``, sorted, without duplicates.
    """
    counts = np.asarray(face_counts, dtype=np.int64)
    idx = np.asarray(face_indices, dtype=np.int64)
    if idx.size == 0:
        return np.zeros(vertex_count + 1, np.int32), np.zeros(0, np.int32)
    starts = np.repeat(np.cumsum(counts) - counts, counts)
    position = np.arange(idx.size) - starts
    # Next vertex around each polygon: wrap the last corner back to the first.
    nxt = np.arange(idx.size) + 1
    last = position == np.repeat(counts, counts) - 1
    nxt[last] = starts[last]
    a, b = idx, idx[nxt]
    keep = a != b
    a, b = a[keep], b[keep]
    # One int64 key per directed edge, sorted by (from, to), duplicates dropped. A sort is
    # many times faster than np.unique(axis=0) on pairs, and than np.unique's hashing.
    keys = np.concatenate([a * vertex_count + b, b * vertex_count + a])
    keys.sort()
    if keys.size:
        keys = keys[np.concatenate([[True], keys[1:] != keys[:-1]])]
    source, target = np.divmod(keys, vertex_count)
    offsets = np.zeros(vertex_count + 1, np.int64)
    offsets[1:] = np.cumsum(np.bincount(source, minlength=vertex_count))
    return offsets.astype(np.int32), target.astype(np.int32)


def triangulate(face_counts: np.ndarray, face_indices: np.ndarray) -> np.ndarray:
    """Fan-triangulate polygons; returns triangles, shape [triangle_count, 3], int64."""
    counts = np.asarray(face_counts, dtype=np.int64)
    idx = np.asarray(face_indices, dtype=np.int64)
    starts = np.cumsum(counts) - counts
    tri_per_face = np.maximum(counts - 2, 0)
    face_of_tri = np.repeat(np.arange(counts.size), tri_per_face)
    k = np.arange(face_of_tri.size) - np.repeat(np.cumsum(tri_per_face) - tri_per_face, tri_per_face)
    base = starts[face_of_tri]
    return np.stack([idx[base], idx[base + k + 1], idx[base + k + 2]], axis=1)
