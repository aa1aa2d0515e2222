"""The nested strategy: IPOPT on ρ, an inner HJB solve for each ρ it proposes.

    min_ρ  w_p J_p(ρ) + w_c I(ρ),   ρ_lower ≤ ρ ≤ ρ_upper,

where I(ρ) = ∫ωV(ρ, ·) comes from :class:`~codesign.outer.callback.InnerSolveCallback`.
J_p stays symbolic; I and dI/dρ come from the inner solver. The Hessian is approximated
by L-BFGS (the Callback supplies first derivatives only).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Optional

import casadi as ca
import numpy as np

from ..hjb.base import HJBSolver, JointTrainingSolver, JournalledSolver, NoisySolver, TorchValueFunction
from ..problem import Problem
from ..vocabulary import RunStatus
from .callback import InnerSolveCallback
from .inner_solves import InnerSolves, SolutionCache, StallDetector, WarmStart
from .journal import SolveJournal
from .polish import (ClosedLoopGradient, Polish, applies, closed_loop_integral_gradient, network_hessian,
                     polished)
from .stochastic_polish import first_paths, stochastic_applies
from ..design_gradient import measure_design_gradient
from ..selfcheck import SelfCheck, check_horizon
from .checked import self_checked
from .ipopt import check_ipopt_options, ipopt_settings, ipopt_status
from .refined import refined
from .result import CoDesignResult

__all__ = ["solve_nested"]


def solve_nested(problem: Problem, solver: HJBSolver, rho0=None, *, tol: float = 1e-10,
                 max_iter: int = 200, ipopt_options: Optional[dict] = None,
                 verbose: bool = False, checkpoint=None, resume: bool = False,
                 check: Optional[SelfCheck] = SelfCheck(), polish: Optional[Polish] = Polish()) -> CoDesignResult:
    """Minimise J(ρ) with IPOPT, solving the HJB at each iterate.

    Parameters
    ----------
    problem, solver
        The co-design problem and the inner solver instance.
    rho0
        Start; defaults to ``problem.rho0``.
    tol
        IPOPT's ``tol``. Set it to the noise level of the inner solver's ∫ωV
        (about 1e-10 for closed forms and Galerkin; larger for a PINN).
    max_iter
        IPOPT iterations.
    ipopt_options
        Extra IPOPT options (without the ``ipopt.`` prefix).
    verbose
        Print IPOPT's iteration log.
    checkpoint
        A folder for the journal of inner solves (a
        :class:`~codesign.hjb.base.JournalledSolver`, the PINN): see :class:`~codesign.outer.callback.InnerSolveCallback`.
    resume
        Replay the journal in ``checkpoint`` and continue: the run ends where the
        uninterrupted one would have.
    check
        The self-check of the final design (:mod:`codesign.selfcheck`); None skips it.
    polish
        A noisy solver whose network is parametric in ρ (the PINN) has IPOPT's design
        polished on the closed loop's design gradient (:mod:`.polish`), in up to
        ``POLISH_ROUNDS`` rounds, each from a fresh inner solve where the last stopped at its
        reach; None skips it. IPOPT's line search compares noisy values of J, so along a
        direction where J is flat within the noise it stalls; the polish takes over there,
        and where IPOPT reaches its iteration limit. A stall or limit that no polish takes on
        is ``not_converged`` or ``maximum_iterations_exceeded`` (the measurements: the design
        notes, "Nested PINN runs and the polish").
    """
    solver.check_applicable(problem)
    check_ipopt_options(ipopt_options)
    t0 = time.perf_counter()
    rho0 = problem.check_rho(problem.rho0 if rho0 is None else rho0)
    journal = checkpoint if isinstance(solver, JournalledSolver) else None
    # a noisy solver whose network is parametric in ρ: IPOPT may stall, and the polish takes over
    polishes = polish is not None and isinstance(solver, JointTrainingSolver) and isinstance(solver, NoisySolver)
    solves = _inner_solves(problem, solver, journal, resume, check, polish)
    cb = InnerSolveCallback(problem, solver, solves=solves)
    stop = cb.iteration_callback()
    floor, stats, rho_found = {}, {}, rho0
    # a signal marks the run, never raises: a KeyboardInterrupt raised at whichever Python
    # bytecode IPOPT's callbacks happen to run would surface in CasADi as a failed solve
    # (exit 1); an inner solve installs its own handlers meanwhile
    with stop.handling():
        if isinstance(solver, NoisySolver):
            floor = _noise_floor(problem, cb, rho0)
            if polishes:  # from here on a line search that stalls is handed to the polish
                solves.stall.arm(STALL_TRIALS)
        if not cb.interrupted:
            opts = ipopt_settings(tol, max_iter, verbose, {"hessian_approximation": "limited-memory"},
                                  solver.nested_ipopt_options(), floor.get("ipopt"), ipopt_options)
            opts["iteration_callback"] = stop
            rho_found, stats = _ipopt(problem, cb, rho0, floor, opts)
    stalled = solves.stall.disarm()
    if cb.interrupted:
        return _interrupted(problem, solver, cb, stats, t0, journal)
    # the polish takes IPOPT's last iterate on from a stall, or from its iteration limit (steps
    # that crawl along a direction where J is flat within the noise); or the run is not converged
    limited = polishes and ipopt_status(stats)[1] == RunStatus.MAXIMUM_ITERATIONS_EXCEEDED
    result = _result(problem, solver, cb, rho_found, stats, stalled, limited, floor, journal, t0)
    if polishes:  # and the network, evaluated at the polished design, refined there
        result = refined(solver, _polished_rounds(problem, solver, cb, result, polish, check, t0))
    if (stalled or limited) and not (result.polish or {}).get("applied"):
        result = dataclasses.replace(
            result, success=None, status=RunStatus.NOT_CONVERGED if stalled else RunStatus.MAXIMUM_ITERATIONS_EXCEEDED,
            message=f"not converged: {result.message}, and no polish took it on (off, or it does not apply)")
    return self_checked(problem, result, check)


def _inner_solves(problem, solver, journal, resume, check, polish) -> InnerSolves:
    """The inner solves of a run: a noisy solver's gradient from its closed loop, and its warm
    solves checked against it by the self-check's tolerance."""
    noisy = isinstance(solver, NoisySolver)
    return InnerSolves(problem, solver, cache=SolutionCache(), stall=StallDetector(),
                       warm=WarmStart(verify_tolerance=(check or SelfCheck()).tolerance if noisy else None),
                       journal=None if journal is None else SolveJournal(journal, problem, solver, resume),
                       gradient=_closed_loop_gradient(problem, check, polish) if noisy else None)


