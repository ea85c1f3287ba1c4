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

from ..animation import MeshAnimation
from ..model import Skeleton, Skinning
from .kinematics import check_frames, check_positive, forward_kinematics, frame_from_direction, interval_weights, package, rotation, smooth_falloff, sparsify, translation
from .shapes import capsule, grid_quads

__all__ = ["tube", "creature", "articulated"]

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
    check_positive(segments=segments, rings_per_segment=rings_per_segment, max_influences=max_influences)
    check_frames(frames)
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
    quads = grid_quads(rings, sides)

    starts = np.arange(segments) * length
    ends = starts + length
    starts[0], ends[-1] = -np.inf, np.inf
    width = 0.35 * length * max(1, max_influences - 1)
    if max_influences == 1:  # rigid segments, split at the joints
        width = 1e-9 * length
    indices, weights = sparsify(interval_weights(rest[:, 0], starts, ends, width), max_influences)

    parents = np.arange(-1, segments - 1, dtype=np.int32)
    bind = translation(np.stack([np.arange(segments) * length, np.zeros(segments), np.zeros(segments)], axis=1))
    t = np.arange(frames, dtype=np.float64)
    omega = 2.0 * np.pi / frames
    local = np.empty((frames, segments, 4, 4))
    for j in range(segments):
        # |phase| in [0.3, pi - 0.3]: the bend is well away from zero at frame 0.
        phase = rng.uniform(0.3, np.pi - 0.3) * rng.choice([-1.0, 1.0])
        bend = np.radians(rng.uniform(20.0, 40.0)) * np.sin(omega * t + phase)
        twist = np.radians(rng.uniform(5.0, 15.0)) * np.sin(omega * t + rng.uniform(0.0, 2.0 * np.pi))
        local[:, j] = rotation([0.0, 0.0, 1.0], bend) @ rotation([0.0, 1.0, 0.0], twist)
    transforms = forward_kinematics(parents, bind, local, np.zeros((frames, 3)))
    skeleton = Skeleton([f"joint_{j}" for j in range(segments)], parents, bind)
    return package(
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
    check_positive(max_influences=max_influences)
    check_frames(frames)
    rng = np.random.default_rng(seed)
    names = [j[0] for j in _CREATURE_JOINTS]
    bone_of = {name: i for i, name in enumerate(names)}
    parents = np.array([-1 if p is None else bone_of[p] for _, p, _ in _CREATURE_JOINTS], np.int32)
    joints = np.array([j[2] for j in _CREATURE_JOINTS], np.float64)
    bind = translation(joints)

    points, triangles, raws = [], [], []
    offset = 0
    for start, end, r0, r1, body_rings, sides, cap_rings, bones, blend in _creature_parts():
        p, tri, s = capsule(start, end, r0, r1, body_rings, sides, cap_rings)
        start = np.asarray(start)
        axis = (np.asarray(end) - start) / np.linalg.norm(np.asarray(end) - start)
        cuts = np.array([(joints[bone_of[b]] - start) @ axis for b in bones[1:]])
        starts = np.concatenate([[-np.inf], cuts])
        ends = np.concatenate([cuts, [np.inf]])
        raw = interval_weights(s, starts, ends, blend if max_influences > 1 else 1e-9)
        dense = np.zeros((p.shape[0], len(names)))
        dense[:, [bone_of[b] for b in bones]] = raw
        points.append(p)
        triangles.append(tri + offset)
        raws.append(dense)
        offset += p.shape[0]
    rest = np.concatenate(points)
    triangles = np.concatenate(triangles)
    indices, weights = sparsify(np.concatenate(raws), max_influences)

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
        local[:, bone_of[f"leg_{leg}_upper"]] = rotation(z_axis, swing)
        local[:, bone_of[f"leg_{leg}_lower"]] = rotation(z_axis, knee)
    flex = np.radians(jitter(8.0)) * np.sin(phase + rng.uniform(0.3, 0.8))
    local[:, bone_of["spine"]] = rotation(z_axis, 0.5 * flex) @ rotation(
        y_axis, np.radians(jitter(4.0)) * np.sin(phase + 1.0)
    )
    local[:, bone_of["chest"]] = rotation(z_axis, -flex)
    local[:, bone_of["neck"]] = rotation(z_axis, np.radians(jitter(12.0)) * np.sin(phase + rng.uniform(1.0, 2.0)))
    local[:, bone_of["head"]] = rotation(z_axis, -np.radians(jitter(10.0)) * np.sin(phase + rng.uniform(1.0, 2.0)))
    wag = rng.uniform(0.0, 0.5)
    local[:, bone_of["tail_0"]] = rotation(y_axis, np.radians(jitter(25.0)) * np.sin(phase + wag + 0.7)) @ rotation(
        z_axis, np.radians(jitter(10.0)) * np.cos(phase + wag)
    )
    local[:, bone_of["tail_1"]] = rotation(y_axis, np.radians(jitter(30.0)) * np.sin(phase + wag - 0.3))
    bob = np.zeros((frames, 3))
    bob[:, 1] = jitter(1.5) * np.sin(2.0 * phase + rng.uniform(0.5, 1.0))
    bob[:, 0] = jitter(0.8) * np.cos(phase)

    transforms = forward_kinematics(parents, bind, local, bob)
    skeleton = Skeleton(names, parents, bind)
    return package(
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
    check_positive(bone_count=bone_count, max_influences=max_influences)
    check_frames(frame_count)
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
        bind[j, :3, :3] = frame_from_direction(directions[j])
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
        quads = grid_quads(r, sides, start)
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
                raw.append(smooth_falloff(s, width))
            for c in children[j][: k_max - 1]:
                cols.append(c)
                raw.append(smooth_falloff(np.maximum(lengths[j] - s, 0.0), width))
        local_idx, local_w = sparsify(np.stack(raw, axis=1), k_max)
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
        local_motion[:, j] = rotation(axes[0], amplitude[0] * np.sin(omega[0] * t + phi[0])) @ rotation(
            axes[1], amplitude[1] * np.sin(omega[1] * t + phi[1])
        )
    drift = rng.uniform(0.1, 0.3, 3) * float(lengths.mean())
    drift_omega = 2.0 * np.pi / rng.uniform(48.0, 144.0, 3)
    root_offset = drift * np.sin(drift_omega * t[:, None] + rng.uniform(0.3, 1.2, 3))
    local_motion[:, 0] = rotation([0.0, 1.0, 0.0], np.radians(30.0) * np.sin(2.0 * np.pi * t / 120.0 + 0.5)) @ (
        local_motion[:, 0]
    )
    transforms = forward_kinematics(parents, bind, local_motion, root_offset)

    width = max(3, len(str(b_count - 1)))
    skeleton = Skeleton([f"bone_{j:0{width}d}" for j in range(b_count)], parents, bind)
    return package(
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
