"""The inner solves behind a nested run, one responsibility per object: a cache of recent
solutions by ρ, the journal (:mod:`.journal`), a stall detector for a noisy solver's line
search, and the warm-start policy; :class:`InnerSolves` puts them together, and
:class:`~codesign.outer.callback.InnerSolveCallback` is its CasADi adapter."""

from __future__ import annotations

import dataclasses
import time
from collections import OrderedDict
from typing import Callable, Optional

import numpy as np

from ..heartbeat import stage
from ..hjb.base import HJBSolution, HJBSolver
from ..problem import Problem
from ..vocabulary import HistoryRecord
from .journal import SolveJournal, solve_key

__all__ = ["InnerSolves", "SolutionCache", "StallDetector", "WarmStart"]


class SolutionCache:
    """The ``size`` most recent solutions by key: IPOPT's value and gradient requests at the
    same design cost one inner solve."""

    def __init__(self, size: int = 8):
        self.size = size
        self._items: OrderedDict[bytes, HJBSolution] = OrderedDict()

    def get(self, key: bytes) -> Optional[HJBSolution]:
        if key in self._items:
            self._items.move_to_end(key)
            return self._items[key]
        return None

    def put(self, key: bytes, sol: HJBSolution) -> None:
        self._items[key] = sol
        if len(self._items) > self.size:
            self._items.popitem(last=False)


class StallDetector:
    """A noisy solver's line-search stall: more than ``trials`` inner solves within one IPOPT
    iteration (0: never) sets ``stalled``; the strategy then stops IPOPT and hands its last
    iterate on (to the polish)."""

    def __init__(self, trials: int = 0):
        self.trials = trials
        self.stalled = False
        self._count = 0

    def admit(self) -> bool:
        """Whether one more solve may run in this iteration (False marks the stall)."""
        if self.trials and self._count >= self.trials:
            self.stalled = True
            return False
        self._count += 1
        return True

    @property
    def count(self) -> int:
        return self._count

    def arm(self, trials: int) -> None:
        """Watch for a stall of more than ``trials`` solves in one iteration from now on."""
        self.trials = trials

    def disarm(self) -> bool:
        """Stop watching; whether the line search had stalled (the flag is cleared)."""
        stalled, self.stalled, self.trials = self.stalled, False, 0
        return stalled

    def next_iteration(self) -> bool:
        """IPOPT finished an iteration: whether to stop it; the solves count afresh."""
        self._count = 0
        return self.stalled


class WarmStart:
    """Each solve starts from the last good solution. A warm-started solve whose closed loop
    realises a cost more than ``verify_tolerance`` away from its ∫ωV̂ is solved again from
    scratch (None: never): warm starts carry a network from design to design along IPOPT's
    path, and a chain's policy iteration can settle on a V̂ several percent above what its
    feedback realises, at residuals a fresh solve also has, so no residual bar tells them apart,
    while the closed loop (integrated for the gradient anyway) does."""

    def __init__(self, verify_tolerance: Optional[float] = None):
        self.verify_tolerance = verify_tolerance
        self.last: Optional[HJBSolution] = None

    def unverified(self, sol: HJBSolution) -> bool:
        loop = sol.info.get("closed_loop")
        if self.verify_tolerance is None or not sol.success or loop is None:
            return False
        return not abs(loop["relative_difference"]) <= self.verify_tolerance


