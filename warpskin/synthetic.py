"""Procedural animated meshes made from a known linear blend skinning rig.

Every generator returns ``(animation, skinning, skeleton)``: the
:class:`~warpskin.animation.MeshAnimation` to decompose and the ground-truth
rig that produced it, so solvers and tests can be checked against the truth.

Contract of every generator:
    * ``animation.frames`` equals ``skinning.skin()`` up to float32 rounding;
      ``animation.rest`` (= ``skinning.rest``) is the un-deformed shape and is
      not one of the frames; frame 0 differs from the rest pose.
    * Weights are non-negative, rows sum to one, at most K nonzeros per vertex
      (slots sorted by decreasing weight, unused slots have weight 0).
    * ``skeleton`` has real parents (parents before children) and bind
      transforms at the joints; joint j's world transform at frame t is
      ``skinning.transforms[t, j] @ skeleton.bind_transforms[j]``.
    * Deterministic for a seed: the seed picks the motion (amplitudes,
      phases, axes) and, for :func:`articulated`, the bone tree too.
    * ``time_codes`` are 0..T-1 at 24 per second, ``up_axis`` is "Y".

Numpy only (no Warp): these are references, not solvers.
"""

from __future__ import annotations

import numpy as np

from .animation import MeshAnimation
from .model import Skeleton, Skinning

__all__ = ["tube", "creature", "articulated"]

_FPS = 24.0
# (frame, vertex) pairs per block when the frames are skinned: bounds the
# float64 scratch to 3 * 8 * _BLOCK bytes (6 MB, cache-sized) whatever N and T are.
_BLOCK = 1 << 18


# --------------------------------------------------------------------------
# small transform helpers (column vectors, 4x4)


def _translation(offset: np.ndarray) -> np.ndarray:
    """Translation matrices; offset shape [..., 3] -> [..., 4, 4]."""
    offset = np.asarray(offset, dtype=np.float64)
    m = np.zeros(offset.shape[:-1] + (4, 4))
    m[..., [0, 1, 2, 3], [0, 1, 2, 3]] = 1.0
    m[..., :3, 3] = offset
    return m


