"""The trajectory subspace: a few principal directions of the stacked frames.

Bones are ranked for a vertex in this subspace (O(r) per bone instead of
O(T)); every fit that is kept is computed exactly. Orchestration of
``kernels_subspace.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from ..problem import DeviceAnimation
from . import kernels_subspace as kss


SCREEN_RANK = 12
"""Directions that rank bones by default: enough where the trajectories hold few independent motions."""
SCREEN_RESIDUAL = 1e-4
"""``keep="auto"``: where keeping all but this share of the trajectory energy takes at least twice
:data:`SCREEN_RANK` directions (many bones moving independently over many frames), that many rank
the bones instead. On a synthetic rig of 100 independent bones over 400 frames (41 such directions)
the clustering in 12 left E_RMS 0.418 after 30 rounds, in 41 0.097 (benchmarks/screen_rank.py); the real
sequences here need 12 to 21 and keep 12."""


@dataclass
class Subspace:
    """Principal directions of the vertex trajectories (see kernels/subspace.py).

    Attributes:
        basis: U, [T, r] of vec3 (float32).
        coeffs: ``U^T f_i`` per vertex, [N, r] float32.
        screen_rank: the leading directions the clustering ranks bones in (``keep="auto"``'s).
    """

    basis: wp.array
    coeffs: wp.array
    screen_rank: int = SCREEN_RANK

    @property
    def rank(self) -> int:
        return self.basis.shape[1]


def build_subspace(
    data: DeviceAnimation, max_rank: int = 48, residual: float = 1e-5, samples: int = 2048,
    keep: int | str | None = None,
) -> Subspace:  # fmt: skip
    """Smallest basis keeping all but ``residual`` of the trajectory energy (at most ``max_rank``).

    Principal directions of the stacked trajectories of ``samples`` evenly
    spaced vertices, by a randomised SVD (only the leading directions are
    needed, and 3T can be in the thousands). ``keep`` returns only that many
    leading directions (the sketch is the same, so they are too); ``"auto"``:
    :data:`SCREEN_RANK`, or more where the energy needs them (see
    :data:`SCREEN_RESIDUAL`).
    """
    n, t = data.vertex_count, data.frame_count
    picks = np.unique(np.linspace(0, n - 1, min(n, samples)).astype(np.int32))
    sample = kss.gather(data.frames, wp.array(picks, dtype=wp.int32, device=data.device)).numpy()
    x = sample.astype(np.float64).transpose(1, 0, 2).reshape(picks.size, 3 * t)
    width = min(max_rank + 10, *x.shape)
    rng = np.random.default_rng(0)
    y = x @ rng.standard_normal((3 * t, width))
    for _ in range(2):
        # Power iterations sharpen the leading directions; QR keeps them independent.
        y, _ = np.linalg.qr(y)
        y = x @ (x.T @ y)
    q, _ = np.linalg.qr(y)
    _, sigma, vt = np.linalg.svd(q.T @ x, full_matrices=False)
    energy = max(float(np.sum(x * x)), 1e-300)
    left = 1.0 - np.cumsum(sigma**2) / energy
    rank = int(min(max_rank, sigma.size, 1 + np.searchsorted(-left, -residual)))
    needed = int(1 + np.searchsorted(-left, -SCREEN_RESIDUAL))
    screen = min(rank, needed if needed >= 2 * SCREEN_RANK else SCREEN_RANK)
    if keep == "auto":
        rank = screen
    elif keep is not None:
        rank = max(1, min(rank, int(keep)))
    basis_np = vt[:rank].T.reshape(t, 3, rank).transpose(0, 2, 1)
    basis = wp.array(np.ascontiguousarray(basis_np, dtype=np.float32), dtype=wp.vec3, device=data.device)
    return Subspace(basis=basis, coeffs=kss.project(data.frames, basis), screen_rank=min(screen, rank))