def _closed_loop_gradient(problem, check, polish):
    """A noisy solver's d∫ωV/dρ from its closed loop, where one applies (None: the solver's own)."""
    def closed_loop(sol):
        if applies(problem, sol) is None:
            return closed_loop_integral_gradient(problem, sol, check)
        if stochastic_applies(problem, sol) is None:
            return stochastic_integral_gradient(problem, sol, check, polish or Polish())
        return None

    return closed_loop


def _ipopt(problem, cb: InnerSolveCallback, rho0, floor: dict, opts: dict):
    """IPOPT on z = ρ / D (D = 1 unless the noise floor set a design scaling): ρ found, and IPOPT's stats."""
    D = np.asarray(floor.get("design_scaling", np.ones(problem.l)), float)
    z = ca.MX.sym("z", problem.l)
    rho = z * ca.DM(D)
    Jp = problem.symbolic.design_cost_function(rho)
    objective = problem.w_p * Jp + problem.w_c * cb(rho)
    nlp = ca.nlpsol("nested", "ipopt", {"x": z, "f": objective}, opts)
    sol = nlp(x0=rho0 / D, lbx=np.asarray(problem.rho_lower, float) / D, ubx=np.asarray(problem.rho_upper, float) / D)
    return np.asarray(sol["x"]).ravel() * D, nlp.stats()


