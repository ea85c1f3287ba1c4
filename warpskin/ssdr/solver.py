"""Part I: smooth skinning decomposition with rigid bones (Le & Deng 2012).

Orchestration only; the work is in the ``kernels_*.py`` files beside it.
Data flows one way: MeshAnimation -> device problem (:mod:`warpskin.problem`)
-> clustering (``clustering.py``) -> alternating transform / weight steps
(``steps.py``) -> :class:`~warpskin.model.Decomposition` (numpy).
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np
import warp as wp

from ..animation import MeshAnimation, as_animation
from ..device import init_warp
from ..errors import InputError, SolveError
from ..kernels.common import skin_errors
from ..metrics import e_rms_from_sum, stats_from_sums
from ..model import Decomposition, Skeleton, Skinning
from ..problem import check_problem, to_world, upload
from ..report import Report
from .bonemodels import BONE_MODELS, BoneModelFitter
from .clustering import best_clustering
from .memory import check_decompose_memory
from . import kernels_transforms as kt
from .steps import TransformFitter, WeightStep
from .subspace import build_subspace

#: ``callback(iteration, e_rms)`` after every round.
ProgressCallback = Callable[[int, float], None]


class SSDRSolver:
    """SSDR on one device: owns the problem on the device and both steps' buffers.

    ``SSDRSolver(anim, bones, ...).solve(...)`` is :func:`decompose`; the
    class is there to run the phases one by one (:meth:`initialize`,
    :meth:`iterate`, :meth:`result`) or to time them.

    Args:
        anim: the animation (see :func:`warpskin.load_animation`), or a list of
            takes of one character (joined with :func:`warpskin.animation.join_clips`).
        bones: number of bones B (1 <= B <= vertex count).
        max_influences: K, the most bones per vertex.
        device: Warp device, ``"cpu"`` or ``"cuda:0"``.
        transform_sweeps, global_candidates, global_every, fast_init,
            screen_rank, swap_passes, momentum, init_seeds, init_merges: as in :func:`decompose`.
        momentum_max: the largest extrapolation fraction.
    """

    def __init__(
        self,
        anim: MeshAnimation,
        bones: int,
        *,
        max_influences: int = 4,
        device: str = "cpu",
        transform_sweeps: int = 2,
        global_candidates: int = 4,
        global_every: int = 2,
        fast_init: bool | None = None,
        screen_rank: int = 12,
        swap_passes: int = 2,
        momentum: float = 0.5,
        momentum_max: float = 2.0,
        reseed_every: int = 0,
        bone_model: str = "rigid",
        idle_fraction: float = 0.1,
        init_seeds: int = 1,
        init_merges: int = 2,
    ):
        anim = as_animation(anim).validate()
        self.reseed_every, self.idle_fraction = int(reseed_every), float(idle_fraction)
        if int(init_seeds) < 1:
            raise InputError(f"`init_seeds` must be at least 1, got {init_seeds}")
        self.init_seeds, self.init_merges = int(init_seeds), max(int(init_merges), 0)
        if bone_model != "rigid" and bone_model not in BONE_MODELS:
            raise InputError(f"`bone_model` must be 'rigid', 'scaled' or 'affine', got {bone_model!r}")
        self.bone_model = bone_model
        # The extrapolated step keeps rotations rigid: for rigid bones only.
        self.momentum = float(momentum) if bone_model == "rigid" else 0.0
        self.momentum_max = float(momentum_max)
        check_problem(anim, bones, max_influences)
        if not 0 <= int(global_candidates) <= 8:
            raise ValueError(f"global_candidates must be in [0, 8], got {global_candidates}")
        self.anim = anim
        self.bones = int(bones)
        self.max_influences = int(min(max_influences, bones))
        self.transform_sweeps = int(transform_sweeps)
        self.global_candidates = int(global_candidates)
        self.global_every = max(int(global_every), 1)
        self.screen_rank = int(screen_rank)
        self.device = init_warp(device)
        check_decompose_memory(anim, self.bones, self.max_influences, self.device, global_candidates=global_candidates)
        self.phases: dict[str, float] = {}
        mark = time.perf_counter()
        with wp.ScopedDevice(self.device):
            self.data = upload(anim, self.device)
            self.fitter = TransformFitter(self.data, self.bones)
            self.subspace_fits = fast_init if fast_init is not None else anim.vertex_count * anim.frame_count > 2e7
            # Rankings need only screen_rank directions; subspace fits want all that hold the energy.
            self.subspace = build_subspace(self.data, keep=None if self.subspace_fits else self.screen_rank)
            self.weights = WeightStep(self.data, self.subspace, self.bones, self.max_influences,
                                      extra_candidates=self.global_candidates, screen_rank=self.screen_rank,
                                      swap_passes=swap_passes)  # fmt: skip
            wp.synchronize_device(self.device)
        self.phases["upload_seconds"] = time.perf_counter() - mark
        self.transforms: wp.array | None = None
        self.history: list[float] = []
        self.history_seconds: list[float] = []

    def initialize(self, *, seed: int = 0, rounds: int = 10, init_seeds: int | None = None) -> None:
        """Clustering: every vertex on one of exactly B bones, their motions fitted.

        ``init_seeds`` (default: the solver's) clusterings are made and the one whose
        first weight solve fits best is kept (see :func:`~warpskin.ssdr.clustering.best_clustering`).
        """
        mark = time.perf_counter()
        count = self.init_seeds if init_seeds is None else int(init_seeds)

        def score(labels, transforms) -> float:
            # The alternation's own first step: K-sparse weights for these bones.
            self.weights.start_from_labels(labels)
            return self.weights.solve(transforms, screen=self.global_candidates > 0)

        with wp.ScopedDevice(self.device):
            labels, self.transforms, *self.init_winner = best_clustering(
                self.data, self.bones, score, seed=seed, candidates=count, merges=self.init_merges, rounds=rounds,
                fitter=self.fitter,
                subspace=self.subspace, screen_rank=self.screen_rank, subspace_fits=self.subspace_fits,
            )  # fmt: skip
            self.weights.start_from_labels(labels)
            if self.bone_model != "rigid":
                # Rigid clustering, then the alternation's transform step fits scaled or affine bones.
                self.fitter = BoneModelFitter(self.data, self.bones, self.bone_model)
            wp.synchronize_device(self.device)
        self.phases["init_seconds"] = time.perf_counter() - mark

    def iterate(self, *, iterations: int = 30, tolerance: float = 1e-3, callback: ProgressCallback | None = None) -> int:
        """Alternate the transform and weight steps; returns the rounds run.

        Stops after ``iterations`` rounds, when a round lowers the squared
        error by less than ``tolerance`` of it, or when nothing is left to fit.
        """
        if self.transforms is None:
            raise RuntimeError("initialize() first")
        data, step = self.data, self.weights
        start = time.perf_counter()
        previous = None
        rounds = 0
        beta = self.momentum
        self.accepted = 0
        self.reseeded = 0
        forced_screen = False
        with wp.ScopedDevice(self.device):
            self._used = wp.empty_like(self.transforms)
            self._trial = wp.empty_like(self.transforms)
            for it in range(max(int(iterations), 1)):
                if it > 0:
                    wp.copy(self._used, self.transforms)
                    self.fitter.fit(step.indices, step.weights, self.bones, self.transforms, self.transform_sweeps)
                screen = self.global_candidates > 0 and (it % self.global_every == 0 or forced_screen)
                forced_screen = False
                if beta > 0.0 and previous is not None:
                    # Momentum: go on past the fitted transforms along the last step; kept
                    # only when the weights solved for them lower the error, else undone.
                    kt.extrapolate_rigid(self.transforms, self._used, beta, out=self._trial)
                    sq = step.solve(self._trial, screen=screen)
                    if sq < previous:
                        wp.copy(self.transforms, self._trial)
                        beta = min(beta * 1.5, self.momentum_max)
                        self.accepted += 1
                    else:
                        step.undo()
                        sq = step.solve(self.transforms, screen=screen)
                        beta = self.momentum * 0.5
                else:
                    sq = step.solve(self.transforms, screen=screen)
                e_rms = e_rms_from_sum(sq, data.vertex_count, data.frame_count)
                if not np.isfinite(e_rms):
                    raise SolveError(f"the solve diverged at iteration {it + 1} (non-finite error)")
                self.history.append(e_rms)
                self.history_seconds.append(time.perf_counter() - start)
                rounds = it + 1
                if callback is not None:
                    callback(rounds, e_rms)
                # Relative progress, or nothing left to fit (an exact rig: E_RMS ~ 1e-4 is float32 round-off).
                if (previous is not None and previous - sq <= tolerance * previous) or e_rms < 1e-4:
                    break
                previous = sq
                if self.reseed_every > 0 and rounds % self.reseed_every == 0 and rounds <= iterations * 2 // 3:
                    if reseed_idle_bones(self, self.idle_fraction) > 0:
                        # The error jumps up for a round or two: no momentum, no stop on it.
                        previous = None
                        forced_screen = True
            wp.synchronize_device(self.device)
        self.phases["iterate_seconds"] = time.perf_counter() - start
        return rounds

    def result(self, *, rounds: int, tolerance: float, seed: int, seconds: float) -> Decomposition:
        """The current model in world units, with its report."""
        data, step = self.data, self.weights
        with wp.ScopedDevice(self.device):
            sq_sum, sq_max = skin_errors(data.frames, data.rest, step.indices, step.weights, self.transforms)
            skinning = Skinning(
                rest=self.anim.rest.copy(),
                indices=step.indices.numpy(),
                weights=step.weights.numpy(),
                transforms=to_world(self.transforms.numpy(), data.center, data.scale),
            )
        stats = stats_from_sums(sq_sum, float(np.sqrt(sq_max.max())), self.anim.vertex_count, 1.0)
        report = Report(
            e_rms=stats.e_rms, max_error=stats.max_error, frame_e_rms=[float(x) for x in stats.frame_e_rms],
            history=list(self.history), history_seconds=list(self.history_seconds),
            vertices=self.anim.vertex_count, frames=self.anim.frame_count, bones=self.bones,
            max_influences=self.max_influences, iterations=rounds, tolerance=tolerance, seed=seed,
            device=str(self.device), seconds=seconds, bone_model=None if self.bone_model == "rigid" else self.bone_model,
            **self.phases,
        )  # fmt: skip
        skeleton = Skeleton.free_bones(bone_centers(skinning))
        axes = getattr(self.fitter, "axes", None)
        if self.bone_model == "scaled" and axes is not None:
            skeleton.bind_transforms[:, :3, :3] = axes  # each bone's scale frame
        return Decomposition(self.anim, skinning, skeleton, report)

    def solve(
        self, *, iterations: int = 30, tolerance: float = 1e-3, seed: int = 0, init_rounds: int = 10,
        callback: ProgressCallback | None = None, started: float | None = None,
    ) -> Decomposition:  # fmt: skip
        """Initialize, iterate, and return the result (``started``: when the timing began)."""
        started = time.perf_counter() if started is None else started
        self.initialize(seed=seed, rounds=init_rounds)
        rounds = self.iterate(iterations=iterations, tolerance=tolerance, callback=callback)
        return self.result(rounds=rounds, tolerance=tolerance, seed=seed, seconds=time.perf_counter() - started)


def decompose(
    anim: MeshAnimation | list[MeshAnimation],
    bones: int,
    *,
    max_influences: int = 4,
    iterations: int = 30,
    tolerance: float = 1e-3,
    device: str = "cpu",
    seed: int = 0,
    transform_sweeps: int = 2,
    init_rounds: int = 10,
    global_candidates: int = 4,
    global_every: int = 2,
    fast_init: bool | None = None,
    screen_rank: int = 12,
    swap_passes: int = 2,
    momentum: float = 0.5,
    callback: ProgressCallback | None = None,
    bone_model: str = "rigid",
    init_seeds: int = 1,
    init_merges: int = 2,
) -> Decomposition:
    """SSDR: rigid bones and K-sparse skinning weights that reproduce ``anim``.

    Alternates per-frame rigid transform updates (Gauss-Seidel over bones,
    weighted absolute orientation from per-bone moments) with per-vertex
    weight solves (non-negative, affine, at most ``max_influences``
    nonzeros, exact), after a clustering initialisation that gives exactly
    ``bones`` bones.

    Args:
        anim: the animation (see :func:`warpskin.load_animation`), or a list of
            takes of one character: one rest pose, one set of weights fitted to
            the frames of all, each take keeping its own bone motion and time
            codes (``result.animation.clips``; written as a ``clip`` variant set).
        bones: number of bones B (1 <= B <= vertex count).
        max_influences: K, the most bones per vertex.
        iterations: most rounds of (transforms, weights).
        tolerance: stop when a round improves the squared error by less than this fraction.
        device: Warp device, ``"cpu"`` or ``"cuda:0"``.
        seed: seeds the clustering; the same seed on the same device gives the same result.
        transform_sweeps: Gauss-Seidel sweeps over the bones per transform update.
        init_rounds: k-means rounds after each split of the clustering.
        global_candidates: per vertex, this many best single-bone fits over all
            bones join its weight candidates (0: mesh neighbours' bones only).
        global_every: refresh those global candidates every this many rounds.
        fast_init: fit the clustering's motions in the trajectory subspace
            (much cheaper for long sequences; a slightly different start);
            default: when vertices x frames exceeds 2e7.
        screen_rank: leading trajectory-subspace directions used to rank bones
            for a vertex (rankings only: every kept fit is exact).
        swap_passes: when a vertex's best weights use more than K bones, its K
            bones are chosen by truncation, then by this many sweeps of a swap
            search (one bone out, one in, kept when the error drops; 0: truncation only).
        momentum: from the third round, the weights are solved for the fitted
            transforms extrapolated by this fraction of their last step (rotations
            kept rigid); kept when the error drops (the fraction then grows, up to
            2), else undone and solved again unextrapolated. 0: plain alternation.
        callback: called as ``callback(iteration, e_rms)`` after every round.
        bone_model: ``"rigid"``; ``"scaled"`` (also a per-axis scale, exact in UsdSkel)
            or ``"affine"`` (flex bones, not writable): see :mod:`warpskin.ssdr.bonemodels`.
        init_seeds: clusterings tried (far-pair split at ``seed``, rest-pose split at
            ``seed``, far-pair at ``seed + 1``, ...: :func:`~warpskin.ssdr.clustering.candidate_starts`);
            the one whose first weight solve fits best starts the alternation (each
            costs one clustering). 1: the far-pair run at ``seed`` alone.
        init_merges: merge-split moves after each run's hierarchical splits (each
            state reached is a candidate; about +25% of the clustering's time each).
            0 with ``init_seeds=1``: the plain far-pair clustering, as before these options.

    Returns:
        A :class:`~warpskin.model.Decomposition` with free (unparented) bones;
        its :class:`~warpskin.report.Report` holds E_RMS, max error, the
        per-frame curve, the history, the phases' seconds and the settings.
    """
    started = time.perf_counter()
    solver = SSDRSolver(
        anim, bones, max_influences=max_influences, device=device, transform_sweeps=transform_sweeps,
        global_candidates=global_candidates, global_every=global_every, fast_init=fast_init, screen_rank=screen_rank,
        swap_passes=swap_passes, momentum=momentum, bone_model=bone_model, init_seeds=init_seeds,
        init_merges=init_merges,
    )  # fmt: skip
    return solver.solve(iterations=iterations, tolerance=tolerance, seed=seed, init_rounds=init_rounds,
                        callback=callback, started=started)  # fmt: skip


def reseed_idle_bones(solver: SSDRSolver, idle_fraction: float) -> int:
    """Move bones that carry little weight to where the error is largest; returns how many.

    A bone is idle when its weight mass ``sum_i w_ij^2`` is below ``idle_fraction``
    of the mean. Each idle bone (at most B/10 a call) is given the rigid motion of
    the two-ring around the worst-explained vertex not yet near another re-seed
    (Kabsch per frame, numpy on a few dozen points); the next weight solve, with
    fresh global candidates, moves vertices onto it and off its old ones.
    """
    step, data, b = solver.weights, solver.data, solver.bones
    if b < 2:
        return 0
    idx, w = step.indices.numpy(), step.weights.numpy()
    mass = np.bincount(idx.ravel(), weights=(w * w).ravel(), minlength=b)
    idle = [int(j) for j in np.argsort(mass, kind="stable") if mass[j] < idle_fraction * mass.mean()]
    idle = idle[: max(1, b // 10)]
    if not idle:
        return 0
    if not hasattr(solver, "_host"):
        solver._host = (data.adj_offsets.numpy(), data.adj.numpy(), data.rest.numpy(), data.frames.numpy())
    offsets, adj, rest, frames = solver._host
    err = step.errors.numpy().copy()
    full = solver.transforms.numpy()

    def ring(seeds: np.ndarray) -> np.ndarray:
        parts = [adj[offsets[i] : offsets[i + 1]] for i in seeds]
        return np.unique(np.concatenate([seeds] + parts))

    made = 0
    for j in idle:
        if not np.isfinite(err).any() or err.max() <= 0.0:
            break
        region = ring(ring(np.array([int(np.argmax(err))])))
        if region.size < 3:
            err[region] = -np.inf
            continue
        p = rest[region]
        q = frames[:, region].astype(np.float64)  # [T, n, 3]
        pc, qc = p - p.mean(axis=0), q - q.mean(axis=1, keepdims=True)
        h = np.einsum("tni,nj->tij", qc, pc)
        u, _, vt = np.linalg.svd(h)
        d = np.sign(np.linalg.det(u @ vt))
        u[:, :, 2] *= d[:, None]
        r = u @ vt
        full[:, j, :3, :3] = r
        full[:, j, :3, 3] = q.mean(axis=1) - np.einsum("tij,j->ti", r, p.mean(axis=0))
        err[ring(region)] = -np.inf
        made += 1
    solver.transforms.assign(full)
    solver.reseeded += made
    return made


def bone_centers(skinning: Skinning) -> np.ndarray:
    """Weighted rest centroid of each bone's vertices (where its joint is drawn), [B, 3]."""
    b = skinning.bone_count
    flat_idx = skinning.indices.reshape(-1)
    flat_w = skinning.weights.reshape(-1)
    pts = np.repeat(skinning.rest, skinning.max_influences, axis=0)
    mass = np.bincount(flat_idx, weights=flat_w, minlength=b)
    centers = np.stack([np.bincount(flat_idx, weights=flat_w * pts[:, c], minlength=b) for c in range(3)], axis=1)
    fallback = skinning.rest.mean(axis=0)
    safe = mass > 0
    centers[safe] /= mass[safe, None]
    centers[~safe] = fallback
    return centers
