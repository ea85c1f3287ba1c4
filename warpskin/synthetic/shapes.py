"""Mesh shapes of the generators: quad grids and capsules (numpy only)."""

from __future__ import annotations

import numpy as np

from .kinematics import frame_from_direction

# --------------------------------------------------------------------------
# mesh pieces


def grid_quads(rings: int, sides: int, start: int = 0) -> np.ndarray:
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


def capsule(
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
    basis = frame_from_direction(end - start)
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
    quads = grid_quads(rings, sides, start=1)
    tris = [quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]]
    k = np.arange(sides)
    k1 = (k + 1) % sides
    tris.append(np.stack([np.zeros(sides, np.int64), 1 + k1, 1 + k], axis=1))
    last = 1 + (rings - 1) * sides
    pole1_index = points.shape[0] - 1
    tris.append(np.stack([np.full(sides, pole1_index), last + k, last + k1], axis=1))
    return points, np.concatenate(tris), s