def _result(problem, solver, cb: InnerSolveCallback, rho_found, stats, stalled, limited, floor, journal,
            t0) -> CoDesignResult:
    """IPOPT's outcome at its design, with the inner solve there (a stall or an iteration limit
    that a polish will take on counts as success until the polish says otherwise)."""
    success, status, message = ipopt_status(stats)
    if stalled:
        success, status = True, RunStatus.SUCCESS
        message = (f"IPOPT's line search stalled at the noise floor of J after {int(stats.get('iter_count', 0))} "
                   f"iterations ({STALL_TRIALS} inner solves without an accepted step)")
    elif limited:
        success, status = True, RunStatus.SUCCESS
        message = f"IPOPT reached its limit of {int(stats.get('iter_count', 0))} iterations"
    # IPOPT relaxes the bounds by about 1e-8: report the design inside them (the inner
    # solve at the clipped point is the cached one unless a bound was active)
    rho_star = problem.clip_rho(rho_found)
    inner = cb.solution_at(rho_star)
    if not inner.success:
        success, status = False, RunStatus.INNER_FAILED
        message = f"{message}; the inner solve at the final design failed: {inner.message}"
    elif cb.last_error and not success:
        message = f"{message}; last inner failure: {cb.last_error}"
    return CoDesignResult(
        rho=rho_star, fun=inner.J if inner.success else float("nan"), integral_V=float(inner.integral_V),
        design_cost=problem.evaluate_design_cost(rho_star), jac=inner.reported_grad_J,
        status=status, message=message, nit=int(stats.get("iter_count", 0)),
        nfev=cb.nsolves, strategy="nested", solver=solver.name, history=tuple(cb.history),
        wall_time=time.perf_counter() - t0, solution=inner,
        replayed_inner_solves=cb.replayed if journal is not None else None,
        noise_floor={**floor, "inner_solves": cb.nsolves} if floor else None,
    )


def stochastic_integral_gradient(problem: Problem, sol, check: Optional[SelfCheck], polish: Polish) -> ClosedLoopGradient:
    """d∫ωV/dρ of a network's inner solve on a stochastic problem, measured on its closed loop's
    paths (:mod:`codesign.design_gradient`; the polish's first measurement's paths, the same
    starts and noise at every design)."""
    check = check or SelfCheck()
    m = measure_design_gradient(problem, sol.rho, sol.value_function, paths=first_paths(check), seed=check.seed,
                                dt=check.dt, horizon=check_horizon(problem, check),
                                max_seconds=polish.stochastic_max_seconds)
    return ClosedLoopGradient(m.integral_gradient, m.realised, m.predicted)


#: Rounds of polish (and inner solve) after a noisy solver's IPOPT run at most.
POLISH_ROUNDS = 4
#: A noisy solver's IPOPT line search counts as stalled after this many inner solves in one
#: iteration (a step accepted at once takes 1; planar's run never took more than 2).
STALL_TRIALS = 4


def _polished_rounds(problem, solver, cb, result, polish, check, t0) -> CoDesignResult:
    """IPOPT's design polished on the closed loop's gradient with the final inner solve's
    network; where a round stops at its reach (``not_converged``), the next starts from an
    inner solve at the design it reached (warm, from the last)."""
    rounds, message = [], result.message
    for k in range(POLISH_ROUNDS):
        if not result.success or cb.interrupted:
            break
        done = polished(problem, solver, result, polish, check)
        record = done.polish or {}
        rounds.append({"rho_from": [float(v) for v in result.rho], "rho_to": [float(v) for v in done.rho],
                       "stopped": record.get("stopped", record.get("reason", ""))})
        # the stochastic polish solves the HJB again at each design itself: one round is all
        if (not record.get("applied") or record.get("kind") == "stochastic" or done.status != RunStatus.NOT_CONVERGED
                or k == POLISH_ROUNDS - 1):
            result = done
            break
        inner = cb.solves.guarded(done.rho)  # a fresh inner solve where this round's reach ended
        if inner is None or not inner.success:
            result = done
            break
        message = f"{message}; polish round {k + 1} stopped at its reach, solved again at ρ = {np.round(done.rho, 6).tolist()}"
        result = dataclasses.replace(done, fun=inner.J, integral_V=float(inner.integral_V), jac=inner.grad_J,
                                     solution=inner, success=None, status=RunStatus.SUCCESS, message=message)
    floor = None if result.noise_floor is None else {**result.noise_floor, "inner_solves": cb.nsolves}
    return dataclasses.replace(result, nfev=cb.nsolves, wall_time=time.perf_counter() - t0, polish_rounds=rounds,
                               noise_floor=floor)


#: IPOPT stops once two successive iterations change J by less than this many times the
#: measured noise of w_c ∫ωV̂ (acceptable_obj_change_tol, with acceptable_iter = 2).
NOISE_MULTIPLE = 3.0


