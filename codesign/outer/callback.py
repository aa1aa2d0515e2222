"""The one CasADi Callback adapter between an inner HJB solver and the outer NLP.

``InnerSolveCallback(ρ) = ∫ωV(ρ)``, with its Jacobian d∫ωV/dρ supplied by the inner
solver (closed form, implicit differentiation or torch autograd) through a second
Callback. Solutions are cached by ρ, so IPOPT's value and gradient requests at the
same point cost one inner solve, and each solve is warm-started from the last good one.

CasADi pitfalls handled here (see shared/REFERENCES.md §5): ``Callback.__init__`` is
called first and ``construct`` last; the Jacobian Callback is kept referenced by its
parent for as long as the parent lives (casadi issue #3217); a failed inner solve
returns NaN, which IPOPT treats as an invalid point and backtracks from, instead of an
exception through CasADi's C++ layer.
"""

from __future__ import annotations

import time
from collections import OrderedDict

import casadi as ca
import numpy as np

from ..hjb.base import HJBSolution, HJBSolver
from ..problem import Problem

__all__ = ["InnerSolveCallback"]


class InnerSolveCallback(ca.Callback):
    """CasADi function ρ (l×1) ↦ ∫ωV(ρ) (1×1) backed by an inner solver.

    Parameters
    ----------
    problem, solver
        The problem and the inner solver.
    name
        The CasADi function name.
    cache_size
        Number of recent solutions kept.

    Attributes
    ----------
    history
        One dict per inner solve: rho, J, integral_V, residual, success, wall_time_s.
    nsolves
        Number of inner solves performed.
    """

    def __init__(self, problem: Problem, solver: HJBSolver, name: str = "inner_solve", cache_size: int = 8):
        ca.Callback.__init__(self)
        self.problem = problem
        self.solver = solver
        self.history: list[dict] = []
        self.nsolves = 0
        self.last_error: str | None = None
        self._cache: OrderedDict[bytes, HJBSolution] = OrderedDict()
        self._cache_size = cache_size
        self._warm: HJBSolution | None = None
        self._jacobian_callback = None
        self.construct(name, {})

    # ---------------------------------------------------------------- the solves
    def solution_at(self, rho) -> HJBSolution:
        """The inner solution at ρ (cached)."""
        rho = np.asarray(rho, dtype=float).ravel()
        key = rho.tobytes()
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        t0 = time.perf_counter()
        sol = self.solver.solve(self.problem, rho, warm_start=self._warm)
        self.nsolves += 1
        ok = sol.success and np.isfinite(sol.integral_V)
        if ok:
            self._warm = sol
        else:
            self.last_error = sol.message
        self.history.append({
            "rho": rho.tolist(),
            "J": float(sol.J) if ok else float("nan"),
            "integral_V": float(sol.integral_V),
            "residual": float(sol.residual),
            "success": bool(ok),
            "wall_time_s": time.perf_counter() - t0,
        })
        self._cache[key] = sol
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return sol

    def _value(self, rho) -> float:
        sol = self.solution_at(rho)
        return float(sol.integral_V) if sol.success else float("nan")

    def _gradient(self, rho) -> np.ndarray:
        sol = self.solution_at(rho)
        return np.asarray(sol.grad_integral_V, float) if sol.success else np.full(self.problem.l, np.nan)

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
        return [ca.DM(self._value(np.asarray(arg[0])))]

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
        return [ca.DM(self.parent._gradient(np.asarray(arg[0])).reshape(1, -1))]