def _rotation(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotations about a unit axis (Rodrigues), as 4x4.

    Args:
        axis: unit axis, shape [3] or [T, 3].
        angle: angle in radians, shape [T].

    Returns:
        shape [T, 4, 4].
    """
    angle = np.asarray(angle, dtype=np.float64).reshape(-1)
    axis = np.broadcast_to(np.asarray(axis, dtype=np.float64), angle.shape + (3,))
    x, y, z = axis[:, 0], axis[:, 1], axis[:, 2]
    c, s = np.cos(angle), np.sin(angle)
    C = 1.0 - c
    m = np.zeros(angle.shape + (4, 4))
    m[:, 0, 0] = c + x * x * C
    m[:, 0, 1] = x * y * C - z * s
    m[:, 0, 2] = x * z * C + y * s
    m[:, 1, 0] = y * x * C + z * s
    m[:, 1, 1] = c + y * y * C
    m[:, 1, 2] = y * z * C - x * s
    m[:, 2, 0] = z * x * C - y * s
    m[:, 2, 1] = z * y * C + x * s
    m[:, 2, 2] = c + z * z * C
    m[:, 3, 3] = 1.0
    return m


def _frame_from_direction(direction: np.ndarray) -> np.ndarray:
    """A rotation (3x3, det +1) whose first column is the unit ``direction``."""
    x = direction / np.linalg.norm(direction)
    helper = np.array([0.0, 1.0, 0.0]) if abs(x[1]) < 0.9 else np.array([0.0, 0.0, 1.0])
    z = np.cross(x, helper)
    z /= np.linalg.norm(z)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def _forward_kinematics(
    parents: np.ndarray, bind: np.ndarray, local: np.ndarray, root_offset: np.ndarray
) -> np.ndarray:
    """Skinning transforms of an animated joint tree.

    Joint j's world transform at frame t is
    ``W[t, j] = W[t, parent] @ inv(bind[parent]) @ bind[j] @ local[t, j]``
    (roots: ``translate(root_offset[t]) @ bind[j] @ local[t, j]``), i.e. each
    joint rotates about its own origin in its bind frame.

    Args:
        parents: shape [B], parents before children, -1 for roots.
        bind: joint world transforms in the rest pose, shape [B, 4, 4].
        local: joint-local animation transforms, shape [T, B, 4, 4].
        root_offset: world translation added to the roots, shape [T, 3].

    Returns:
        skinning transforms ``W[t, j] @ inv(bind[j])``, shape [T, B, 4, 4].
    """
    frame_count, bone_count = local.shape[:2]
    inv_bind = np.linalg.inv(bind)
    world = np.empty((frame_count, bone_count, 4, 4))
    for j in range(bone_count):
        p = int(parents[j])
        if p < 0:
            world[:, j] = _translation(root_offset) @ bind[j] @ local[:, j]
        else:
            world[:, j] = world[:, p] @ (inv_bind[p] @ bind[j]) @ local[:, j]
    return world @ inv_bind[None]


# --------------------------------------------------------------------------
# weights and skinning


def _smooth_falloff(distance: np.ndarray, width: float) -> np.ndarray:
    """1 at distance 0, 0 from ``width`` on, smoothstep (C1) in between."""
    x = np.clip(1.0 - np.asarray(distance) / width, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _interval_weights(s: np.ndarray, starts: np.ndarray, ends: np.ndarray, width: float) -> np.ndarray:
    """Raw weights of intervals along an axis: ``falloff(distance from s to [start, end])``.

    Args:
        s: axial coordinate of each vertex, shape [n].
        starts, ends: the intervals (may be infinite), shape [C].

    Returns:
        unnormalised weights, shape [n, C] (1 inside an interval).
    """
    s = s[:, None]
    distance = np.maximum(np.maximum(starts[None] - s, s - ends[None]), 0.0)
    return _smooth_falloff(distance, width)


def _sparsify(raw: np.ndarray, max_influences: int) -> tuple[np.ndarray, np.ndarray]:
    """Keep the K largest weights of each row, renormalised, largest first.

    Args:
        raw: non-negative weights, shape [n, C], every row with a positive entry.

    Returns:
        (columns, weights), both shape [n, K]; columns int64; when C < K the
        extra slots repeat the first column with weight 0.
    """
    n, c = raw.shape
    k = min(max_influences, c)
    order = np.argsort(-raw, axis=1, kind="stable")[:, :k]
    weights = np.take_along_axis(raw, order, axis=1)
    weights = weights / weights.sum(axis=1, keepdims=True)
    if k < max_influences:
        pad = max_influences - k
        order = np.concatenate([order, np.repeat(order[:, :1], pad, axis=1)], axis=1)
        weights = np.concatenate([weights, np.zeros((n, pad))], axis=1)
    return order, weights


def _skin_float32(rest: np.ndarray, indices: np.ndarray, weights: np.ndarray, transforms: np.ndarray) -> np.ndarray:
    """Linear blend skinning into float32 frames without [T, N, B] or [T, N, 3, 4] scratch.

    Bone by bone: the vertices a bone influences are cut into contiguous runs
    (slices of the output), each run into blocks of at most ``_BLOCK`` (frame,
    vertex) pairs, and one batched product ``[n, 4] @ [T, 4, 3]`` per block
    (rest points pre-scaled by the weight, float64) gives the bone's
    contribution, added into the float32 output.

    Args:
        rest: shape [N, 3]; indices, weights: shape [N, K]; transforms: [T, B, 4, 4].

    Returns:
        frames, shape [T, N, 3], float32.
    """
    vertex_count, k = indices.shape
    frame_count, bone_count = transforms.shape[:2]
    out = np.zeros((frame_count, vertex_count, 3), dtype=np.float32)
    rest_h = np.concatenate([np.asarray(rest, np.float64), np.ones((vertex_count, 1))], axis=1)
    flat_bone = np.asarray(indices).reshape(-1)
    flat_weight = np.asarray(weights, np.float64).reshape(-1)
    used = np.flatnonzero(flat_weight > 0.0)
    order = used[np.argsort(flat_bone[used], kind="stable")]  # entries by bone, then by vertex
    bounds = np.searchsorted(flat_bone[order], np.arange(bone_count + 1))
    block = max(16, _BLOCK // max(frame_count, 1))
    for j in range(bone_count):
        entries = order[bounds[j] : bounds[j + 1]]
        if entries.size == 0:
            continue
        verts = entries // k
        w = flat_weight[entries]
        if verts.size > 1 and not (np.diff(verts) > 0).all():  # a bone in two slots of a vertex
            verts, first = np.unique(verts, return_index=True)
            w = np.add.reduceat(w, first)
        m = np.ascontiguousarray(transforms[:, j, :3, :].transpose(0, 2, 1))  # [T, 4, 3]: row vectors
        breaks = np.concatenate([[0], np.flatnonzero(np.diff(verts) != 1) + 1, [verts.size]])
        for r0, r1 in zip(breaks[:-1], breaks[1:]):
            for b0 in range(int(r0), int(r1), block):
                b1 = min(int(r1), b0 + block)
                v0, v1 = int(verts[b0]), int(verts[b0]) + b1 - b0
                out[:, v0:v1] += (rest_h[v0:v1] * w[b0:b1, None]) @ m
    return out


def _package(
    name: str,
    rest: np.ndarray,
    face_counts: np.ndarray,
    face_indices: np.ndarray,
    indices: np.ndarray,
    weights: np.ndarray,
    transforms: np.ndarray,
    skeleton: Skeleton,
    meters_per_unit: float,
    metadata: dict,
) -> tuple[MeshAnimation, Skinning, Skeleton]:
    skinning = Skinning(
        rest=np.ascontiguousarray(rest, np.float64),
        indices=np.ascontiguousarray(indices, np.int32),
        weights=np.ascontiguousarray(weights, np.float64),
        transforms=np.ascontiguousarray(transforms, np.float64),
    )
    frames = _skin_float32(skinning.rest, skinning.indices, skinning.weights, skinning.transforms)
    frame_count = frames.shape[0]
    animation = MeshAnimation(
        rest=skinning.rest,
        frames=frames,
        face_counts=face_counts,
        face_indices=face_indices,
        time_codes=np.arange(frame_count, dtype=np.float64),
        time_codes_per_second=_FPS,
        up_axis="Y",
        meters_per_unit=meters_per_unit,
        name=name,
        source=f"warpskin.synthetic.{name}",
        metadata=dict(metadata, generator=f"warpskin.synthetic.{name}", bone_count=skinning.bone_count),
    )
    return animation.validate(), skinning, skeleton


def _check_positive(**values: int) -> None:
    for key, value in values.items():
        if int(value) < 1:
            raise ValueError(f"{key} must be at least 1, got {value}")


def _check_frames(frames: int) -> None:
    if int(frames) < 2:
        raise ValueError(f"need at least 2 frames, got {frames}")


# --------------------------------------------------------------------------
# mesh pieces


def _grid_quads(rings: int, sides: int, start: int = 0) -> np.ndarray:
    """Quads of a closed-around, open-ended tube: ring-major vertices, shape [(rings-1)*sides, 4].

    Winding is counter-clockwise seen from outside when ring r+1 lies further
    along the axis u and angles grow from v towards w (u, v, w right-handed).
    """
    r = np.arange(rings - 1)[:, None]
    k = np.arange(sides)[None, :]
    k1 = (k + 1) % sides
    a = r * sides + k
    b = r * sides + k1
    c = (r + 1) * sides + k1
    d = (r + 1) * sides + k
    return (np.stack([a, b, c, d], axis=-1).reshape(-1, 4) + start).astype(np.int64)


def _capsule(
    start: np.ndarray,
    end: np.ndarray,
    radius_start: float,
    radius_end: float,
    body_rings: int,
    sides: int,
    cap_rings: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A closed capsule (tapered cylinder with hemispherical ends), triangles.

    Vertices are ordered by their axial coordinate: start pole, rings, end pole.

    Returns:
        (points [n, 3], triangles [m, 3] local indices, s [n]): s is the signed
        distance along the axis from ``start`` (negative on the start cap).
    """
    start = np.asarray(start, np.float64)
    end = np.asarray(end, np.float64)
    length = float(np.linalg.norm(end - start))
    basis = _frame_from_direction(end - start)
    u, v, w = basis[:, 0], basis[:, 1], basis[:, 2]
    phi = 0.5 * np.pi * np.arange(1, cap_rings) / cap_rings
    body = np.linspace(0.0, 1.0, body_rings + 1)
    ring_s = np.concatenate([-radius_start * np.cos(phi), length * body, length + radius_end * np.cos(phi[::-1])])
    ring_r = np.concatenate(
        [radius_start * np.sin(phi), radius_start + (radius_end - radius_start) * body, radius_end * np.sin(phi[::-1])]
    )
    alpha = 2.0 * np.pi * np.arange(sides) / sides
    ring_points = (
        start
        + ring_s[:, None, None] * u
        + ring_r[:, None, None] * (np.cos(alpha)[None, :, None] * v + np.sin(alpha)[None, :, None] * w)
    ).reshape(-1, 3)
    pole0 = start - radius_start * u
    pole1 = end + radius_end * u
    points = np.concatenate([pole0[None], ring_points, pole1[None]])
    s = np.concatenate([[-radius_start], np.repeat(ring_s, sides), [length + radius_end]])

    rings = ring_s.size
    quads = _grid_quads(rings, sides, start=1)
    tris = [quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]]
    k = np.arange(sides)
    k1 = (k + 1) % sides
    tris.append(np.stack([np.zeros(sides, np.int64), 1 + k1, 1 + k], axis=1))
    last = 1 + (rings - 1) * sides
    pole1_index = points.shape[0] - 1
    tris.append(np.stack([np.full(sides, pole1_index), last + k, last + k1], axis=1))
    return points, np.concatenate(tris), s


