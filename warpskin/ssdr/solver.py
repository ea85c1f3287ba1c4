"""Part I: smooth skinning decomposition with rigid bones (Le & Deng 2012).

Orchestration only; the work is in the ``kernels_*.py`` files beside it.
Data flows one way: MeshAnimation -> device problem (:mod:`warpskin.problem`)
-> clustering (``clustering.py``) -> alternating transform / weight steps
(``steps.py``) -> :class:`~warpskin.model.Decomposition` (numpy).
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from typing import Callable

import numpy as np
import warp as wp

from ..animation import MeshAnimation, as_animation
from ..device import init_warp
from ..errors import InputError, SolveError
from ..kernels import common as kernels_common
from ..kernels import segments as kernels_segments
from ..kernels import sums as kernels_sums
from ..kernels.common import skin_errors
from ..kernels.launch import preload
from ..metrics import e_rms_from_sum, stats_from_sums
from ..model import Decomposition, Skeleton, Skinning
from ..problem import check_problem, normalised_frames, to_world, upload
from ..report import Report
from . import kernels_clustering, kernels_moments, kernels_rebalance, kernels_subspace, kernels_transforms
from . import kernels_lanes, kernels_weights
from . import kernels_correctives as kc
from .bonemodels import BONE_MODELS, BoneModelFitter
from .clustering import best_clustering
from .rebalance import apply_moves, dominant_bones, plan_moves
from .memory import check_decompose_memory
from .rounds import RoundRunner
from .steps import TransformFitter, WeightStep
from .stopping import REST_FROM, ROUND_CAP, TOLERANCE
from .subspace import SCREEN_RANK, Basis, build_subspace, sample_vertices, trajectory_basis

#: ``callback(iteration, e_rms)`` after every round.
ProgressCallback = Callable[[int, float], None]


def solve_modules(max_influences: int, device, moves: bool = True) -> list:
    """The Warp modules (and the per-size weight kernel) an :class:`SSDRSolver` runs, longest to build first.

    ``moves``: with the split/merge moves' module (``reseed_every`` > 0, the default).
    """
    cuda = wp.get_device(device).is_cuda
    weights_kernel = kernels_weights.weight_kernel(max_influences, by_bone=cuda)
    # Each device's transform update (kernels_transforms.transform_schedule), not the other's.
    other_update = kernels_transforms._update_transforms if cuda else kernels_transforms._update_transforms_lanes
    own = [k for k in own_module_kernels() if k is not other_update]
    return [weights_kernel, kernels_transforms, kernels_subspace, kernels_moments, kernels_common, kernels_segments,
            kernels_clustering, kc, *own, *([kernels_rebalance] if moves else []),
            *([] if cuda else [kernels_lanes, kernels_segments._count_segments])]  # fmt: skip


def own_module_kernels() -> list:
    """The solve's kernels that have a Warp module of their own (for their CUDA block size)."""
    return [kernels_transforms._update_transforms, kernels_transforms._update_transforms_lanes,
            kernels_transforms._update_unshared, kernels_moments._pair_moments, kernels_moments._transform_gram,
            kernels_sums._sum_chunks]  # fmt: skip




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
            screen_rank, swap_passes, momentum, reseed_every, reseed_fraction, init_seeds,
            init_merges, fit_rest, rest_pull: as in :func:`decompose`.
        rest_from: the round the rest fit starts at (default: round 20, or two
            thirds of a smaller cap; it also starts when the tolerance is first reached).
        momentum_max: the largest extrapolation fraction.
        graphs: run the rounds as replayed CUDA graphs (see :mod:`warpskin.ssdr.rounds`;
            default: ``WARPSKIN_GRAPHS`` if set, else off until checked on a GPU). Same results either way.
        reseed_trial: rounds a split/merge move runs before it is judged.
        reseed_idle: only bones under this fraction of the mean weight mass are moved.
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
        screen_rank: int | None = None,
        swap_passes: int = 2,
        momentum: float = 0.5,
        momentum_max: float = 2.0,
        reseed_every: int = 5,
        reseed_fraction: float = 0.2,
        reseed_trial: int = 2,
        reseed_idle: float = 0.5,
        bone_model: str = "rigid",
        graphs: bool | None = None,
        init_seeds: int = 1,
        init_merges: int | None = None,
        fit_rest: bool = True,
        rest_pull: float = 1e-2,
        rest_from: int | None = None,
    ):
        anim = as_animation(anim).validate(frames=False)  # the frames: checked by upload()
        # Moves start bones rigid: for rigid bones only (scaled/affine fitters keep per-bone state).
        self.reseed_every = int(reseed_every) if bone_model == "rigid" else 0
        self.reseed_fraction, self.reseed_trial, self.reseed_idle = float(reseed_fraction), int(reseed_trial), float(reseed_idle)
        self.graphs = graphs
        if int(init_seeds) < 1:
            raise InputError(f"`init_seeds` must be at least 1, got {init_seeds}")
        self.init_seeds = int(init_seeds)
        self.init_merges = None if init_merges is None else max(int(init_merges), 0)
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
        self.screen_rank = int(screen_rank or 0)  # 0: from the trajectory energy (build_subspace's "auto")
        self.device = init_warp(device)
        check_decompose_memory(anim, self.bones, self.max_influences, self.device, global_candidates=global_candidates)
        # On a fresh kernel cache, the solve's modules compile side by side here rather than
        # one at a time at their first launches (the same modules either way). On CUDA they load
        # at their first launches: loaded here, the horse's first solve was no faster (0.348-0.361
        # s against 0.342-0.343 s, benchmarks/first_solve.py on the H100); the command line loads
        # them beside the context's creation instead (pipeline.decompose_file).
        if self.device.is_cpu:
            preload(solve_modules(self.max_influences, self.device, moves=bool(self.reseed_every)), self.device)
        self.phases: dict[str, float] = {}
        self.fit_rest, self.rest_pull = bool(fit_rest), float(rest_pull)
        if not 0.0 < self.rest_pull < np.inf:  # at 0 a vertex whose blended bones collapse has no solution
            raise InputError(f"`rest_pull` must be a positive number, got {rest_pull}")
        self.rest_from = None if rest_from is None else int(rest_from)
        mark = time.perf_counter()
        self.subspace_fits = fast_init if fast_init is not None else anim.vertex_count * anim.frame_count > 2e7
        # Rankings need only screen_rank directions; subspace fits want all that hold the energy.
        keep = None if self.subspace_fits else self.screen_rank or "auto"
        picks = sample_vertices(anim.vertex_count)
        with wp.ScopedDevice(self.device), ThreadPoolExecutor(1, thread_name_prefix="warpskin-subspace") as pool:
            # The subspace's randomised SVD is host work (0.2-0.4 s at 1M x 1000 on the H100's
            # host): done on the host's copy of the sampled frames while the frames go up.
            basis = pool.submit(_host_basis, anim, picks, keep)
            self.data = upload(anim, self.device)
            # The input's rest points: what the fitted rest is pulled towards.
            self.prior_rest = wp.clone(self.data.rest) if self.fit_rest else self.data.rest
            self.fitter = TransformFitter(self.data, self.bones)
            self.subspace = build_subspace(self.data, basis=basis.result())
            # The clustering ranks bones in more directions where the trajectories need them (many
            # independent bones over many frames); the rounds' screening keeps SCREEN_RANK.
            self.cluster_rank = self.screen_rank or self.subspace.screen_rank
            if not self.screen_rank:
                self.screen_rank = min(SCREEN_RANK, self.subspace.rank)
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
                subspace=self.subspace, screen_rank=self.cluster_rank, subspace_fits=self.subspace_fits,
            )  # fmt: skip
            self.weights.start_from_labels(labels)
            if self.bone_model != "rigid":
                # Rigid clustering, then the alternation's transform step fits scaled or affine bones.
                self.fitter = BoneModelFitter(self.data, self.bones, self.bone_model)
            wp.synchronize_device(self.device)
        self.phases["init_seconds"] = time.perf_counter() - mark

    def iterate(self, *, iterations: int = ROUND_CAP, tolerance: float = TOLERANCE, callback: ProgressCallback | None = None) -> int:
        """Alternate the transform and weight steps; returns the rounds run.

        Stops after ``iterations`` rounds, when a round lowers the squared
        error by less than ``tolerance`` of it (and a split/merge move, if on,
        no longer pays), or when nothing is left to fit; a round whose kept momentum
        step gained too little is followed by a plain one before that is decided.
        Every ``reseed_every`` rounds, bones that earn least are moved onto the
        worst clusters (:mod:`warpskin.ssdr.rebalance`), kept only when the error
        after ``reseed_trial`` rounds beats the plain alternation's pace; there are
        no events after the first one that tries moves.
        """
        if self.transforms is None:
            raise RuntimeError("initialize() first")
        data = self.data
        start = time.perf_counter()
        self.accepted = 0
        self.reseeded = 0
        self.moves_tried = 0
        self.stopped_by = "cap"
        self._beta = self.momentum
        self._sq: list[float] = []
        self._rejected: set[int] = set()
        cap = max(int(iterations), 1)
        with wp.ScopedDevice(self.device):
            self._runner = RoundRunner(self, self.graphs)
            rounds = 0
            # Split/merge every reseed_every rounds (and at the tolerance) until an event has tried
            # moves, then never again. On the 20 shared runs (4 sequences x 10-100 bones) no later
            # event kept a move, neither scheduled (session 8) nor at the tolerance (session 12:
            # 7 of 7 undone), and each cost ~3 rounds of time.
            last_event, interval, moving = 0, self.reseed_every, self.reseed_every > 0
            resting = plain = False
            gram = wp.empty((self.bones, self.bones), dtype=wp.mat44d) if self.fit_rest else None
            rest_from = min(REST_FROM, (2 * cap) // 3) if self.rest_from is None else self.rest_from
            while rounds < cap:
                screen = self.global_candidates > 0 and rounds % self.global_every == 0
                resting = resting or (self.fit_rest and rounds >= rest_from)
                if resting:
                    kc.fit_rest(data.frames, self.prior_rest, self.weights.indices, self.weights.weights,
                                self.transforms, data.rest, pull=self.rest_pull, gram=gram,
                                rhs=self.weights.rest_rhs)  # fmt: skip
                sq, extrapolated = self._round(first=rounds == 0, screen=screen, plain=plain)
                rounds += 1
                self._record(sq, rounds, start, callback)
                e_rms = self.history[-1]
                if e_rms < 1e-4:
                    self.stopped_by = "exact"
                    break  # an exact rig: E_RMS ~ 1e-4 is float32 round-off
                gain = self._sq[-2] - sq if len(self._sq) > 1 else np.inf
                converged = gain <= tolerance * self._sq[-2] if len(self._sq) > 1 else False
                # A kept momentum step only has to beat the last error, so it can gain next to
                # nothing where the plain step would still gain much (an extrapolation too long):
                # a plain round decides convergence.
                plain = converged and extrapolated
                if plain:
                    continue
                due = moving and rounds - last_event >= interval
                room = cap - rounds >= self.reseed_trial + 2
                if (due or (moving and converged)) and room:
                    last_event = rounds
                    outcome, rounds = self._try_moves(rounds, gain, start, callback)
                    if outcome != "skipped":
                        moving = False
                    if outcome == "kept":
                        continue
                    if outcome == "skipped":
                        interval *= 2  # nothing to move, or too early to judge: look again later
                if converged:
                    if self.fit_rest and not resting:
                        resting = True
                        continue
                    self.stopped_by = "tolerance"
                    break
            self._runner.close()
            wp.synchronize_device(self.device)
        self.round_steps = dict(self._runner.counts)
        self.phases["iterate_seconds"] = time.perf_counter() - start
        return rounds

    def _record(self, sq: float, rounds: int, start: float, callback: ProgressCallback | None) -> None:
        e_rms = e_rms_from_sum(sq, self.data.vertex_count, self.data.frame_count)
        if not np.isfinite(e_rms):
            raise SolveError(f"the solve diverged at iteration {rounds} (non-finite error)")
        self._sq.append(sq)
        self.history.append(e_rms)
        self.history_seconds.append(time.perf_counter() - start)
        if callback is not None:
            callback(rounds, e_rms)

    def _round(self, *, first: bool, screen: bool, plain: bool = False) -> tuple[float, bool]:
        """One round: transforms for the current weights, then weights for them (with
        momentum unless ``plain``), eagerly or as replayed graphs
        (:class:`~warpskin.ssdr.rounds.RoundRunner`). Returns the squared error and
        whether the round kept an extrapolated (momentum) step."""
        previous = self._sq[-1] if self._sq else None
        beta = 0.0 if first or plain else self._beta
        sq, accepted = self._runner.run(fit=not first, beta=beta, previous=previous, screen=screen)
        if accepted:
            self._beta = min(self._beta * 1.5, self.momentum_max)
            self.accepted += 1
        elif accepted is not None or (plain and self._beta > 0.0):
            self._beta = self.momentum * 0.5  # rejected, or too long to judge: start again shorter
        return sq, bool(accepted)

    def _try_moves(self, rounds: int, gain: float, start: float, callback) -> tuple[str, int]:
        """One split/merge event after a weight solve; returns (outcome, rounds now), the
        outcome ``"kept"`` (some move kept), ``"rejected"`` (moves tried, none kept) or
        ``"skipped"`` (nothing to move, or the alternation's pace too fast to judge one).

        All planned moves run together for ``reseed_trial`` rounds; each is then
        judged on its own vertices (its target's and its freed bone's clusters):
        kept when their error fell by more than their share of the plain
        alternation's pace. Moves not kept get their two bones' motions back,
        and the weights are solved once more; no move kept: everything restored.
        When that pace is so fast that no region could beat it (``pace >= 1``),
        the event is decided without the trial (the same rejection, at no cost).
        """
        step = self.weights
        moves = max(1, int(np.ceil(self.bones * self.reseed_fraction)))
        # Copies: on the CPU device ``numpy()`` is a view of buffers the trial overwrites.
        idx, w, err0 = step.indices.numpy().copy(), step.weights.numpy().copy(), step.errors.numpy().copy()
        pairs = plan_moves(idx, w, err0, self.bones, moves, exclude=self._rejected, idle=self.reseed_idle)
        if not pairs:
            return "skipped", rounds
        sq0, beta0 = self._sq[-1], self._beta
        pace = (self.reseed_trial + 1) * max(gain, 0.0) / max(sq0, 1e-300)
        if pace >= 1.0:
            # A move is kept when its region's error falls below (1 - pace) of what it was: below
            # zero here, so none can be. Rejected untried, as the trial would have rejected it
            # (same clusters barred, same state: the run goes on exactly as after the trial).
            self._rejected.update(t for _, t in pairs)
            return "skipped", rounds
        rest = self.data.rest.numpy()
        dominant = dominant_bones(idx, w)
        kept_rhs = step.rest_rhs
        saved = [wp.clone(a) for a in (step.indices, step.weights, step.errors, step.extra)]
        saved_rhs = wp.clone(kept_rhs) if kept_rhs is not None else None
        old = self.transforms.numpy().copy()
        moved = apply_moves(old, dominant, rest, self.data.frames, pairs)
        self.transforms.assign(moved)
        self.moves_tried += len(pairs)
        screen = self.global_candidates > 0
        # Weights first (every vertex may take a moved bone), then plain rounds: no momentum across the jump.
        self._beta = 0.0
        sq = step.solve(self.transforms, screen=screen)
        for _ in range(self.reseed_trial):
            sq, _ = self._round(first=False, screen=False)
        # Each cluster's error before and after, in one pass each (not two masks of N per move:
        # 20 moves at 1M vertices were 0.1 s); a move's region is its two clusters.
        before = np.bincount(dominant, weights=err0, minlength=self.bones)
        after = np.bincount(dominant, weights=step.errors.numpy(), minlength=self.bones)
        kept = [(v, t) for v, t in pairs if after[v] + after[t] < (before[v] + before[t]) * (1.0 - pace)]
        # A cluster whose split did not pay is not tried again until some move is kept.
        self._rejected = set() if kept else self._rejected
        self._rejected.update(t for v, t in pairs if (v, t) not in kept)
        extra = 0
        if kept and len(kept) < len(pairs):
            # Back to the old motions for the moves that did not pay, then weights for the mix.
            now = self.transforms.numpy().copy()
            for victim, target in set(pairs) - set(kept):
                now[:, [victim, target]] = old[:, [victim, target]]
            self.transforms.assign(now)
            sq = step.solve(self.transforms, screen=screen)
            extra = 1
        if kept and sq < sq0:
            for _ in range(self.reseed_trial + 1 + extra):
                rounds += 1
                self._record(sq, rounds, start, callback)
            self._beta = self.momentum
            self.reseeded += len(kept)
            return "kept", rounds
        # Nothing kept: all back as it was; the trial's rounds are not counted (only their time).
        for a, b in zip((step.indices, step.weights, step.errors, step.extra), saved):
            wp.copy(a, b)
        if saved_rhs is not None:
            wp.copy(kept_rhs, saved_rhs)
        step.rest_rhs = kept_rhs
        self.transforms.assign(old)
        self._beta = beta0
        return "rejected", rounds

    def result(self, *, rounds: int, tolerance: float, seed: int, seconds: float) -> Decomposition:
        """The current model in world units, with its report."""
        data, step = self.data, self.weights
        with wp.ScopedDevice(self.device):
            sq_sum, sq_max = skin_errors(data.frames, data.rest, step.indices, step.weights, self.transforms)
            # The fitted rest back in world units (the input's exactly when it was not fitted).
            rest = data.rest.numpy() * data.scale + np.asarray(data.center) if self.fit_rest else self.anim.rest.copy()
            skinning = Skinning(
                rest=rest,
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
            stopped_by=getattr(self, "stopped_by", None),
            device=str(self.device), seconds=seconds, bone_model=None if self.bone_model == "rigid" else self.bone_model,
            **rest_shift(rest, self.anim.rest, data.scale) if self.fit_rest else {}, **self.phases,
        )  # fmt: skip
        skeleton = Skeleton.free_bones(bone_centers(skinning))
        axes = getattr(self.fitter, "axes", None)
        if self.bone_model == "scaled" and axes is not None:
            skeleton.bind_transforms[:, :3, :3] = axes  # each bone's scale frame
        return Decomposition(self.anim, skinning, skeleton, report)

    def solve(
        self, *, iterations: int = ROUND_CAP, tolerance: float = TOLERANCE, seed: int = 0, init_rounds: int = 10,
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
    iterations: int = ROUND_CAP,
    tolerance: float = TOLERANCE,
    device: str = "cpu",
    seed: int = 0,
    transform_sweeps: int = 2,
    init_rounds: int = 10,
    global_candidates: int = 4,
    global_every: int = 2,
    fast_init: bool | None = None,
    screen_rank: int | None = None,
    swap_passes: int = 2,
    momentum: float = 0.5,
    callback: ProgressCallback | None = None,
    bone_model: str = "rigid",
    reseed_every: int = 5,
    reseed_fraction: float = 0.2,
    init_seeds: int = 1,
    init_merges: int | None = None,
    fit_rest: bool = True,
    rest_pull: float = 1e-2,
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
        iterations: most rounds of (transforms, weights): a bound for runs that keep
            gaining; the tolerance ends the usual run first.
        tolerance: stop when a round improves the squared error by less than this
            fraction (1e-2: a round then buys under 0.5% of E_RMS; 1e-3 runs 2-3x longer
            for a few percent more).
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
            for a vertex (rankings only: every kept fit is exact). Default: 12,
            and for the clustering more where the trajectories need them
            (:data:`warpskin.ssdr.subspace.SCREEN_RESIDUAL`).
        swap_passes: when a vertex's best weights use more than K bones, its K
            bones are chosen by truncation, then by this many sweeps of a swap
            search (one bone out, one in among those the vertex's unconstrained optimum
            uses, kept when the error drops; 0: truncation only).
        momentum: from the third round, the weights are solved for the fitted
            transforms extrapolated by this fraction of their last step (rotations
            kept rigid); kept when the error drops (the fraction then grows, up to
            2), else undone and solved again unextrapolated. 0: plain alternation.
        callback: called as ``callback(iteration, e_rms)`` after every round.
        bone_model: ``"rigid"``; ``"scaled"`` (also a per-axis scale, exact in UsdSkel)
            or ``"affine"`` (flex bones, not writable): see :mod:`warpskin.ssdr.bonemodels`.
        reseed_every: split/merge every this many rounds (and when the tolerance
            is reached): up to ``reseed_fraction`` x B bones of least weight mass
            (under half the mean) are moved onto the worse-fitted half of the
            clusters of largest error, each kept only when, after two rounds, its
            vertices' error fell faster than the plain alternation's pace, else
            undone. No events follow the first one that tries moves (an event with
            nothing to move, or too early to judge, doubles the interval). 0: off.
        reseed_fraction: the most bones moved at a time, as a fraction of B.
        init_seeds: clusterings tried (far-pair split at ``seed``, rest-pose split at
            ``seed``, far-pair at ``seed + 1``, ...: :func:`~warpskin.ssdr.clustering.candidate_starts`);
            the one whose first weight solve fits best starts the alternation (each
            costs one clustering). 1: the far-pair run at ``seed`` alone.
        init_merges: merge-split moves after each run's hierarchical splits (each
            state reached is a candidate; about +25% of the clustering's time each).
            Default (None): 2 for few poses (at most 15 frames) or a mesh of several
            parts, where they pay, else 0 (:func:`~warpskin.ssdr.clustering.default_merges`).
            0 with ``init_seeds=1``: the plain far-pair clustering, as before these options.
        fit_rest: also fit the rest points, from round 20 (two thirds of a smaller
            ``iterations``; or when the tolerance is first reached): before each round, each vertex's
            rest point becomes the one its blended bones carry closest to its
            trajectory (pulled towards the input's by ``rest_pull``). The result's
            ``skinning.rest`` (the written mesh's points) then differs from
            ``anim.rest`` by about 0.1% of the diagonal (``report.rest_shift``).
            False: the input's rest points are kept exactly.
        rest_pull: how strongly the fitted rest is held to the input's, as a
            fraction of the frames' own weight (it pins the one motion the data
            cannot see: all bones and the rest moving together).

    Returns:
        A :class:`~warpskin.model.Decomposition` with free (unparented) bones;
        its :class:`~warpskin.report.Report` holds E_RMS, max error, the
        per-frame curve, the history, the phases' seconds and the settings.
    """
    started = time.perf_counter()
    solver = SSDRSolver(
        anim, bones, max_influences=max_influences, device=device, transform_sweeps=transform_sweeps,
        global_candidates=global_candidates, global_every=global_every, fast_init=fast_init, screen_rank=screen_rank,
        swap_passes=swap_passes, momentum=momentum, bone_model=bone_model, reseed_every=reseed_every,
        reseed_fraction=reseed_fraction, init_seeds=init_seeds, init_merges=init_merges, fit_rest=fit_rest,
        rest_pull=rest_pull,
    )  # fmt: skip
    return solver.solve(iterations=iterations, tolerance=tolerance, seed=seed, init_rounds=init_rounds,
                        callback=callback, started=started)  # fmt: skip


def rest_shift(rest: np.ndarray, given: np.ndarray, diagonal: float) -> dict:
    """How far the fitted rest points are from the given ones: mean and largest
    vertex distance, 1000 x distance / diagonal (the E_RMS scale)."""
    distance = np.linalg.norm(rest - given, axis=1) * (1000.0 / diagonal) if len(rest) else np.zeros(1)
    return {"rest_shift": float(distance.mean()), "rest_shift_max": float(distance.max())}


def _host_basis(anim: MeshAnimation, picks: np.ndarray, keep) -> Basis | None:
    """The trajectory basis from the host's copy of the sampled frames; None where they are
    not finite (upload() then refuses the frames, naming the first bad one)."""
    sample = normalised_frames(anim, picks)
    return trajectory_basis(sample, keep=keep) if np.isfinite(sample).all() else None


def bone_centers(skinning: Skinning) -> np.ndarray:
    """Weighted rest centroid of each bone's vertices (where its joint is drawn), [B, 3]."""
    b = skinning.bone_count
    flat_idx = skinning.indices.reshape(-1)
    w = skinning.weights
    mass = np.bincount(flat_idx, weights=w.reshape(-1), minlength=b)
    # w_vk * x_vc by broadcasting, not by repeating the rest points K times: the same products in
    # the same order (0.13-0.29 s -> 0.07 s at a million vertices on the 2-core VM).
    moments = [np.bincount(flat_idx, weights=(w * skinning.rest[:, c, None]).ravel(), minlength=b) for c in range(3)]
    centers = np.stack(moments, axis=1)
    fallback = skinning.rest.mean(axis=0)
    safe = mass > 0
    centers[safe] /= mass[safe, None]
    centers[~safe] = fallback
    return centers
