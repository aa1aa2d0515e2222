"""Algorithm 1's design, polished with the closed loop's own design gradient.

Algorithm 1 learns ∂V̂/∂ρ only from the exploration noise ρ_i = ρ + ε_i, and its ρ stops where
that learned derivative balances the design cost. Near the optimum dJ/dρ is a small difference
of two large terms, so a 1% error in d∫ωV̂/dρ moves ρ by a good fraction of a percent, and
along a direction where J is flat it moves ρ across much of its range (the measurements:
the design notes, "Nested PINN runs and the polish").

The closed loop measures that derivative without ∂V̂/∂ρ. For the feedback u = π(x) held
fixed, W = ∂V^π/∂ρ solves the HJB linearised in ρ along the closed loop, so from x₀

    W(x₀) = ∫₀^∞ e^{−γt} ∂_ρ[L̂ + ∂ₓVᵀ(f + g u)](x(t); ρ) dt,

and at the optimal policy W = dV*/dρ (the envelope theorem: the policy's own ρ-dependence
is second order). ∂ₓV̂ stands in for ∂ₓV, an error of first order in ∂ₓV̂'s, which the PINN
fits far better than ∂V̂/∂ρ. The integrand is integrated beside the cost (the self-check's
BDF integration) from the Gauss nodes x_i of ω (up to n_aug = 4; beyond, the self-check's
samples x_i ~ ω); over ω it enters as a control variate, so that the nodes integrate only
the network's error:

    d∫ωV/dρ ≈ ∫ω ∂_ρV̂ (quadrature)  +  Σ_i w_i (W(x_i) − ∂_ρV̂(x_i)).

A step then solves the box-constrained Newton problem min gᵀΔ + ½ΔᵀHΔ with g that gradient
(plus w_p∇J_p), H the network's Hessian of J in ρ with its eigenvalues floored at the first
step and, after it, the closed loop's own secant curvature along each coordinate that moved
(a direction the network sees as flat gets its curvature from them), and Δ within the bounds and a trust region of
``trust`` (5%) of |ρ_i|, and all steps together within ``reach`` (15%, the exploration
noise's width, on which V̂ was trained) of the trained design; V̂ is parametric in ρ, so the solution is
evaluated at the new design. A bound whose gradient points outward stays active. The steps
stop once one moves ρ by less than ``xtol``.

This applies to deterministic regulators (the trajectories end at the origin). A network on a
stochastic problem is moved by the gradient its paths measure instead
(:mod:`.stochastic_polish`); elsewhere the result is left as Algorithm 1 found it, with the
reason recorded.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..cpus import torch_on_one_thread
from ..heartbeat import stage
from ..errors import UsageError
from ..hjb.base import JointTrainingSolver, TorchValueFunction, relative_hjb_residual
from ..integrators import REGULATOR_HORIZON, Budget, SimulationBudgetError
from ..problem import Problem
from ..vocabulary import RunStatus
from ..selfcheck import SelfCheck, check_horizon
from .closed_loop_gradient import ClosedLoopGradient, scale_floor, _gradients
from .polish_states import (polish_states, states_are_sampled, states_needed, network_design_derivatives)
from .design_interval import design_interval
from .result import CoDesignResult, errors_of
from .stochastic_polish import stochastic_applies, stochastic_polished

__all__ = ["Polish", "polished", "polish_states", "applies", "ClosedLoopGradient", "closed_loop_integral_gradient",
           "network_hessian"]


@dataclass(frozen=True)
class Polish:
    """Settings of the polish of Algorithm 1's design (``--polish NAME=VALUE``).

    Parameters
    ----------
    steps
        Newton steps at most (5; 0 turns the polish off).
    trust
        Largest step, relative to max(|ρ_i|, 1% of the half-width of its bounds) (0.05).
    reach
        Farthest the steps together move ρ from the trained design, relative as ``trust``
        (0.15: the width of Algorithm 1's exploration noise, the region V̂ was trained on).
    recentre
        Where the steps stop at the reach inside the bounds, the network is solved again there
        (warm-started) and the steps go on around it, this many times at most (3); a polish
        still cut off at its reach leaves the run ``not_converged``.
    xtol
        The polish stops after a step below this, relative as ``trust`` (1e-4).
    rtol
        Relative tolerance of the BDF integration of the gradient (1e-4).
    max_seconds
        Wall-clock budget of all steps (240); where it runs out the last accepted design stays.
    precision
        Beyond four states, where the trajectories start at samples of ω: once the gradient is
        no longer clearly nonzero, the samples are raised until two standard errors of it are
        below the curvature times this, relative as ``trust`` (2e-3; :mod:`.polish_states`), and
        a step below it then ends the steps ...
    max_states
        ... up to this many (1024).
    stochastic_steps
        Stochastic problems (:mod:`.stochastic_polish`): measurements of dJ/dρ at most (8).
    stochastic_trust
        ... the largest step, a fraction of each parameter's range (0.25).
    design_tol
        ... the precision to which the design is pinned, relative to |ρ_i| (floored at 0.5% of
        its range) (0.02): the paths are raised until two standard errors of dJ/dρ are below
        the curvature times it. What the design is known to in the end is the result's
        ``rho_interval`` (:mod:`.design_interval`).
    max_paths
        ... the most paths of one measurement (8192).
    stochastic_max_seconds
        ... the wall-clock budget of all measurements and solves (900).

    Examples
    --------
    >>> import codesign
    >>> off = codesign.Polish(steps=0)              # no polish of the trained design
    >>> res = codesign.solve("planar", "pinn", "simultaneous", polish=off)   # doctest: +SKIP
    """

    steps: int = 5
    trust: float = 0.05
    reach: float = 0.15
    recentre: int = 3
    xtol: float = 1e-4
    rtol: float = 1e-4
    max_seconds: float = 240.0
    precision: float = 2e-3
    max_states: int = 1024
    stochastic_steps: int = 8
    stochastic_trust: float = 0.25
    design_tol: float = 0.02
    max_paths: int = 8192
    stochastic_max_seconds: float = 900.0

    def __post_init__(self):
        if int(self.steps) < 0:
            raise UsageError(f"polish: steps must be ≥ 0 (0: off), got {self.steps!r}")
        if int(self.recentre) < 0:
            raise UsageError(f"polish: recentre must be ≥ 0 (0: stop at the reach), got {self.recentre!r}")
        for name in ("stochastic_steps", "max_paths", "max_states"):
            if int(getattr(self, name)) < 1:
                raise UsageError(f"polish: {name} must be ≥ 1, got {getattr(self, name)!r}")
        for name in ("trust", "reach", "xtol", "rtol", "max_seconds", "precision", "stochastic_trust", "design_tol",
                     "stochastic_max_seconds"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise UsageError(f"polish: {name} must be a positive finite number, got {v!r}")


@torch_on_one_thread()  # many small torch operations: as fast on one thread, and no stalls under load
def polished(problem: Problem, solver: JointTrainingSolver, result: CoDesignResult, polish: Optional[Polish],
             check: Optional[SelfCheck]) -> CoDesignResult:
    """``result`` of Algorithm 1 with its design polished (module docstring), or as it was where
    the polish does not apply; ``polish`` records what was done."""
    sol = result.solution
    if polish is None or polish.steps == 0 or not result.success or sol is None:
        return result
    why = stochastic_applies(problem, sol) if problem.is_stochastic else applies(problem, sol)
    if problem.is_stochastic and why is None:
        return stochastic_polished(problem, solver, result, polish, check,
                                   network=network_design_derivatives(problem, sol))
    if why:
        return dataclasses.replace(result, polish={"applied": False, "reason": why})
    t0 = time.perf_counter()
    trained = np.asarray(result.rho, float)
    sol, rho, steps, note, states, at_reach, recentred, last = _rounds(problem, solver, sol, trained, polish, check)
    if at_reach:
        note += f"; ρ is at the polish's reach ({polish.reach:.0%} of |ρ| from the design the network was trained at)"
    interval = _interval(problem, rho, last, polish)
    record = {"applied": True, "rho_trained": [float(v) for v in result.rho], "steps": steps, "stopped": note,
              "states": states, "recentred": recentred, "wall_time_s": time.perf_counter() - t0}
    if np.array_equal(rho, result.rho):
        return dataclasses.replace(result, polish=record, rho_interval=interval)
    inner = solver.solution_at(sol, rho)
    if not inner.success:
        record["rejected"] = f"the solution at the polished design failed: {inner.message}"
        return dataclasses.replace(result, polish=record)
    moved = ", ".join(f"{a:.6g} → {b:.6g}" for a, b in zip(result.rho, rho))
    message = f"{result.message}; polished on the closed loop's design gradient in {len(steps)} step(s): ρ {moved}"
    if recentred:
        message += f" (the network solved again at {len(recentred)} design(s) on the way)"
    status = {}
    if at_reach:  # Algorithm 1's design was too far from the optimum for the polish to finish
        status = {"success": None, "status": RunStatus.NOT_CONVERGED}
        message = (f"not converged: the polish stopped at its reach ({polish.reach:.0%} of |ρ| from the trained "
                   f"design), so ρ is not an optimum; train longer (raise epochs, or leave stop on); {message}")
    elif interval is not None and not interval.contains(rho):
        status = {"success": None, "status": RunStatus.NOT_CONVERGED}
        message = (f"not converged: ρ lies outside the interval its own closed-loop gradient allows "
                   f"({interval.describe(problem.rho_names)}); {message}")
    return dataclasses.replace(
        result, rho=rho, fun=inner.J, integral_V=inner.integral_V, design_cost=problem.evaluate_design_cost(rho),
        jac=inner.grad_J, solution=inner, wall_time=result.wall_time + record["wall_time_s"],
        message=message, polish=record, rho_interval=interval, details=errors_of(result.details, inner), **status)


def _rounds(problem, solver, sol, trained, polish: Polish, check):
    """The Newton steps from the trained design, and where they stop at the reach inside the
    bounds (V̂ is trained only that far), the network solved again there, warm-started, and the
    steps resumed around it, ``recentre`` times at most: (the last solution, the design, the
    steps' records, why they stopped, the states, whether at the reach, the designs re-solved
    at, the last measurement)."""
    check = check or SelfCheck()
    steps, recentred, curvature, rho = [], [], None, trained.copy()
    while True:
        rho, more, note, states, last = _newton_steps(problem, sol.value_function, rho, polish, check, curvature)
        steps += more
        reach_scale = np.maximum(np.abs(trained), scale_floor(problem))
        inside = (rho > problem.rho_lower) & (rho < problem.rho_upper)
        at_reach = bool(np.any(inside & (np.abs(rho - trained) >= polish.reach * reach_scale * (1 - 1e-9))))
        if not at_reach or len(recentred) >= int(polish.recentre) or last is None:
            return sol, rho, steps, note, states, at_reach, recentred, last
        rho = _recentre_target(problem, last, rho, polish.reach * reach_scale)
        stage(f"polish: solving the HJB again at ρ = {np.round(rho, 6).tolist()}, beyond the polish's reach "
              "(warm-started)")
        inner = solver.solve(problem, rho, warm_start=sol)
        if not inner.success:
            return sol, rho, steps, note + f"; the solve at the reach failed ({inner.message})", states, True, \
                recentred, last
        recentred.append([float(v) for v in rho])
        sol, trained = inner, rho.copy()
        curvature = None if last is None else np.diag(last["H"])


def _recentre_target(problem, last, rho, reach) -> np.ndarray:
    """Where the network is solved again once the steps reach their reach at ``rho``: the
    Newton point of the last closed-loop gradient (the steps' own target), at most
    :data:`RECENTRE_REACHES` reaches from ``rho`` and inside the bounds. The network is trained
    afresh there, so the jump leaves nothing to extrapolate; a parameter whose optimum is
    near 0 (a damper) is not walked there in steps of 15% of itself."""
    c = np.abs(np.diag(last["H"]))
    with np.errstate(divide="ignore", invalid="ignore"):
        newton = np.where(c > 0, last["rho"] - last["gradient"] / np.where(c > 0, c, 1.0), rho)
    far = RECENTRE_REACHES * reach
    return problem.clip_rho(np.clip(newton, rho - far, rho + far))


def _interval(problem, rho, last, polish: Polish):
    """The design's interval (:mod:`.design_interval`) from the last gradient the polish measured:
    its noise (sampled states) and, as its bias, the larger of the closed loop's disagreement
    with V̂ on the same states, |realised − predicted|/|predicted|, and V̂'s relative HJB
    residual there (which, unlike the first, no cancellation along the trajectories hides),
    plus the integrator's tolerance, as a fraction of w_c Σ_i w_i |∂_ρV(x_i)| (a feedback
    whose HJB is met to 0.1% is taken to know each state's ∂_ρV to 0.1% of its size; the sum of sizes, not of values, so that a
    component whose states cancel, a damper's near its optimum, is not held to nothing)."""
    if last is None:
        return None
    g, se, H = last["gradient"], last["se"], last["H"]
    rel = abs(last["realised"] - last["predicted"]) / max(abs(last["predicted"]), 1e-300)
    residual = relative_hjb_residual(problem, last["rho"], last["value_function"], last["states"])
    bias = (max(rel, residual) + polish.rtol) * last["size"]
    return design_interval(last["rho"], g, se, bias, np.diag(H), problem.rho_lower, problem.rho_upper,
                           source="the closed loop's dJ/dρ, its consistency with V̂ as its bias, and the curvature "
                                  "of J (the secant of the closed loop's gradients where a step was made)")


#: A solve at the reach goes to the steps' Newton point, at most this many reaches away.
RECENTRE_REACHES = 4.0


def _newton_steps(problem: Problem, vf, rho, polish: Polish, check: SelfCheck, curvature=None):
    """The polish's Newton steps from the trained design ``rho`` (module docstring): (the last
    design, the steps' records, why they stopped, the number of states). Where the states are
    samples of ω and the gradient is not clearly nonzero, they are raised as
    :func:`~codesign.outer.polish_states.states_needed` asks and the gradient measured again
    at the same design (the secant then starts afresh: its two gradients must share states)."""
    X0, w0 = polish_states(problem, check)
    horizon = check_horizon(problem, check) or REGULATOR_HORIZON
    floor = scale_floor(problem)
    trained = rho.copy()
    reach_scale = np.maximum(np.abs(trained), floor)
    steps, note = [], f"the maximum of {polish.steps} steps was reached"
    budget = Budget(polish.max_seconds)
    last = None  # (ρ, closed-loop gradient, curvature) of the previous step
    measured = None  # the last measurement: the result's interval rests on it
    while len(steps) < int(polish.steps):
        try:
            g_sim, g_net, H, (realised, predicted, size), se = _gradients(problem, vf, rho, X0, w0, horizon, polish,
                                                                           budget)
        except SimulationBudgetError as e:
            note = f"stopped: {e}"
            break
        if not (np.all(np.isfinite(g_sim)) and np.all(np.isfinite(H))):
            note = "stopped: the closed loop's design gradient is not finite"
            break
        if last is not None:  # the curvature the closed loop's gradients show along the last step
            H = _secant(last[2], rho - last[0], g_sim - last[1])
        elif curvature is not None:  # an earlier round's secants: J's curvature, not this network's
            H = np.diag(np.where(np.isfinite(curvature) & (curvature > 0), curvature, np.diag(H)))
        scale = np.maximum(np.abs(rho), floor)
        need = states_needed(g_sim, se, np.diag(H), scale, polish.precision, len(X0), polish.max_states)
        if states_are_sampled(problem) and need > len(X0):
            more = polish_states(problem, check, need)
            if len(more[0]) > len(X0):
                (X0, w0), last = more, None
                continue
        last = (rho.copy(), g_sim, H)
        measured = {"rho": rho.copy(), "gradient": g_sim, "se": se, "H": H, "realised": realised,
                    "predicted": predicted, "size": size, "states": X0, "value_function": vf}
        lo = np.maximum(problem.rho_lower, trained - polish.reach * reach_scale)
        hi = np.minimum(problem.rho_upper, trained + polish.reach * reach_scale)
        step = _newton_step(g_sim, H, rho, lo, hi, polish.trust * scale)
        steps.append({"rho": rho.tolist(), "gradient_closed_loop": g_sim.tolist(), "gradient_network": g_net.tolist(),
                      "standard_error": se.tolist(), "states": len(X0), "step": step.tolist()})
        rho = problem.clip_rho(rho + step)
        moved = np.max(np.abs(step) / scale)
        if moved <= polish.xtol or (moved <= polish.precision and _precise(se, H, scale, polish.precision)):
            note = "converged"
            break
    return rho, steps, note, len(X0), measured


def _precise(se, H, scale, precision: float) -> bool:
    """Whether a sampled gradient knows the design to ``precision`` (two standard errors within
    the curvature times it): a step below that is within its noise, and the steps stop there."""
    return bool(np.all(se > 0) and np.all(2 * se <= np.abs(np.diag(H)) * precision * scale))


def applies(problem: Problem, solution) -> Optional[str]:
    """None where the closed loop's design gradient applies to ``solution``, else why not."""
    if problem.is_stochastic or not problem.is_regulator:
        return "the polish integrates deterministic regulators only"
    if solution is None or not isinstance(solution.value_function, TorchValueFunction):
        return "the polish needs a value function parametric in ρ"
    return None


@torch_on_one_thread()
def closed_loop_integral_gradient(problem: Problem, solution, check: Optional[SelfCheck] = None,
                                  polish: Polish = Polish()) -> ClosedLoopGradient:
    """d∫ωV/dρ at ``solution``'s design from its closed loop (module docstring), for the nested
    strategy's inner solves, with the loop's realised and V̂'s predicted cost; NaN where the
    loop diverges."""
    check = check or SelfCheck()
    X0, w0 = polish_states(problem, check)
    horizon = check_horizon(problem, check) or REGULATOR_HORIZON
    g, _, _, (realised, predicted, _), _ = _gradients(problem, solution.value_function, np.asarray(solution.rho, float),
                                                X0, w0, horizon, polish, Budget(polish.max_seconds), hessian=False)
    dI = (g - problem.objective_gradient(solution.rho, np.zeros(problem.l))) / problem.w_c if problem.w_c \
        else np.zeros(problem.l)
    return ClosedLoopGradient(dI, realised, predicted)


def network_hessian(problem: Problem, solution) -> np.ndarray:
    """The Hessian in ρ of J = w_p J_p + w_c ∫ωV̂ of a parametric value function at its design."""
    return network_design_derivatives(problem, solution)[1]


def _secant(H, s, y):
    """The curvature after a step s that changed the closed loop's gradient by y: along each
    coordinate that moved, its own secant y_i/s_i where that is positive (a convex model),
    else what it was; off the diagonal nothing. A full BFGS update let one steep coordinate
    (the plant's d_B, whose gradient swings by 33 across its optimum) inflate the curvature of
    a flat one moving towards its bound (k_B), whose steps then shrank to 0.08 with its
    gradient still 0.7; the trust region bounds what the decoupled model can do."""
    d = np.diag(H).copy()
    moved = np.abs(s) > 1e-12 * max(1.0, float(np.max(np.abs(s))))
    with np.errstate(divide="ignore", invalid="ignore"):
        c = np.where(moved, y / np.where(moved, s, 1.0), 0.0)
    d = np.where(moved & (c > 0), c, d)
    return np.diag(d)


def _newton_step(g, H, rho, lo, hi, radius):
    """argmin gᵀΔ + ½ΔᵀHΔ over the box ∩ trust region, H with its eigenvalues floored at 1e-3 of
    the largest (a direction the network sees as flat or concave gets a long step, which the
    trust region bounds). A diagonal H (the secants' decoupled model) is solved coordinate by
    coordinate with |H_ii|: a floor shared across coordinates let the plant's steep d_B
    (secant 6300) hold its flat k_B to steps of 0.1 (0.59/6.3) with ∂J/∂k_B still 0.6."""
    from scipy.optimize import minimize

    lower = np.maximum(lo - rho, -radius)
    upper = np.minimum(hi - rho, radius)
    if np.count_nonzero(H - np.diag(np.diag(H))) == 0:
        c = np.abs(np.diag(H))
        with np.errstate(divide="ignore", invalid="ignore"):
            step = np.where(c > 0, -g / np.where(c > 0, c, 1.0), -np.sign(g) * np.inf)
        return np.clip(np.nan_to_num(step, nan=0.0), lower, upper)
    vals, vecs = np.linalg.eigh(H)
    top = max(np.max(np.abs(vals)), 1e-12)
    Hp = (vecs * np.maximum(np.abs(vals), 1e-3 * top)) @ vecs.T
    res = minimize(lambda d: (g @ d + 0.5 * d @ Hp @ d, g + Hp @ d), np.zeros_like(rho), jac=True,
                   method="L-BFGS-B", bounds=list(zip(lower, upper)), options={"ftol": 1e-15, "gtol": 1e-14})
    return np.clip(res.x, lower, upper)