def _noise_floor(problem: Problem, cb: InnerSolveCallback, rho0) -> dict:
    """The noise of a noisy inner solver's ∫ωV at ρ0 and the IPOPT options it sets.

    The first solve at ρ0 is repeated, warm-started from itself (as every later solve is
    from its predecessor): the difference of the two ∫ωV̂ is the noise σ of one warm solve.
    IPOPT's acceptable test then stops where two successive iterations change J by less than
    ``NOISE_MULTIPLE`` · w_c σ (relative to max(1, |J|), as IPOPT scales it), with the
    gradient test relaxed to 1e-2. Where the closed loop's design gradient applies
    (deterministic regulators, :mod:`.polish`), the inner solves' d∫ωV/dρ comes from it
    instead of from the network's ∂V̂/∂ρ."""
    first = cb.solves.guarded(rho0)
    if first is None or not first.success:
        return {}
    try:
        again = cb.resolve(rho0)
    except KeyboardInterrupt:
        cb.interrupted = True
        return {}
    if not again.success:
        return {}
    noise = abs(again.integral_V - first.integral_V)
    J = problem.objective(rho0, first.integral_V)
    change = max(NOISE_MULTIPLE * problem.w_c * noise / max(1.0, abs(J)), 1e-9)
    gradient = "closed loop" if applies(problem, first) is None else "network"
    ipopt = {"acceptable_obj_change_tol": float(change), "acceptable_iter": 2, "acceptable_tol": 1e-2}
    scaling = {}
    if isinstance(first.value_function, TorchValueFunction):
        # L-BFGS's first step is −g/σ with σ = limited_memory_init_val (1 by default): planar's
        # went from ρ = 1 to 6.2 and back to 0.15, a fresh inner solve each. σ = the largest
        # eigenvalue of the network's Hessian of J makes it a (conservative) Newton step, and
        # the Jacobi scaling of the design makes that step Newton-sized in every parameter.
        H = network_hessian(problem, first)
        D = design_scaling(H)
        top = float(np.max(np.linalg.eigvalsh(D[:, None] * H * D[None, :])))
        if np.isfinite(top) and top > 0:
            ipopt["limited_memory_init_val"] = top
            scaling = {"design_scaling": D.tolist()}
    return {"noise_integral_V": float(noise), "integral_V_solves": [first.integral_V, again.integral_V],
            "gradient": gradient, "ipopt": ipopt, **scaling}


#: The design scaling's curvatures are floored at this fraction of the largest (a parameter on
#: which J is flat, or concave, is scaled at most 100× the most curved one's).
SCALING_FLOOR = 1e-4


def design_scaling(H) -> np.ndarray:
    """D with IPOPT's variables z = ρ / D: Jacobi scaling by the network's curvature of J,
    D_i ≈ 1/√H_ii (H_ii floored at ``SCALING_FLOOR`` · max_j H_jj), rounded to a power of two so
    that ρ = D z and z = ρ / D are exact in floating point (the inner solves' cache and journal
    are keyed on ρ's bits). L-BFGS starts from one scalar curvature for every variable: at the
    plant's α = 10 it was d_B's, 2389, and k_B, a hundred times less curved, moved by 1e-3 an
    iteration for 25 iterations. All ones where H has no positive diagonal."""
    h = np.diag(np.asarray(H, float)).copy()
    top = np.max(h) if h.size and np.all(np.isfinite(h)) else 0.0
    if not top > 0:
        return np.ones(len(h))
    h = np.maximum(h, SCALING_FLOOR * top)
    return np.exp2(np.round(-0.5 * np.log2(h)))


def _interrupted(problem, solver, cb, stats, t0, journal) -> CoDesignResult:
    """The partial result of an interrupted run: the last design solved successfully."""
    last = cb.last_good()
    rho = last.rho if last is not None else problem.rho0
    more = f"; resume the run to continue it (journal {journal})" if journal is not None else ""
    k = int(stats.get("iter_count", 0))
    return CoDesignResult.interrupted(
        problem, rho, message=f"interrupted after {cb.nsolves} inner solves ({k} IPOPT iterations); the design "
        f"is the last one solved{more}", strategy="nested", solver=solver.name, nit=k, nfev=cb.nsolves,
        wall_time=time.perf_counter() - t0, solution=last, history=cb.history,
        replayed_inner_solves=cb.replayed if journal is not None else None)
