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


def sample_vertices(vertex_count: int, samples: int = 2048) -> np.ndarray:
    """The evenly spaced vertices whose trajectories the subspace is found from, int32."""
    n = int(vertex_count)
    picks = np.linspace(0, n - 1, min(n, samples)).astype(np.int32)
    # Ascending already: drop the repeats without np.unique, whose first call imports numpy.ma
    # (16-20 ms of a process's first solve).
    return picks[np.r_[True, picks[1:] != picks[:-1]]] if picks.size else picks


EXACT_WIDTHS = 6
"""Where the stacked trajectories have at most this many times the sketch's width of
coordinates (3T), the directions come exactly from the eigenvectors of their 3T x 3T Gram
matrix instead: on the 2-core VM 3 ms against 20 ms for the horse's 3T = 144, 12 against
27 ms at 3T = 300, level at 3T = 525 (samba)."""


def _exact_directions(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The singular values and right singular vectors (rows, largest first) of ``x``
    [P, 3T], from the eigen-decomposition of ``x^T x``. The directions rank bones only
    (every fit kept is exact), so squaring the condition number costs nothing that matters:
    the directions kept hold all but a small share of the energy, far above round-off."""
    values, vectors = np.linalg.eigh(x.T @ x)
    return np.sqrt(np.maximum(values[::-1], 0.0)), np.ascontiguousarray(vectors[:, ::-1].T)


@dataclass
class Basis:
    """The subspace's directions on the host: ``directions`` [T, r, 3] float32 and the
    screening rank (see :func:`trajectory_basis`)."""

    directions: np.ndarray
    screen_rank: int


def trajectory_basis(
    sample: np.ndarray, max_rank: int = 48, residual: float = 1e-5, keep: int | str | None = None,
) -> Basis:  # fmt: skip
    """Smallest basis keeping all but ``residual`` of the energy of ``sample`` [T, P, 3]
    (the normalised frames of :func:`sample_vertices`), at most ``max_rank`` directions.

    A randomised SVD of the stacked trajectories (only the leading directions are
    needed, and 3T can be in the thousands); exact where 3T is small
    (:data:`EXACT_WIDTHS`). ``keep`` returns only that many leading directions (the
    decomposition is the same, so they are too); ``"auto"``:
    :data:`SCREEN_RANK`, or more where the energy needs them (see
    :data:`SCREEN_RESIDUAL`). Host numpy only: it can run while the frames go up.
    """
    t, count = sample.shape[0], sample.shape[1]
    x = sample.astype(np.float64).transpose(1, 0, 2).reshape(count, 3 * t)
    width = min(max_rank + 10, *x.shape)
    if 3 * t <= EXACT_WIDTHS * width:
        sigma, vt = _exact_directions(x)
    else:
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
    directions = vt[:rank].T.reshape(t, 3, rank).transpose(0, 2, 1)
    return Basis(np.ascontiguousarray(directions, dtype=np.float32), min(screen, rank))


def build_subspace(
    data: DeviceAnimation, max_rank: int = 48, residual: float = 1e-5, samples: int = 2048,
    keep: int | str | None = None, basis: Basis | None = None,
) -> Subspace:  # fmt: skip
    """The subspace of ``data``'s trajectories (:func:`trajectory_basis` of the frames of
    ``samples`` evenly spaced vertices, gathered on the device), and every vertex's
    coefficients in it. ``basis``: that basis already found (from the same frames, e.g.
    on the host while they were uploaded); the other arguments are then unused."""
    if basis is None:
        picks = sample_vertices(data.vertex_count, samples)
        sample = kss.gather(data.frames, wp.array(picks, dtype=wp.int32, device=data.device)).numpy()
        basis = trajectory_basis(sample, max_rank, residual, keep)
    directions = wp.array(basis.directions, dtype=wp.vec3, device=data.device)
    return Subspace(basis=directions, coeffs=kss.project(data.frames, directions), screen_rank=basis.screen_rank)
