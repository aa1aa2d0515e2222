"""The simultaneous strategy: ρ and the inner unknowns solved together.

For solvers with an algebraic form (Riccati, Galerkin) IPOPT solves

    min_{ρ, z}  w_p J_p(ρ) + w_c I(ρ, z)   s.t.  h(ρ, z) = 0,  ρ_lower ≤ ρ ≤ ρ_upper,

with exact Hessians from CasADi (paper §II-A; Herber & Allison 2019). The start z0
is the solver's solution at ρ0, which selects the branch (for example the stabilising
Riccati solution), and the solver's ``finish`` checks the branch at the end.

Solvers whose simultaneous strategy is not an NLP (the PINN's Algorithm 1) are
:class:`~codesign.hjb.base.JointTrainingSolver`: their training run's outcome becomes the
same :class:`~codesign.outer.result.CoDesignResult` here.
"""

from __future__ import annotations

import time
from typing import Optional

import casadi as ca
import numpy as np

from ..errors import SolverNotApplicableError
from ..hjb.base import AlgebraicSolver, HJBSolver, JointTrainingOutcome, JointTrainingSolver
from ..problem import Problem
from ..vocabulary import SUCCEEDED, HistoryRecord, RunStatus
from ..selfcheck import SelfCheck
from ..interrupts import SignalStop
from .polish import Polish, polished
from .refined import refined
from .checked import self_checked
from .ipopt import check_ipopt_options, ipopt_settings, ipopt_status
from .result import CoDesignResult

__all__ = ["solve_simultaneous"]


def solve_simultaneous(problem: Problem, solver: HJBSolver, rho0=None, *, tol: float = 1e-10,
                       max_iter: int = 500, ipopt_options: Optional[dict] = None,
                       verbose: bool = False, checkpoint=None, resume: bool = False,
                       check: Optional[SelfCheck] = SelfCheck(), polish: Optional[Polish] = Polish()) -> CoDesignResult:
    """Solve the co-design problem with ρ and the inner unknowns together.

    Parameters are those of :func:`~codesign.outer.nested.solve_nested`. An
    :class:`~codesign.hjb.base.AlgebraicSolver` is solved as one IPOPT NLP (``tol``,
    ``max_iter``, ``ipopt_options``, ``verbose``); a
    :class:`~codesign.hjb.base.JointTrainingSolver` runs Algorithm 1, with ``checkpoint``
    a file for its training state and ``resume`` to continue from it, and its design is then
    polished on the closed loop's design gradient (``polish``, :mod:`~codesign.outer.polish`;
    None skips it). ``check`` is the self-check of the final design (:mod:`codesign.selfcheck`;
    None skips it).
    """
    solver.check_applicable(problem)
    check_ipopt_options(ipopt_options)
    rho0 = problem.check_rho(problem.rho0 if rho0 is None else rho0)
    if isinstance(solver, JointTrainingSolver):
        out = solver.train_jointly(problem, rho0, checkpoint=checkpoint, resume=resume)
        result = polished(problem, solver, _from_training(problem, solver, out), polish, check)
        return self_checked(problem, refined(solver, result), check)
    if not isinstance(solver, AlgebraicSolver):
        raise SolverNotApplicableError(f"the {solver.name} solver has no simultaneous formulation")
    t0 = time.perf_counter()
    try:  # its start may be a solve of its own (trajopt's at ρ0), which a signal stops
        form = solver.simultaneous_formulation(problem, rho0)
    except KeyboardInterrupt:
        return _interrupted(problem, solver, rho0, {}, float("nan"), 0, time.perf_counter() - t0)
    Jp = problem.symbolic.design_cost_function(form.rho) if isinstance(form.rho, ca.MX) else problem.symbolic.Jp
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
    iterations: list[HistoryRecord] = []
    opts = ipopt_settings(tol, max_iter, verbose, form.ipopt_options, ipopt_options)
    objective = problem.w_p * Jp + problem.w_c * form.integral_V
    stop = SignalStop(w.shape[0])  # Ctrl-C and SIGTERM stop IPOPT at its next iteration
    opts["iteration_callback"] = stop
    nlp = ca.nlpsol("simultaneous", "ipopt", {"x": w, "f": objective, "g": g}, opts)
    with stop.handling():
        sol = nlp(x0=np.concatenate([rho0, form.z0]), lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    stats = nlp.stats()
    _, status, message = ipopt_status(stats)
    x = np.asarray(sol["x"]).ravel()
    rho_star, z_star = problem.clip_rho(x[: problem.l]), x[problem.l:]  # inside the bounds IPOPT relaxes
    if stop.interrupted:
        return _interrupted(problem, solver, rho_star, stats, float(sol["f"]), nz, time.perf_counter() - t0)
    inner = form.finish(rho_star, z_star)
    if not inner.success:  # the inner solution's own word for why, where it is not a success's
        status = inner.status if inner.status not in SUCCEEDED else RunStatus.INNER_FAILED
        message = f"{message}; {inner.message}"
    its = stats.get("iterations", {})
    for k in range(len(its.get("obj", []))):
        iterations.append(HistoryRecord(iter=k, J=float(its["obj"][k]), inf_pr=float(its["inf_pr"][k]),
                                        inf_du=float(its["inf_du"][k])))
    return self_checked(problem, CoDesignResult(
        rho=rho_star, fun=float(inner.J) if inner.success else float(sol["f"]),
        integral_V=float(inner.integral_V), design_cost=problem.evaluate_design_cost(rho_star),
        jac=inner.reported_grad_J,
        status=status, message=message, nit=int(stats.get("iter_count", 0)),
        nfev=int(stats.get("n_call_nlp_f", 0)), strategy="simultaneous", solver=solver.name,
        history=tuple(iterations), wall_time=time.perf_counter() - t0, solution=inner,
        details={"nlp_objective": float(sol["f"]), "n_inner_unknowns": nz},
    ), check)


def _interrupted(problem, solver, rho, stats, objective, nz, wall) -> CoDesignResult:
    """The partial result of an interrupted NLP: IPOPT's last iterate, unchecked, not a success."""
    k = int(stats.get("iter_count", 0))
    return CoDesignResult.interrupted(
        problem, rho, message=f"interrupted after {k} IPOPT iterations; rho is the last iterate, not a solution "
        "(rerun to finish)", strategy="simultaneous", solver=solver.name, nit=k,
        nfev=int(stats.get("n_call_nlp_f", 0)), wall_time=wall,
        details={"nlp_objective": objective, "n_inner_unknowns": nz})


def _from_training(problem: Problem, solver: HJBSolver, out: JointTrainingOutcome) -> CoDesignResult:
    """The co-design result of a joint training run (Algorithm 1)."""
    sol = out.solution
    ok = sol is not None and sol.success
    nan = float("nan")
    return CoDesignResult(
        rho=out.rho, fun=sol.J if ok else nan, integral_V=sol.integral_V if sol is not None else nan,
        design_cost=problem.evaluate_design_cost(out.rho), jac=sol.grad_J if ok else np.full(problem.l, nan),
        status=out.status, message=out.message, nit=out.epochs,
        nfev=out.epochs, strategy="simultaneous", solver=solver.name, history=out.history, wall_time=out.wall_time,
        solution=sol, details=out.extra)
