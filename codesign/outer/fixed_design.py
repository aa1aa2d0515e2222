"""J at a fixed design: one inner solve and no optimisation (``codesign evaluate``)."""

from __future__ import annotations

import time

import numpy as np

from ..hjb.base import HJBSolver
from ..problem import Problem
from ..selfcheck import null_controllability_probe
from ..vocabulary import SUCCEEDED, HistoryRecord, InnerStatus, RunStatus
from .result import CoDesignResult

__all__ = ["evaluate_design"]

#: Inner statuses that say no admissible (stabilising, finite-cost) feedback was found.
_INADMISSIBLE = (InnerStatus.NOT_STABILISING, InnerStatus.DIVERGED, InnerStatus.NOT_CONVERGED, InnerStatus.FAILED)


def evaluate_design(problem: Problem, solver: HJBSolver, rho) -> CoDesignResult:
    """Solve the HJB at a fixed design and report J there, with no optimisation."""
    t0 = time.perf_counter()
    rho = problem.check_rho(rho)
    sol = solver.solve(problem, rho)
    ok = bool(sol.success)
    J = sol.J if ok else float("nan")
    jac = sol.reported_grad_J
    status, message = sol.status, sol.message
    if ok and not (np.isfinite(J) and np.all(np.isfinite(jac))):  # never a NaN reported as success
        ok, status = False, RunStatus.FAILED
        message = (f"the {solver.name} solve at rho = {rho.tolist()} returned a non-finite "
                   f"{'J' if not np.isfinite(J) else 'dJ/drho'} (J = {J}); {message}")
        J, jac = float("nan"), np.full(problem.l, np.nan)
    if not ok and status in SUCCEEDED:  # a failed solve's status word never reads as a success
        status = RunStatus.FAILED
    if not ok and sol.status in _INADMISSIBLE and problem.is_bounded:
        probe = null_controllability_probe(problem, rho)
        if probe:
            status = RunStatus.NOT_NULL_CONTROLLABLE
            message = (f"design rho = {rho.tolist()} appears not null-controllable on ω with the inputs' bounds: {probe}, "
                       f"and the {solver.name} solve found no admissible feedback ({message})")
    outside = (rho < problem.rho_lower) | (rho > problem.rho_upper)
    if outside.any():
        message += (f"; note: {', '.join(np.asarray(problem.rho_names)[outside])} outside the design bounds "
                    f"[{problem.rho_lower.tolist()}, {problem.rho_upper.tolist()}]")
    return CoDesignResult(
        rho=rho, fun=J, integral_V=float(sol.integral_V), design_cost=problem.evaluate_design_cost(rho),
        jac=jac, success=ok, status=status, message=message, nit=0, nfev=1,
        strategy="evaluate", solver=solver.name,
        history=(HistoryRecord(rho=rho.tolist(), J=J, integral_V=float(sol.integral_V), residual=sol.residual),),
        wall_time=time.perf_counter() - t0, solution=sol,
    )