# --------------------------------------------------------------------------
# generators


def tube(
    segments: int = 4,
    rings_per_segment: int = 6,
    sides: int = 12,
    frames: int = 40,
    max_influences: int = 2,
    seed: int = 0,
) -> tuple[MeshAnimation, Skinning, Skeleton]:
    """An open cylinder along +X bent by a chain of bones.

    Segment length 10, radius 2.5 (centimetres: ``meters_per_unit`` 0.01).
    Bone j's joint is at x = 10 j; every joint bends about Z (amplitude
    20-40 degrees) and Y (5-15 degrees) with its own phase, one cycle over
    the ``frames`` frames, so the animation loops. Weights blend smoothly
    across each joint (width grows with ``max_influences``); with the default
    K = 2 a vertex has its own bone plus, near a joint, its neighbour.

    Args:
        segments: bones in the chain (B).
        rings_per_segment: vertex rings per bone; the tube has
            ``segments * rings_per_segment + 1`` rings.
        sides: vertices per ring.
        frames: T (at least 2).
        max_influences: K, slots per vertex.
        seed: picks amplitudes and phases.

    Returns:
        (animation, skinning, skeleton); N = (segments * rings_per_segment + 1) * sides
        vertices (300 by default), quads only.
    """
    _check_positive(segments=segments, rings_per_segment=rings_per_segment, max_influences=max_influences)
    _check_frames(frames)
    if sides < 3:
        raise ValueError(f"sides must be at least 3, got {sides}")
    rng = np.random.default_rng(seed)
    length, radius = 10.0, 2.5
    rings = segments * rings_per_segment + 1

    x = np.linspace(0.0, segments * length, rings)
    alpha = 2.0 * np.pi * np.arange(sides) / sides
    rest = np.stack(
        [np.repeat(x, sides), np.tile(radius * np.cos(alpha), rings), np.tile(radius * np.sin(alpha), rings)], axis=1
    )
    quads = _grid_quads(rings, sides)

    starts = np.arange(segments) * length
    ends = starts + length
    starts[0], ends[-1] = -np.inf, np.inf
    width = 0.35 * length * max(1, max_influences - 1)
    if max_influences == 1:  # rigid segments, split at the joints
        width = 1e-9 * length
    indices, weights = _sparsify(_interval_weights(rest[:, 0], starts, ends, width), max_influences)

    parents = np.arange(-1, segments - 1, dtype=np.int32)
    bind = _translation(np.stack([np.arange(segments) * length, np.zeros(segments), np.zeros(segments)], axis=1))
    t = np.arange(frames, dtype=np.float64)
    omega = 2.0 * np.pi / frames
    local = np.empty((frames, segments, 4, 4))
    for j in range(segments):
        # |phase| in [0.3, pi - 0.3]: the bend is well away from zero at frame 0.
        phase = rng.uniform(0.3, np.pi - 0.3) * rng.choice([-1.0, 1.0])
        bend = np.radians(rng.uniform(20.0, 40.0)) * np.sin(omega * t + phase)
        twist = np.radians(rng.uniform(5.0, 15.0)) * np.sin(omega * t + rng.uniform(0.0, 2.0 * np.pi))
        local[:, j] = _rotation([0.0, 0.0, 1.0], bend) @ _rotation([0.0, 1.0, 0.0], twist)
    transforms = _forward_kinematics(parents, bind, local, np.zeros((frames, 3)))
    skeleton = Skeleton([f"joint_{j}" for j in range(segments)], parents, bind)
    return _package(
        "tube",
        rest,
        np.full(quads.shape[0], 4),
        quads.reshape(-1),
        indices,
        weights,
        transforms,
        skeleton,
        0.01,
        {"seed": int(seed)},
    )


