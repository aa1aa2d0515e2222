"""The simultaneous strategy: ρ and the inner unknowns solved together.

For solvers with an algebraic form (Riccati, Galerkin) IPOPT solves

    min_{ρ, z}  w_p J_p(ρ) + w_c I(ρ, z)   s.t.  h(ρ, z) = 0,  ρ_lower ≤ ρ ≤ ρ_upper,

with exact Hessians from CasADi (paper §II-A; Herber & Allison 2019). The start z0
is the solver's solution at ρ0, which selects the branch (for example the stabilising
Riccati solution), and the solver's ``finish`` checks the branch at the end.

Solvers whose simultaneous strategy is not an NLP (the PINN's Algorithm 1) provide
``solve_simultaneous`` themselves and are dispatched to it.
"""

from __future__ import annotations

import time
from typing import Optional

import casadi as ca
import numpy as np

from ..errors import SolverNotApplicableError
from ..hjb.base import HJBSolver
from ..problem import Problem
from .result import CoDesignResult, ipopt_settings, ipopt_status

__all__ = ["solve_simultaneous"]


def solve_simultaneous(problem: Problem, solver: HJBSolver, rho0=None, *, tol: float = 1e-10,
                       max_iter: int = 500, ipopt_options: Optional[dict] = None,
                       verbose: bool = False, **solver_kwargs) -> CoDesignResult:
    """Solve the co-design problem with ρ and the inner unknowns as joint NLP variables.

    Parameters are those of :func:`~codesign.outer.nested.solve_nested`; extra keywords
    go to a solver's own ``solve_simultaneous`` (the PINN's Algorithm 1).
    """
    solver.check_applicable(problem)
    rho0 = problem.check_rho(problem.rho0 if rho0 is None else rho0)
    own = getattr(solver, "solve_simultaneous", None)
    if own is not None:
        return own(problem, rho0, **solver_kwargs)
    t0 = time.perf_counter()
    form = solver.simultaneous_formulation(problem, rho0)
    if form is None:
        raise SolverNotApplicableError(f"the {solver.name} solver has no simultaneous formulation")
    Jp = problem.symbolic.functions["design_cost"](form.rho) if isinstance(form.rho, ca.MX) else problem.symbolic.Jp
    w = ca.vertcat(form.rho, form.z)
    nz = form.z.shape[0]
    lbx = np.concatenate([problem.rho_lower, form.z_lower if form.z_lower is not None else -np.inf * np.ones(nz)])
    ubx = np.concatenate([problem.rho_upper, form.z_upper if form.z_upper is not None else np.inf * np.ones(nz)])
    g = form.constraints
    ng = g.shape[0]
    lbg, ubg = np.zeros(ng), np.zeros(ng)
    if form.inequalities is not None:
        g = ca.vertcat(g, form.inequalities)
        ni = form.inequalities.shape[0]
        lbg, ubg = np.concatenate([lbg, np.zeros(ni)]), np.concatenate([ubg, np.full(ni, np.inf)])
    iterations: list[dict] = []
    opts = ipopt_settings(tol, max_iter, verbose, form.ipopt_options, ipopt_options)
    objective = problem.w_p * Jp + problem.w_c * form.integral_V
    nlp = ca.nlpsol("simultaneous", "ipopt", {"x": w, "f": objective, "g": g}, opts)
    sol = nlp(x0=np.concatenate([rho0, form.z0]), lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    stats = nlp.stats()
    success, status, message = ipopt_status(stats)
    x = np.asarray(sol["x"]).ravel()
    rho_star, z_star = x[: problem.l], x[problem.l:]
    inner = form.finish(rho_star, z_star)
    if not inner.success:
        success, status = False, inner.status
        message = f"{message}; {inner.message}"
    its = stats.get("iterations", {})
    for k in range(len(its.get("obj", []))):
        iterations.append({"iter": k, "J": float(its["obj"][k]), "inf_pr": float(its["inf_pr"][k]),
                           "inf_du": float(its["inf_du"][k])})
    return CoDesignResult(
        rho=rho_star, fun=float(inner.J) if inner.success else float(sol["f"]),
        integral_V=float(inner.integral_V), design_cost=problem.evaluate_design_cost(rho_star),
        jac=inner.grad_J if inner.success else np.full(problem.l, np.nan),
        success=success, status=status, message=message, nit=int(stats.get("iter_count", 0)),
        nfev=int(stats.get("n_call_nlp_f", 0)), strategy="simultaneous", solver=solver.name,
        history=tuple(iterations), wall_time=time.perf_counter() - t0, solution=inner,
        extra={"nlp_objective": float(sol["f"]), "n_inner_unknowns": nz},
    )
