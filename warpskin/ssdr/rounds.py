"""One round of the SSDR alternation, launched eagerly or replayed as graphs.

A round fits the transforms to the current weights, then solves the weights
for them. With momentum, the weights are first solved for the extrapolated
transforms (the *trial*); the trial is kept when it lowers the error
(*accept*), else undone and the weights solved again for the fitted
transforms (*reject*).

On CUDA a small mesh's round is some thirty short kernels, so launching them
costs more than running them. With graphs on, each kind of step (plain round,
trial, accept, reject; with and without the bone screening) is captured once
as a CUDA graph and then replayed: the only host work left in a round is the
read of its squared error (one more after a reject) and the choice between
the two graphs. To be capturable, a step allocates nothing and waits for
nothing: buffers are fixed (the new weights are copied over the current ones
instead of swapping the two), the momentum fraction lives on the device, and
the transform fit and weight solve keep their scratch between calls
(:class:`~warpskin.ssdr.steps.TransformFitter`,
:meth:`~warpskin.ssdr.steps.WeightStep.solve_next`). The first use of each
step runs eagerly (it loads the kernels and sizes the libraries' scratch);
the second captures it. The results are those of the eager rounds, bit for bit.
"""

from __future__ import annotations

import os
from typing import Callable

import warp as wp

from . import kernels_transforms as kt
from .steps import TransformFitter, WeightStep


def graphs_wanted(device, graphs: bool | None = None) -> bool:
    """Whether rounds run as graphs: ``graphs`` if given, else ``WARPSKIN_GRAPHS``
    (``0``/``1``) if set, else off. CUDA graphs also need the device's memory
    pool (the sum and sort of a round take their temporary memory from it).

    Off by default until a run on a GPU has checked them: they are bit for bit
    the eager rounds on the CPU (``tests/test_graphs.py``), but have not yet run
    on CUDA (``benchmarks/graphs.py --device cuda:0`` checks and times both)."""
    device = wp.get_device(device)
    if graphs is None:
        env = os.environ.get("WARPSKIN_GRAPHS", "").strip().lower()
        graphs = env not in ("0", "false", "off", "no") if env else False
    if graphs and device.is_cuda and not wp.is_mempool_enabled(device):
        return False
    return bool(graphs)


class RoundRunner:
    """Runs the rounds of one :meth:`SSDRSolver.iterate` call (see module docstring).

    Args:
        solver: the :class:`~warpskin.ssdr.solver.SSDRSolver` (its ``fitter``,
            ``weights``, ``transforms``, ``bones`` and ``transform_sweeps`` are used).
        graphs: as in :func:`graphs_wanted`; only rigid bones run as graphs
            (the other bone models fit on the host between kernels).
    """

    def __init__(self, solver, graphs: bool | None = None):
        self.solver = solver
        self.device = solver.device
        self.used = wp.empty_like(solver.transforms)
        self.trial = wp.empty_like(solver.transforms)
        self.graphs = graphs_wanted(self.device, graphs) and isinstance(solver.fitter, TransformFitter)
        self.beta = wp.zeros(1, dtype=wp.float64, device=self.device)
        self._captured: dict = {}
        self._seen: set = set()
        #: Rounds' steps replayed from a graph, captured and run eagerly (for benchmarks).
        self.counts = {"replayed": 0, "captured": 0, "eager": 0}

    def run(self, *, fit: bool, beta: float, previous: float | None, screen: bool) -> tuple[float, bool | None]:
        """One round: returns its squared error and whether the momentum trial was
        kept (None: no trial, ``beta`` is 0 or there is no ``previous`` error)."""
        momentum = beta > 0.0 and previous is not None
        if not self.graphs:
            return self._eager(fit, beta, previous, screen, momentum)
        if momentum:
            if not fit:
                raise RuntimeError("a momentum round needs its transform fit")
            self.beta.fill_(float(beta))
            self._step(("trial", screen), lambda: self._trial_body(screen))
            sq = self._total()
            if sq < previous:
                self._step(("accept",), self._accept_body)
                return sq, True
            self._step(("reject", screen), lambda: self._reject_body(screen))
            return self._total(), False
        self._step(("plain", fit, screen), lambda: self._plain_body(fit, screen))
        return self._total(), None

    def close(self) -> None:
        """Drop the graphs (they hold the buffers' addresses, and the sort's scratch may move)."""
        self._captured.clear()
        self._seen.clear()

    # ------------------------------------------------------------------ eager

    def _eager(self, fit, beta, previous, screen, momentum):
        s = self.solver
        step: WeightStep = s.weights
        if fit:
            wp.copy(self.used, s.transforms)
            s.fitter.fit(step.indices, step.weights, s.bones, s.transforms, s.transform_sweeps)
        if momentum:
            # Momentum: go on past the fitted transforms along the last step; kept
            # only when the weights solved for them lower the error, else undone.
            kt.extrapolate_rigid(s.transforms, self.used, beta, out=self.trial)
            sq = step.solve(self.trial, screen=screen)
            if sq < previous:
                wp.copy(s.transforms, self.trial)
                return sq, True
            step.undo()
            return step.solve(s.transforms, screen=screen), False
        return step.solve(s.transforms, screen=screen), None

    # ----------------------------------------------------------------- graphs

    def _step(self, key: tuple, body: Callable[[], None]) -> None:
        # A graph holds the addresses it was captured with; an eager solve between rounds
        # (the split/merge trials) swaps the weight buffers, so the addresses are part of the key.
        step = self.solver.weights
        key = key + tuple(a.ptr for a in (step.indices, step.weights, step.next_indices, step.next_weights))
        graph = self._captured.get(key)
        if graph is None:
            if key not in self._seen:
                self._seen.add(key)
                self.counts["eager"] += 1
                body()
                return
            with wp.ScopedCapture(device=self.device, force_module_load=False) as capture:
                body()
            graph = self._captured[key] = capture.graph
            self.counts["captured"] += 1
        else:
            self.counts["replayed"] += 1
        wp.capture_launch(graph)

    def _total(self) -> float:
        return float(self.solver.weights.total.numpy()[0])

    def _fit(self) -> None:
        s = self.solver
        wp.copy(self.used, s.transforms)
        s.fitter.fit(s.weights.indices, s.weights.weights, s.bones, s.transforms, s.transform_sweeps)

    def _commit(self) -> None:
        # Copy, not swap: a graph keeps the addresses it was captured with.
        step = self.solver.weights
        wp.copy(step.indices, step.next_indices)
        wp.copy(step.weights, step.next_weights)

    def _plain_body(self, fit: bool, screen: bool) -> None:
        if fit:
            self._fit()
        self.solver.weights.solve_next(self.solver.transforms, screen=screen)
        self._commit()

    def _trial_body(self, screen: bool) -> None:
        self._fit()
        kt.extrapolate_rigid_by(self.solver.transforms, self.used, self.beta, out=self.trial)
        self.solver.weights.solve_next(self.trial, screen=screen)

    def _accept_body(self) -> None:
        wp.copy(self.solver.transforms, self.trial)
        self._commit()

    def _reject_body(self, screen: bool) -> None:
        # The trial's new weights are dropped: solve again from the same current weights.
        self.solver.weights.solve_next(self.solver.transforms, screen=screen)
        self._commit()
