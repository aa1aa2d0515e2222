"""How far a solution is from a reference: the exact value function where a problem has one,
or another solver's solution at the same design.

Used by the run path for a run's ``reference`` solver and by ``codesign compare``; the
inner solvers themselves never build another solver.
"""

from __future__ import annotations

from typing import Callable, Optional

import numpy as np

from .errors import CodesignError, UsageError
from .hjb.base import ERROR_SAMPLES_SEED, ValueFunction
from .hjb.galerkin.solver import GalerkinSolver
from .hjb.trajopt.solver import OpenLoopValue
from .problem import Problem
from .registry import SOLVERS, make_solver

__all__ = ["ExactValue", "reference_differences", "comparison_reference", "relative_l2_difference", "agreement",
           "check_reference_name",
           "REFERENCE_GALERKIN_DEGREE"]

#: ``compare`` sets V against Galerkin of this degree where a problem has no exact value (n_aug ≤ 3).
REFERENCE_GALERKIN_DEGREE = 10


class ExactValue(ValueFunction):
    """A problem's ``exact_value`` at one design, as a value function."""

    def __init__(self, problem: Problem, rho):
        self.problem, self.rho = problem, np.asarray(rho, float)

    def value(self, X):
        return self.problem.V_exact(X, self.rho)

    def gradient(self, X):
        return self.problem.dV_exact(X, self.rho)

    def hessian(self, X):
        return self.problem.d2V_exact(X, self.rho)

    def to_dict(self):
        return {"kind": "exact", "rho": self.rho.tolist()}


def relative_l2_difference(a, b) -> float:
    """‖a − b‖ / ‖b‖ (b's norm floored at 1e-300)."""
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / max(np.linalg.norm(b), 1e-300))


def check_reference_name(name: str) -> None:
    """Refuse a reference that names no solver."""
    if name and name not in SOLVERS:
        raise UsageError(f"reference {name!r} names no solver; choose one of {sorted(SOLVERS)}")


def reference_differences(problem: Problem, rho, V: ValueFunction, reference: str, count: int = 4096) -> dict:
    """Relative L² differences of V and of its feedback from the ``reference`` solver's solution at ρ.

    On fixed samples of ω (trajopt: at its initial states, values only). Returns
    ``reference`` with ``value_rel_l2_difference`` and ``control_rel_l2_difference``, or
    ``reference_error`` where the reference cannot be solved there.
    """
    rho = np.asarray(rho, float)
    try:
        ref_solver, _ = make_solver(reference, {})
        ref_solver.check_applicable(problem)
        ref = ref_solver.solve(problem, rho)
    except CodesignError as e:
        return {"reference": reference, "reference_error": str(e)}
    if not ref.success:
        return {"reference": reference, "reference_error": ref.message}
    rv = ref.value_function
    out = {"reference": reference}
    if isinstance(rv, OpenLoopValue):
        out["value_rel_l2_difference"] = relative_l2_difference(V.value(rv.nodes), rv.values)
        return out
    X = problem.sample(np.random.default_rng(ERROR_SAMPLES_SEED), count)
    out["value_rel_l2_difference"] = relative_l2_difference(V.value(X), rv.value(X))
    out["control_rel_l2_difference"] = relative_l2_difference(problem.feedback(X, rho, V.gradient(X)),
                                                              problem.feedback(X, rho, rv.gradient(X)))
    return out


def comparison_reference(problem: Problem) -> Optional[tuple[str, Callable]]:
    """(name, ρ ↦ reference value function or None) for ``compare``: the exact V, else
    Galerkin of degree :data:`REFERENCE_GALERKIN_DEGREE` for n_aug ≤ 3, else None."""
    if problem.exact_value is not None:
        return "exact V", lambda rho: ExactValue(problem, rho)
    if problem.n_aug <= 3:
        g = GalerkinSolver(degree=REFERENCE_GALERKIN_DEGREE)
        try:
            g.check_applicable(problem)
        except CodesignError:
            return None

        def galerkin(rho):
            sol = g.solve(problem, rho)
            return sol.value_function if sol.success else None
        return f"Galerkin degree {REFERENCE_GALERKIN_DEGREE}", galerkin
    return None


def agreement(reference, V: ValueFunction, rho, X) -> Optional[float]:
    """Relative L² difference of V from the reference at the same ρ on X (trajopt: at its nodes)."""
    if reference is None:
        return None
    rv = reference[1](np.asarray(rho, float))
    if rv is None:
        return None
    X = V.nodes if isinstance(V, OpenLoopValue) else X
    d = relative_l2_difference(V.value(X), rv.value(X))
    return d if np.isfinite(d) else None
