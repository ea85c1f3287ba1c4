"""Part III: two-layer sparse compression of dense skinning weights (Le & Deng 2013).

``W ≈ D A``: a dictionary D (B x V) of *virtual bones*, each an affine,
non-negative blend of the B master bones (``N_tv = sum_j D_jv M_tj`` per
frame), and coefficients A with exactly two slots per vertex (two virtual
bones, coefficients summing to one). Skinning then costs a V x B blend per
frame plus two transforms per vertex, instead of K (or B) per vertex.

Fit, by block coordinate descent (all on the device, ``kernels_twolayer.py``):

* init: the extreme weight rows (successive projection), then k-means
  (k-means++ seeds) for the other virtual bones; each vertex on its nearest;
* A (per vertex, 2 unknowns): the exact best pair among candidate virtual
  bones - its own, its mesh neighbours', the few that alone fit it best;
* D (per column): the online dictionary learning update of Mairal et al.
  (2010) with the sums ``Φ = Σ a aᵀ``, ``Γ = Σ w aᵀ``, solved exactly per
  column over the simplex (non-negative, sums to one) in the chosen metric,
  with an exact line search so that the objective never rises; unused
  virtual bones are re-seeded at the worst-fit vertices.

The default metric is the deformation itself: the error of vertex i is
``sum_t |(w_i - D a_i) · (M_t ṽ_i)|^2`` - exactly the squared distance between
the rig's and the two-layer model's skinned positions over the animation -
with a tiny pull towards W in weight space where the animation cannot tell
two weightings apart. ``metric="weights"`` fits ``|w_i - D a_i|^2`` instead
(the paper's plain compression, for rigs whose animation is not what will
be played).

Affinity holds by construction (columns of D and rows of A sum to one), so
rigid motion of all bones is reproduced exactly; D·A >= 0 (valid UsdSkel
weights) is kept by D >= 0 and the A solve's bounds.
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np
import warp as wp

from ..device import init_warp
from ..errors import InputError, SolveError
from ..kernels.segments import build_segments
from ..metrics import e_rms_from_sum
from ..model import Skinning, TwoLayer
from ..problem import check_rig, rig_error, upload_rig
from ..report import TwoLayerReport
from ..ssdr.kernels_moments import transform_gram
from . import kernels_twolayer as k2

ProgressCallback = Callable[[int, float], None]

METRICS = ("deformation", "weights")


def check_compress(
    skinning: Skinning, virtual_bones: int, dictionary_influences: int | None = None, where: str | None = None
) -> None:
    """Raise :class:`InputError` for options the rig cannot support (``where``: its file)."""
    check_rig(skinning, where)
    n = skinning.vertex_count
    if int(virtual_bones) < 2:
        raise InputError(f"`virtual_bones` must be at least 2, got {virtual_bones}")
    if int(virtual_bones) > n:
        raise InputError(f"{virtual_bones} virtual bones asked for but the mesh has only {n} vertices", where)
    if dictionary_influences is not None and int(dictionary_influences) < 1:
        raise InputError(f"`dictionary_influences` must be at least 1, got {dictionary_influences}")


def compress(
    skinning: Skinning,
    virtual_bones: int,
    *,
    faces: tuple[np.ndarray, np.ndarray] | None = None,
    iterations: int = 100,
    tolerance: float = 1e-5,
    device: str = "cpu",
    seed: int = 0,
    metric: str = "deformation",
    dictionary_influences: int | None = None,
    extrapolate: bool = True,
    regularization: float = 1e-6,
    global_candidates: int = 4,
    global_every: int = 2,
    dictionary_sweeps: int = 1,
    callback: ProgressCallback | None = None,
) -> tuple[TwoLayer, TwoLayerReport]:
    """Two-layer compression ``W ≈ D A`` of a rig's weights (see module docstring).

    Args:
        skinning: the dense rig (e.g. ``load_skinned(path).skinning`` or a
            decomposition's); its own deformation is the reference.
        virtual_bones: V, the dictionary size (2 <= V <= vertex count).
        faces: ``(face_counts, face_indices)`` of the mesh: a vertex's mesh
            neighbours' virtual bones become its candidates (without: the
            global candidates only).
        iterations: most rounds of (A, D) updates.
        tolerance: stop when a round lowers the objective by less than this fraction.
        device: Warp device, ``"cpu"`` or ``"cuda:0"``.
        seed: seeds the k-means initialisation.
        metric: ``"deformation"`` (default) or ``"weights"`` (see module docstring).
        dictionary_influences: c, the most master bones per virtual bone
            (nonzeros of a column of D); default: the rig's most influences
            per vertex + 1 (the course's choice); D·A then has at most 2c
            influences per vertex.
        extrapolate: let a vertex's coefficients leave [0, 1] where D·A stays
            non-negative (more reach per pair); ``False`` keeps A >= 0.
        regularization: weight of ``T |w_i - D a_i|^2`` added to the
            deformation metric (relative to its normalised units).
        global_candidates: per vertex, this many best single virtual bones
            (over all V) join the candidates from its mesh neighbours (1..8).
        global_every: every this many rounds the A update also tries every
            virtual bone as the partner of each vertex's best pair (and
            refreshes those global candidates).
        dictionary_sweeps: column sweeps (each with its line search) per D update.
        callback: called as ``callback(iteration, e_rms)`` after every round.

    Returns:
        ``(two_layer, report)``: the factors (a :class:`~warpskin.model.TwoLayer`
        with the rig's rest points and bone transforms; ``two_layer.skinning()``
        is D·A as ordinary sparse weights, what a UsdSkel consumer plays) and a
        :class:`~warpskin.report.TwoLayerReport` (E_RMS against the rig's own
        deformation, card(D) + card(A) against card(W), ...).
    """
    start = time.perf_counter()
    if metric not in METRICS:
        raise ValueError(f"metric must be one of {METRICS}, got {metric!r}")
    if not 1 <= int(global_candidates) <= 8:
        raise ValueError(f"global_candidates must be in [1, 8], got {global_candidates}")
    check_compress(skinning, virtual_bones, dictionary_influences)
    sk = skinning
    n, b, v = sk.vertex_count, sk.bone_count, int(virtual_bones)
    rig_k = int((sk.weights > 0.0).sum(axis=1).max())
    cap = int(min(rig_k + 1 if dictionary_influences is None else dictionary_influences, b))
    dense = sk.dense_weights()
    dict0, labels, second = _initial_dictionary(dense, v, seed, cap)
    dev = init_warp(device)
    with wp.ScopedDevice(dev):
        counts, corners = faces if faces is not None else (None, None)
        r = upload_rig(sk, dev, counts, corners)
        gram_q = _metric_gram(r, metric, regularization)
        solver = TwoLayerSolver(r, gram_q, v, cap, extrapolate, global_candidates)
        solver.start(dict0, labels, second)
        history, rounds = solver.iterate(iterations, tolerance, global_every, dictionary_sweeps, callback)
        dictionary = solver.dict_t.numpy().T.copy()
        indices = solver.indices.numpy()
        coefficients = solver.coeffs.numpy()
        two_layer = TwoLayer(
            rest=sk.rest.copy(), dictionary=dictionary, indices=indices, coefficients=coefficients,
            transforms=sk.transforms.copy(),
        )
        product = two_layer.skinning()
        stats = rig_error(r, product.indices, product.weights)
    report = TwoLayerReport(
        e_rms=stats.e_rms, max_error=stats.max_error, frame_e_rms=[float(x) for x in stats.frame_e_rms],
        history=history, metric=metric, vertices=n, frames=sk.frame_count, bones=b, virtual_bones=v,
        dictionary_influences=int(np.count_nonzero(dictionary, axis=0).max()),
        card_dictionary=int(np.count_nonzero(dictionary)), card_two_layer=two_layer.card(),
        card_weights=int(np.count_nonzero(sk.weights)), max_influences=product.max_influences,
        input_max_influences=rig_k, iterations=rounds, tolerance=tolerance, seed=seed, device=str(dev),
        seconds=time.perf_counter() - start,
    )  # fmt: skip
    return two_layer, report


def _metric_gram(r, metric: str, regularization: float) -> wp.array:
    """The 4x4 blocks ``Q_jk`` of the metric ``G_i[j, k] = ṽ_i^T Q_jk ṽ_i`` (see ``kernels_twolayer.py``)."""
    b = r.transforms.shape[1]
    t = r.transforms.shape[0]
    pull = np.zeros((b, b, 4, 4))
    pull[np.arange(b), np.arange(b), 3, 3] = 1.0
    if metric == "weights":
        return wp.array(pull, dtype=wp.mat44d, device=r.device)
    q = transform_gram(r.transforms).numpy()
    # The trajectories are in normalised units (rest diagonal 1): T |dw|^2 is on their scale.
    return wp.array(q + float(regularization) * t * pull, dtype=wp.mat44d, device=r.device)


def _initial_dictionary(dense: np.ndarray, count: int, seed: int, cap: int, rounds: int = 12):
    """Initial virtual bones from the distinct weight rows: extreme rows, then k-means.

    First the successive projection algorithm (SPA) picks extreme rows - the
    corners of the rows' affine hull, as many as its rank allows (when W is
    exactly two-layer these are the true virtual bones); the other virtual
    bones get k-means++ seeds and Lloyd rounds (the extreme ones stay put).

    Returns:
        (dictionary^T [V, B] float64 with rows on the simplex and at most ``cap``
        nonzeros, nearest virtual bone [N] int32, second nearest [N] int32).
    """
    rng = np.random.default_rng(seed)
    points, inverse, counts = np.unique(dense, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    m, b = points.shape
    mass = counts.astype(np.float64)
    sq = (points * points).sum(axis=1)
    first = int(np.argmax(((points - points.mean(axis=0)) ** 2).sum(axis=1)))
    picks = [first]
    residual = points - points[first]
    nearest = (residual * residual).sum(axis=1)
    scale = max(float(nearest.max()), 1e-300)
    while len(picks) < min(count, m):
        norms = (residual * residual).sum(axis=1)
        pick = int(np.argmax(norms))
        if norms[pick] <= 1e-6 * scale:
            break
        direction = residual[pick] / np.sqrt(norms[pick])
        residual = residual - np.outer(residual @ direction, direction)
        picks.append(pick)
        nearest = np.minimum(nearest, ((points - points[pick]) ** 2).sum(axis=1))
    fixed = len(picks)
    while len(picks) < min(count, m):
        p = mass * nearest
        total = p.sum()
        if total <= 0.0:
            break
        pick = int(rng.choice(m, p=p / total))
        picks.append(pick)
        nearest = np.minimum(nearest, ((points - points[pick]) ** 2).sum(axis=1))
    live = len(picks)
    centers = np.empty((count, b))
    centers[:live] = points[picks]
    # Fewer distinct rows than virtual bones: the rest repeat the first (the solver re-seeds unused ones).
    centers[live:] = points[picks[0]]
    for _ in range(rounds if live > fixed else 0):
        dist = sq[:, None] - 2.0 * points @ centers[:live].T + (centers[:live] ** 2).sum(axis=1)[None]
        label = np.argmin(dist, axis=1)
        sums = np.zeros((live, b))
        np.add.at(sums, label, points * mass[:, None])
        weight = np.bincount(label, weights=mass, minlength=live)
        moved = weight > 0.0
        moved[:fixed] = False
        new = centers[:live].copy()
        new[moved] = sums[moved] / weight[moved, None]
        if np.allclose(new, centers[:live], atol=1e-12):
            break
        centers[:live] = new
    centers = _cap_rows(centers, cap)
    dist = sq[:, None] - 2.0 * points @ centers.T + (centers**2).sum(axis=1)[None]
    order = np.argsort(dist, axis=1, kind="stable")[:, :2]
    return centers, order[inverse, 0].astype(np.int32), order[inverse, 1].astype(np.int32)


def _cap_rows(rows: np.ndarray, cap: int) -> np.ndarray:
    """Keep the ``cap`` largest entries of each row, renormalised (rows stay on the simplex)."""
    if cap >= rows.shape[1]:
        return rows / rows.sum(axis=1, keepdims=True)
    drop = np.argsort(-rows, axis=1, kind="stable")[:, cap:]
    out = rows.copy()
    np.put_along_axis(out, drop, 0.0, axis=1)
    return out / out.sum(axis=1, keepdims=True)


class TwoLayerSolver:
    """The block coordinate descent on the device; owns every buffer of the loop.
    :func:`compress` sets it up and runs it."""

    def __init__(self, r, gram_q, virtual_count: int, cap: int, extrapolate: bool, global_candidates: int):
        d = r.device
        n = r.data.vertex_count
        b = r.transforms.shape[1]
        self.r = r
        self.gram_q = gram_q
        self.cap = cap
        self.extrapolate = extrapolate
        self.global_candidates = int(global_candidates)
        self.products, self.rig_sq = k2.rig_products(r.data.rest, r.indices, r.weights, gram_q)
        self.dict_t = wp.zeros((virtual_count, b), dtype=wp.float64, device=d)
        self.indices = wp.zeros((n, 2), dtype=wp.int32, device=d)
        self.coeffs = wp.zeros((n, 2), dtype=wp.float64, device=d)
        self.new_indices = wp.zeros_like(self.indices)
        self.new_coeffs = wp.zeros_like(self.coeffs)
        self.magnitudes = wp.zeros_like(self.coeffs)
        self.errors = wp.zeros(n, dtype=wp.float64, device=d)
        self.total = wp.zeros(1, dtype=wp.float64, device=d)
        self.extra = wp.full((n, self.global_candidates), -1, dtype=wp.int32, device=d)
        self.cross = wp.zeros((virtual_count, b), dtype=wp.mat44d, device=d)
        self.gram_v = wp.zeros((virtual_count, virtual_count), dtype=wp.mat44d, device=d)
        self.phi = wp.zeros((virtual_count, virtual_count), dtype=wp.mat44d, device=d)
        self.gamma = wp.zeros((virtual_count, b), dtype=wp.float64, device=d)
        self.picked = wp.zeros(n, dtype=wp.int32, device=d)
        self.step = k2.DictionaryStep(virtual_count, b, d)
        self.segments = None

    def start(self, dict0: np.ndarray, labels: np.ndarray, second: np.ndarray) -> None:
        self.dict_t.assign(wp.array(np.ascontiguousarray(dict0), dtype=wp.float64, device=self.r.device))
        init_idx = np.stack([labels, second], axis=1).astype(np.int32)
        init_coef = np.zeros(init_idx.shape)
        init_coef[:, 0] = 1.0
        self.indices.assign(wp.array(init_idx, dtype=wp.int32, device=self.r.device))
        self.coeffs.assign(wp.array(init_coef, dtype=wp.float64, device=self.r.device))

    def solve_a(self, screen: bool) -> float:
        """The coefficient update; returns the objective (sum over vertices)."""
        data = self.r.data
        k2.virtual_gram(self.dict_t, self.gram_q, cross=self.cross, out=self.gram_v)
        k2.solve_coefficients(
            data.rest, self.products, self.rig_sq, self.dict_t, self.gram_v, data.adj_offsets, data.adj,
            self.extra, self.indices, self.new_indices, self.new_coeffs, self.errors, extrapolate=self.extrapolate,
            partner_scan=screen,
        )
        self.indices, self.new_indices = self.new_indices, self.indices
        self.coeffs, self.new_coeffs = self.new_coeffs, self.coeffs
        wp.utils.array_sum(self.errors, out=self.total)
        return float(self.total.numpy()[0])

    def solve_d(self, sweeps: int) -> None:
        """The dictionary update from the current A, then re-seeding of unused virtual bones."""
        data = self.r.data
        v = self.dict_t.shape[0]
        k2.slot_magnitudes(self.coeffs, out=self.magnitudes)
        self.segments = build_segments(self.indices, self.magnitudes, v, out=self.segments)
        k2.dictionary_sums(data.rest, self.indices, self.coeffs, self.products, self.segments, self.phi, self.gamma)
        for _ in range(max(int(sweeps), 1)):
            self.step.run(self.gram_q, self.phi, self.gamma, self.dict_t, self.cap)
        if self.cap < self.dict_t.shape[1]:
            self.step.cap(self.gram_q, self.phi, self.gamma, self.dict_t, self.cap)
        k2.revive(
            self.phi, self.errors, self.r.indices, self.r.weights, self.picked, self.dict_t, self.indices, self.coeffs
        )

    def iterate(self, iterations: int, tolerance: float, global_every: int, sweeps: int, callback):
        n = self.r.data.vertex_count
        t = self.r.data.frame_count
        history: list[float] = []
        objective: list[float] = []
        every = max(int(global_every), 1)
        rounds = 0
        for it in range(max(int(iterations), 1)):
            if it > 0:
                self.solve_d(sweeps)
            sq = self.solve_a(screen=it % every == 0)
            objective.append(sq)
            e_rms = e_rms_from_sum(sq, n, t)
            if not np.isfinite(e_rms):
                raise SolveError(f"the compression diverged at iteration {it + 1} (non-finite error)")
            history.append(e_rms)
            rounds = it + 1
            if callback is not None:
                callback(rounds, e_rms)
            # Progress over one screening period (the rounds between scans gain less).
            if len(objective) > every:
                before = objective[-1 - every]
                if before - sq <= tolerance * every * before:
                    break
            if e_rms < 1e-6:
                break
        return history, rounds
