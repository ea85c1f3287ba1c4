"""Rig building blocks of the generators: transforms, forward kinematics,
smooth weights, float32 skinning in cache-sized blocks, packaging (numpy only)."""

from __future__ import annotations

import numpy as np

from ..animation import MeshAnimation
from ..model import Skeleton, Skinning

#: Frame rate of every generated animation.
FPS = 24.0
#: (frame, vertex) pairs per block when the frames are skinned: bounds the
#: float64 scratch to 3 * 8 * BLOCK bytes (6 MB, cache-sized) whatever N and T are.
BLOCK = 1 << 18


# --------------------------------------------------------------------------
# small transform helpers (column vectors, 4x4)


def translation(offset: np.ndarray) -> np.ndarray:
    """Translation matrices; offset shape [..., 3] -> [..., 4, 4]."""
    offset = np.asarray(offset, dtype=np.float64)
    m = np.zeros(offset.shape[:-1] + (4, 4))
    m[..., [0, 1, 2, 3], [0, 1, 2, 3]] = 1.0
    m[..., :3, 3] = offset
    return m


def rotation(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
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


def frame_from_direction(direction: np.ndarray) -> np.ndarray:
    """A rotation (3x3, det +1) whose first column is the unit ``direction``."""
    x = direction / np.linalg.norm(direction)
    helper = np.array([0.0, 1.0, 0.0]) if abs(x[1]) < 0.9 else np.array([0.0, 0.0, 1.0])
    z = np.cross(x, helper)
    z /= np.linalg.norm(z)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def forward_kinematics(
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
            world[:, j] = translation(root_offset) @ bind[j] @ local[:, j]
        else:
            world[:, j] = world[:, p] @ (inv_bind[p] @ bind[j]) @ local[:, j]
    return world @ inv_bind[None]


# --------------------------------------------------------------------------
# weights and skinning


def smooth_falloff(distance: np.ndarray, width: float) -> np.ndarray:
    """1 at distance 0, 0 from ``width`` on, smoothstep (C1) in between."""
    x = np.clip(1.0 - np.asarray(distance) / width, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def interval_weights(s: np.ndarray, starts: np.ndarray, ends: np.ndarray, width: float) -> np.ndarray:
    """Raw weights of intervals along an axis: ``falloff(distance from s to [start, end])``.

    Args:
        s: axial coordinate of each vertex, shape [n].
        starts, ends: the intervals (may be infinite), shape [C].

    Returns:
        unnormalised weights, shape [n, C] (1 inside an interval).
    """
    s = s[:, None]
    distance = np.maximum(np.maximum(starts[None] - s, s - ends[None]), 0.0)
    return smooth_falloff(distance, width)


def sparsify(raw: np.ndarray, max_influences: int) -> tuple[np.ndarray, np.ndarray]:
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


def skin_float32(rest: np.ndarray, indices: np.ndarray, weights: np.ndarray, transforms: np.ndarray) -> np.ndarray:
    """Linear blend skinning into float32 frames without [T, N, B] or [T, N, 3, 4] scratch.

    Bone by bone: the vertices a bone influences are cut into contiguous runs
    (slices of the output), each run into blocks of at most ``BLOCK`` (frame,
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
    block = max(16, BLOCK // max(frame_count, 1))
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


def package(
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
    frames = skin_float32(skinning.rest, skinning.indices, skinning.weights, skinning.transforms)
    frame_count = frames.shape[0]
    animation = MeshAnimation(
        rest=skinning.rest,
        frames=frames,
        face_counts=face_counts,
        face_indices=face_indices,
        time_codes=np.arange(frame_count, dtype=np.float64),
        time_codes_per_second=FPS,
        up_axis="Y",
        meters_per_unit=meters_per_unit,
        name=name,
        source=f"warpskin.synthetic.{name}",
        metadata=dict(metadata, generator=f"warpskin.synthetic.{name}", bone_count=skinning.bone_count),
    )
    return animation.validate(), skinning, skeleton


def check_positive(**values: int) -> None:
    for key, value in values.items():
        if int(value) < 1:
            raise ValueError(f"{key} must be at least 1, got {value}")


def check_frames(frames: int) -> None:
    if int(frames) < 2:
        raise ValueError(f"need at least 2 frames, got {frames}")