# Creature layout (centimetres, X forward, Y up, Z left): name, parent, joint.
_CREATURE_JOINTS = [
    ("spine", None, (-9.0, 20.0, 0.0)),
    ("chest", "spine", (0.0, 20.5, 0.0)),
    ("neck", "chest", (10.0, 23.0, 0.0)),
    ("head", "neck", (17.0, 31.0, 0.0)),
    ("leg_front_left_upper", "chest", (9.0, 18.0, 4.0)),
    ("leg_front_left_lower", "leg_front_left_upper", (9.0, 9.0, 4.0)),
    ("leg_front_right_upper", "chest", (9.0, 18.0, -4.0)),
    ("leg_front_right_lower", "leg_front_right_upper", (9.0, 9.0, -4.0)),
    ("leg_back_left_upper", "spine", (-9.0, 18.0, 4.0)),
    ("leg_back_left_lower", "leg_back_left_upper", (-9.0, 9.0, 4.0)),
    ("leg_back_right_upper", "spine", (-9.0, 18.0, -4.0)),
    ("leg_back_right_lower", "leg_back_right_upper", (-9.0, 9.0, -4.0)),
    ("tail_0", "spine", (-12.0, 22.0, 0.0)),
    ("tail_1", "tail_0", (-19.0, 24.0, 0.0)),
]


