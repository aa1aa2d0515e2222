"""The one CasADi Callback adapter between the inner solves and the outer NLP.

``InnerSolveCallback(ρ) = ∫ωV(ρ)``, with its Jacobian d∫ωV/dρ supplied by the inner
solver (closed form, implicit differentiation or torch autograd) through a second
Callback. What is solved, cached, journalled and warm-started is :class:`~.inner_solves.InnerSolves`,
passed in (or built from the arguments); this module only speaks CasADi.

CasADi pitfalls handled here: ``Callback.__init__`` is called first and ``construct`` last;
the Jacobian Callback is kept referenced by its parent for as long as the parent lives
(CasADi does not own it: freed early, it crashes); a failed inner solve returns NaN, which
IPOPT treats as an invalid point and backtracks from, instead of an exception through
CasADi's C++ layer. An interrupt (Ctrl-C, SIGTERM) inside a solve marks the solves
``interrupted``; later evaluations return NaN at once and
:meth:`InnerSolveCallback.iteration_callback` stops IPOPT.
"""

from __future__ import annotations

from typing import Optional

import casadi as ca
import numpy as np

from ..hjb.base import HJBSolution, HJBSolver
from ..interrupts import SignalStop
from ..problem import Problem
from .inner_solves import InnerSolves, SolutionCache, StallDetector, WarmStart
from .journal import SolveJournal

__all__ = ["SignalStop", "InnerSolveCallback"]


class InnerSolveCallback(ca.Callback):
    """CasADi function ρ (l×1) ↦ ∫ωV(ρ) (1×1) backed by :class:`~.inner_solves.InnerSolves`.

    Parameters
    ----------
    problem, solver
        The problem and the inner solver.
    name
        The CasADi function name.
    cache_size, journal, resume
        Where ``solves`` is not given: the number of recent solutions kept, a folder for the
        journal of inner solves (None: none; the solver then journals its solutions,
        :class:`~codesign.hjb.base.JournalledSolver`), and whether to replay it.
    solves
        The inner solves to adapt (built from the arguments above where None).

    The solves' counts and settings (``history``, ``nsolves``, ``replayed``, ``last_error``,
    ``interrupted``, ``stalled``, ``stall_trials``, ``gradient``, ``verify_tolerance``) read
    and write through to ``solves``.
    """

    def __init__(self, problem: Problem, solver: HJBSolver, name: str = "inner_solve", cache_size: int = 8,
                 journal=None, resume: bool = False, *, solves: Optional[InnerSolves] = None):
        ca.Callback.__init__(self)
        self.problem = problem
        if solves is None:
            solves = InnerSolves(problem, solver, cache=SolutionCache(cache_size), stall=StallDetector(),
                                 warm=WarmStart(),
                                 journal=None if journal is None else SolveJournal(journal, problem, solver, resume))
        self.solves = solves
        self._jacobian_callback = None
        self.construct(name, {})

    # ------------------------------------------------ the solves' state, read and written through
    history = property(lambda self: self.solves.history)
    nsolves = property(lambda self: self.solves.nsolves)
    replayed = property(lambda self: self.solves.replayed)
    last_error = property(lambda self: self.solves.last_error)
    interrupted = property(lambda self: self.solves.interrupted,
                           lambda self, v: setattr(self.solves, "interrupted", bool(v)))
    stalled = property(lambda self: self.solves.stall.stalled,
                       lambda self, v: setattr(self.solves.stall, "stalled", bool(v)))
    stall_trials = property(lambda self: self.solves.stall.trials,
                            lambda self, v: setattr(self.solves.stall, "trials", int(v)))
    gradient = property(lambda self: self.solves.gradient, lambda self, v: setattr(self.solves, "gradient", v))
    verify_tolerance = property(lambda self: self.solves.warm.verify_tolerance,
                                lambda self, v: setattr(self.solves.warm, "verify_tolerance", v))

    def solution_at(self, rho) -> HJBSolution | None:
        return self.solves.solution_at(rho)

    def resolve(self, rho) -> HJBSolution:
        return self.solves.resolve(rho)

    def last_good(self) -> HJBSolution | None:
        return self.solves.last_good()

    def _value(self, rho) -> float:
        sol = self.solves.guarded(rho)
        return float(sol.integral_V) if sol is not None and sol.success else float("nan")

    def _gradient(self, rho) -> np.ndarray:
        sol = self.solves.guarded(rho)
        ok = sol is not None and sol.success
        return np.asarray(sol.grad_integral_V, float) if ok else np.full(self.problem.l, np.nan)

    def next_iteration(self) -> bool:
        """IPOPT finished an iteration: whether to stop it (a stall); the trials count afresh."""
        return self.solves.stall.next_iteration()

    def iteration_callback(self) -> "SignalStop":
        """An IPOPT ``iteration_callback`` that stops the solve once this callback is interrupted
        (by an inner solve, or by a signal inside its ``handling()``)."""
        self._stop_callback = SignalStop(self.problem.l, owner=self)
        return self._stop_callback

    # ---------------------------------------------------------------- CasADi API
    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return "rho"

    def get_name_out(self, i):
        return "integral_V"

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.problem.l, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1, 1)

    def eval(self, arg):
        # a signal that arrives while IPOPT runs is acted on at the next Python bytecode, which
        # may be here, outside the inner solve's own handling: it marks the run interrupted
        try:
            return [ca.DM(self._value(np.asarray(arg[0])))]
        except KeyboardInterrupt:
            self.interrupted = True
            return [ca.DM(float("nan"))]

    def has_jacobian(self):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jacobian_callback = _JacobianCallback(self, name, opts)
        return self._jacobian_callback


class _JacobianCallback(ca.Callback):
    """Inputs (ρ, nominal output); output d∫ωV/dρ as a 1×l row."""

    def __init__(self, parent: InnerSolveCallback, name, opts):
        ca.Callback.__init__(self)
        self.parent = parent
        self.construct(name, opts)

    def get_n_in(self):
        return 2

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.parent.problem.l, 1) if i == 0 else ca.Sparsity.dense(1, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1, self.parent.problem.l)

    def eval(self, arg):
        try:
            return [ca.DM(self.parent._gradient(np.asarray(arg[0])).reshape(1, -1))]
        except KeyboardInterrupt:
            self.parent.interrupted = True
            return [ca.DM(np.full((1, self.parent.problem.l), np.nan))]