class InnerSolves:
    """The inner solutions of a nested run at the designs IPOPT asks for.

    Parameters
    ----------
    problem, solver
        The problem and the inner solver.
    cache, journal, stall, warm
        The :class:`SolutionCache`, the :class:`~codesign.outer.journal.SolveJournal` (None: no
        journal), the :class:`StallDetector` and the :class:`WarmStart` policy.
    gradient
        An optional d∫ωV/dρ of a fresh solution that replaces the solver's own (the closed
        loop's, for a network: :mod:`codesign.outer.polish`): sol ↦ a
        :class:`~codesign.outer.polish.ClosedLoopGradient`, or None to keep the solver's.

    Attributes
    ----------
    history
        One :class:`~codesign.vocabulary.HistoryRecord` per inner solve.
    nsolves, replayed
        Inner solves performed, and those answered from the journal.
    interrupted
        Set by an interrupt inside a solve: later requests are answered with NaN at once.
    """

    def __init__(self, problem: Problem, solver: HJBSolver, *, cache: Optional[SolutionCache] = None,
                 journal: Optional[SolveJournal] = None, stall: Optional[StallDetector] = None,
                 warm: Optional[WarmStart] = None, gradient: Optional[Callable] = None):
        self.problem, self.solver = problem, solver
        self.cache = cache if cache is not None else SolutionCache()
        self.journal = journal
        self.stall = stall if stall is not None else StallDetector()
        self.warm = warm if warm is not None else WarmStart()
        self.gradient = gradient
        self.history: list = []
        self.nsolves = 0
        self.replayed = 0
        self.last_error: Optional[str] = None
        self.interrupted = False

    def solution_at(self, rho) -> Optional[HJBSolution]:
        """The inner solution at ρ (cached); None once a line search has stalled."""
        rho = np.asarray(rho, dtype=float).ravel()
        key = rho.tobytes()
        cached = self.cache.get(key)
        return cached if cached is not None else self._solve(rho, key)

    def resolve(self, rho) -> HJBSolution:
        """Solve at ρ once more, warm-started from the last solution (not from the cache): the
        nested strategy's measurement of a noisy solver's noise. Journalled like any solve."""
        rho = np.asarray(rho, dtype=float).ravel()
        return self._solve(rho, solve_key(rho, again=True))

    def guarded(self, rho) -> Optional[HJBSolution]:
        """:meth:`solution_at`, or None once interrupted or stalled (an interrupt inside marks it)."""
        if self.interrupted or self.stall.stalled:
            return None
        try:
            return self.solution_at(rho)
        except KeyboardInterrupt:
            self.interrupted = True
            return None

    def last_good(self) -> Optional[HJBSolution]:
        """The most recent successful inner solution."""
        return self.warm.last

    def _solve(self, rho, key) -> Optional[HJBSolution]:
        """The solve under ``key``: replayed from the journal, or solved warm-started; None
        (not solved) where it would be one trial too many of a stalled line search."""
        t0 = time.perf_counter()
        stage(f"nested: inner solve {self.stall.count + 1} at ρ = {np.round(rho, 6).tolist()}")
        if not self.stall.admit():
            return None
        replay = self.journal.replayed(key) if self.journal is not None else None
        if replay is not None:
            sol, wall = replay
            self.replayed += 1
        else:
            sol = self._with_gradient(self.solver.solve(self.problem, rho, warm_start=self.warm.last))
            warm = sol.info.get("warm_started", self.warm.last is not None)  # the solver may have started afresh
            if warm and key != solve_key(rho, again=True) and self.warm.unverified(sol):
                sol = self._solved_afresh(rho, sol)
            wall = time.perf_counter() - t0
        return self._record(rho, key, sol, wall, replayed=replay is not None)

    def _with_gradient(self, sol: HJBSolution) -> HJBSolution:
        if self.gradient is None or not sol.success:
            return sol
        loop = self.gradient(sol)
        if loop is None:
            return sol
        info = {**sol.info, "closed_loop": loop.to_dict()}
        g = np.asarray(loop.gradient, float)
        if not np.all(np.isfinite(g)):
            return dataclasses.replace(sol, info=info)
        return dataclasses.replace(sol, grad_integral_V=g,
                                   info={**info, "grad_integral_V_network": [float(v) for v in sol.grad_integral_V]})

    def _solved_afresh(self, rho, warm: HJBSolution) -> HJBSolution:
        """A warm-started solve that its own closed loop contradicts, solved again from scratch."""
        fresh = self._with_gradient(self.solver.solve(self.problem, rho, warm_start=None))
        return dataclasses.replace(fresh, nit=warm.nit + fresh.nit, info={
            **fresh.info, "warm_start_unverified": {"epochs": warm.nit, "integral_V": float(warm.integral_V),
                                                    **warm.info["closed_loop"]}})

    def _record(self, rho, key, sol, wall, replayed: bool) -> HJBSolution:
        self.nsolves += 1
        ok = sol.success and np.isfinite(sol.integral_V)
        if ok:
            self.warm.last = sol
        else:
            self.last_error = sol.message
        self.history.append(HistoryRecord(rho=rho.tolist(), J=float(sol.J) if ok else float("nan"),
                                          integral_V=float(sol.integral_V), residual=float(sol.residual),
                                          success=bool(ok), wall_time_s=wall))
        if self.journal is not None and not replayed:
            self.journal.record(rho, sol, ok, again=key == solve_key(rho, again=True), wall_time_s=wall)
        self.cache.put(key, sol)
        return sol