def _creature_parts():
    """Capsules of the creature: (start, end, r0, r1, body_rings, sides, cap_rings, bones, blend).

    ``bones`` lists the bones along the capsule's axis in order, the first one
    reaching to -inf and the last to +inf; each later bone starts at its
    joint's projection on the axis. ``blend`` is the half-width of the
    weight blend around each joint.
    """
    parts = [
        ((-13.0, 20.0, 0.0), (13.0, 21.0, 0.0), 6.0, 5.5, 20, 16, 5, ["spine", "chest"], 4.0),
        ((10.0, 23.0, 0.0), (17.0, 31.0, 0.0), 2.6, 2.4, 8, 10, 3, ["chest", "neck", "head"], 2.0),
        ((16.0, 31.0, 0.0), (26.0, 29.5, 0.0), 3.6, 2.2, 10, 14, 4, ["neck", "head"], 1.5),
        ((-12.0, 22.0, 0.0), (-26.0, 26.0, 0.0), 1.4, 0.6, 12, 8, 2, ["spine", "tail_0", "tail_1"], 2.0),
    ]
    for front, x, torso in (("front", 9.0, "chest"), ("back", -9.0, "spine")):
        for side, z in (("left", 4.0), ("right", -4.0)):
            leg = f"leg_{front}_{side}"
            parts.append(((x, 18.0, z), (x, 1.4, z), 1.8, 1.3, 16, 10, 3, [torso, f"{leg}_upper", f"{leg}_lower"], 2.0))
    return parts


def creature(frames: int = 40, seed: int = 0, max_influences: int = 4) -> tuple[MeshAnimation, Skinning, Skeleton]:
    """A small four-legged creature galloping on the spot.

    14 bones in a tree: spine (root) -> chest -> neck -> head; two-segment
    legs on the chest (front) and the spine (back); a two-bone tail on the
    spine. The mesh is 8 separate closed capsules (torso, neck, head, tail,
    four legs) that overlap at the joints: several parts, not one connected
    surface. Each capsule's vertices blend smoothly between its bones around
    the joints (two bones at a time) and are rigid elsewhere. One
    gallop cycle over the ``frames`` frames (it loops): legs swing and knees
    flex with gallop phases, the spine flexes, the body bobs, the neck nods
    and the tail wags; the seed jitters amplitudes and phases.

    Args:
        frames: T (at least 2).
        seed: jitters the motion (the shape is always the same).
        max_influences: K, slots per vertex (1 gives a rigid rig).

    Returns:
        (animation, skinning, skeleton); 1808 vertices, triangles, 14 bones,
        about 55 cm long (``meters_per_unit`` 0.01).
    """
    _check_positive(max_influences=max_influences)
    _check_frames(frames)
    rng = np.random.default_rng(seed)
    names = [j[0] for j in _CREATURE_JOINTS]
    bone_of = {name: i for i, name in enumerate(names)}
    parents = np.array([-1 if p is None else bone_of[p] for _, p, _ in _CREATURE_JOINTS], np.int32)
    joints = np.array([j[2] for j in _CREATURE_JOINTS], np.float64)
    bind = _translation(joints)

    points, triangles, raws = [], [], []
    offset = 0
    for start, end, r0, r1, body_rings, sides, cap_rings, bones, blend in _creature_parts():
        p, tri, s = _capsule(start, end, r0, r1, body_rings, sides, cap_rings)
        start = np.asarray(start)
        axis = (np.asarray(end) - start) / np.linalg.norm(np.asarray(end) - start)
        cuts = np.array([(joints[bone_of[b]] - start) @ axis for b in bones[1:]])
        starts = np.concatenate([[-np.inf], cuts])
        ends = np.concatenate([cuts, [np.inf]])
        raw = _interval_weights(s, starts, ends, blend if max_influences > 1 else 1e-9)
        dense = np.zeros((p.shape[0], len(names)))
        dense[:, [bone_of[b] for b in bones]] = raw
        points.append(p)
        triangles.append(tri + offset)
        raws.append(dense)
        offset += p.shape[0]
    rest = np.concatenate(points)
    triangles = np.concatenate(triangles)
    indices, weights = _sparsify(np.concatenate(raws), max_influences)

    t = np.arange(frames, dtype=np.float64)
    phase = 2.0 * np.pi * t / frames
    z_axis, y_axis = np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])

    def jitter(value: float, spread: float = 0.2) -> float:
        return value * rng.uniform(1.0 - spread, 1.0 + spread)

    local = np.tile(np.eye(4), (frames, len(names), 1, 1))
    # Gallop: front pair slightly apart, back pair half a cycle later.
    leg_phase = {"front_left": 0.0, "front_right": 0.12, "back_left": 0.5, "back_right": 0.62}
    for leg, base in leg_phase.items():
        shift = 2.0 * np.pi * (base + rng.uniform(-0.04, 0.04)) + 0.4
        swing = np.radians(jitter(32.0)) * np.sin(phase + shift)
        # Knees bend backward (negative about Z) mostly while the leg swings forward.
        knee = -np.radians(jitter(40.0)) * 0.5 * (1.0 + np.sin(phase + shift + 0.5 * np.pi))
        local[:, bone_of[f"leg_{leg}_upper"]] = _rotation(z_axis, swing)
        local[:, bone_of[f"leg_{leg}_lower"]] = _rotation(z_axis, knee)
    flex = np.radians(jitter(8.0)) * np.sin(phase + rng.uniform(0.3, 0.8))
    local[:, bone_of["spine"]] = _rotation(z_axis, 0.5 * flex) @ _rotation(
        y_axis, np.radians(jitter(4.0)) * np.sin(phase + 1.0)
    )
    local[:, bone_of["chest"]] = _rotation(z_axis, -flex)
    local[:, bone_of["neck"]] = _rotation(z_axis, np.radians(jitter(12.0)) * np.sin(phase + rng.uniform(1.0, 2.0)))
    local[:, bone_of["head"]] = _rotation(z_axis, -np.radians(jitter(10.0)) * np.sin(phase + rng.uniform(1.0, 2.0)))
    wag = rng.uniform(0.0, 0.5)
    local[:, bone_of["tail_0"]] = _rotation(y_axis, np.radians(jitter(25.0)) * np.sin(phase + wag + 0.7)) @ _rotation(
        z_axis, np.radians(jitter(10.0)) * np.cos(phase + wag)
    )
    local[:, bone_of["tail_1"]] = _rotation(y_axis, np.radians(jitter(30.0)) * np.sin(phase + wag - 0.3))
    bob = np.zeros((frames, 3))
    bob[:, 1] = jitter(1.5) * np.sin(2.0 * phase + rng.uniform(0.5, 1.0))
    bob[:, 0] = jitter(0.8) * np.cos(phase)

    transforms = _forward_kinematics(parents, bind, local, bob)
    skeleton = Skeleton(names, parents, bind)
    return _package(
        "creature",
        rest,
        np.full(triangles.shape[0], 3),
        triangles.reshape(-1),
        indices,
        weights,
        transforms,
        skeleton,
        0.01,
        {"seed": int(seed), "parts": len(points)},
    )


def articulated(
    vertex_count: int,
    frame_count: int,
    bone_count: int,
    seed: int = 0,
    max_influences: int = 4,
) -> tuple[MeshAnimation, Skinning, Skeleton]:
    """A large benchmark sequence: a random bone tree, one quad tube per bone.

    The seed draws a tree (bone j's parent is one of the four bones before
    it), bone directions that wander from the parent's, lengths 0.15-0.25 m,
    and per joint two rotations about random axes (10-35 and 5-15 degrees,
    periods of 24-96 frames), plus a drifting, turning root. Bone j's tube
    runs from its joint to its tail (where its children's joints are), with
    the vertices split as evenly as possible; a vertex near the joint blends
    with the parent, near the tail with (up to K-1 of) the children, rigid in
    between. The leftover ``vertex_count mod sides`` vertices form a partial
    ring at the end of the last bone.

    Vectorised over vertices and frames (Python loops run over bones and over
    blocks of vertices only); the largest arrays are the mesh, the weights
    and the float32 frames [T, N, 3] themselves (N = 1e6, T = 1000 gives 12 GB
    of frames; the scratch stays a few MB).

    Args:
        vertex_count: N, at least 6 per bone.
        frame_count: T, at least 2.
        bone_count: B.
        seed: picks the tree, the shape and the motion.
        max_influences: K.

    Returns:
        (animation, skinning, skeleton), ``meters_per_unit`` 1.0, faces quads
        (plus one triangle when the leftover ring has one vertex).
    """
    _check_positive(bone_count=bone_count, max_influences=max_influences)
    _check_frames(frame_count)
    n, b_count, k_max = int(vertex_count), int(bone_count), int(max_influences)
    if n < 6 * b_count:
        raise ValueError(f"need at least 6 vertices per bone: {n} vertices for {b_count} bones")
    rng = np.random.default_rng(seed)

    # Tree and rest shape.
    parents = np.full(b_count, -1, np.int32)
    heads = np.zeros((b_count, 3))
    directions = np.zeros((b_count, 3))
    lengths = rng.uniform(0.15, 0.25, b_count)
    radii = lengths * rng.uniform(0.12, 0.2, b_count)
    bind = np.tile(np.eye(4), (b_count, 1, 1))
    for j in range(b_count):
        wander = rng.normal(size=3)
        wander /= np.linalg.norm(wander)
        if j == 0:
            directions[j] = [0.0, 1.0, 0.0]
        else:
            p = int(rng.integers(max(0, j - 4), j))
            parents[j] = p
            heads[j] = heads[p] + lengths[p] * directions[p]
            d = directions[p] + 0.9 * wander
            directions[j] = d / np.linalg.norm(d)
        bind[j, :3, :3] = _frame_from_direction(directions[j])
        bind[j, :3, 3] = heads[j]
    children = [[] for _ in range(b_count)]
    for j in range(1, b_count):
        children[int(parents[j])].append(j)

    # Mesh: ring-major tubes, bone after bone.
    per_bone = n / b_count
    sides = int(np.clip(round(np.sqrt(per_bone / 4.0)), 3, max(3, int(per_bone) // 2)))
    ring_total = n // sides
    rings = np.full(b_count, ring_total // b_count)
    rings[: ring_total % b_count] += 1
    extra = n - ring_total * sides
    alpha = 2.0 * np.pi * np.arange(sides) / sides
    circle = np.stack([np.cos(alpha), np.sin(alpha)], axis=1)
    rest = np.empty((n, 3))
    axial = np.empty(n)
    bone_start = np.zeros(b_count + 1, np.int64)
    faces, face_counts = [], []
    start = 0
    for j in range(b_count):
        r = int(rings[j])
        s = np.linspace(0.0, lengths[j], r)
        count = r * sides
        if j == b_count - 1 and extra:
            s = np.concatenate([s, [lengths[j] * r / (r - 1)]])
        local = np.zeros((s.size, sides, 3))
        local[..., 0] = s[:, None]
        local[..., 1:] = radii[j] * circle[None]
        local = local.reshape(-1, 3)
        if j == b_count - 1 and extra:
            local = local[: count + extra]
            count += extra
        rest[start : start + count] = local @ bind[j, :3, :3].T + bind[j, :3, 3]
        axial[start : start + count] = local[:, 0]
        quads = _grid_quads(r, sides, start)
        faces.append(quads.reshape(-1))
        face_counts.append(np.full(quads.shape[0], 4))
        if j == b_count - 1 and extra:
            last = start + (r - 1) * sides
            tail = start + r * sides
            if extra == 1:
                faces.append(np.array([last, last + 1, tail]))
                face_counts.append(np.array([3]))
            else:
                q = np.arange(extra - 1)
                faces.append(np.stack([last + q, last + q + 1, tail + q + 1, tail + q], axis=1).reshape(-1))
                face_counts.append(np.full(extra - 1, 4))
        start += count
        bone_start[j + 1] = start

    # Weights: own bone, the parent near the joint, children near the tail.
    indices = np.empty((n, k_max), np.int64)
    weights = np.empty((n, k_max))
    for j in range(b_count):
        start, stop = int(bone_start[j]), int(bone_start[j + 1])
        s = axial[start:stop]
        width = 0.3 * lengths[j]
        cols = [j]
        raw = [np.ones(stop - start)]
        if k_max > 1:
            if parents[j] >= 0:
                cols.append(int(parents[j]))
                raw.append(_smooth_falloff(s, width))
            for c in children[j][: k_max - 1]:
                cols.append(c)
                raw.append(_smooth_falloff(np.maximum(lengths[j] - s, 0.0), width))
        local_idx, local_w = _sparsify(np.stack(raw, axis=1), k_max)
        indices[start:stop] = np.asarray(cols)[local_idx]
        weights[start:stop] = local_w

    # Motion.
    t = np.arange(frame_count, dtype=np.float64)
    local_motion = np.empty((frame_count, b_count, 4, 4))
    for j in range(b_count):
        axes = rng.normal(size=(2, 3))
        axes /= np.linalg.norm(axes, axis=1, keepdims=True)
        amplitude = np.radians([rng.uniform(10.0, 35.0), rng.uniform(5.0, 15.0)])
        omega = 2.0 * np.pi / rng.uniform(24.0, 96.0, 2)
        phi = rng.uniform(0.3, np.pi - 0.3, 2) * rng.choice([-1.0, 1.0], 2)
        local_motion[:, j] = _rotation(axes[0], amplitude[0] * np.sin(omega[0] * t + phi[0])) @ _rotation(
            axes[1], amplitude[1] * np.sin(omega[1] * t + phi[1])
        )
    drift = rng.uniform(0.1, 0.3, 3) * float(lengths.mean())
    drift_omega = 2.0 * np.pi / rng.uniform(48.0, 144.0, 3)
    root_offset = drift * np.sin(drift_omega * t[:, None] + rng.uniform(0.3, 1.2, 3))
    local_motion[:, 0] = _rotation([0.0, 1.0, 0.0], np.radians(30.0) * np.sin(2.0 * np.pi * t / 120.0 + 0.5)) @ (
        local_motion[:, 0]
    )
    transforms = _forward_kinematics(parents, bind, local_motion, root_offset)

    width = max(3, len(str(b_count - 1)))
    skeleton = Skeleton([f"bone_{j:0{width}d}" for j in range(b_count)], parents, bind)
    return _package(
        "articulated",
        rest,
        np.concatenate(face_counts),
        np.concatenate(faces),
        indices,
        weights,
        transforms,
        skeleton,
        1.0,
        {"seed": int(seed), "sides": sides},
    )
