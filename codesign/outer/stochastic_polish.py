"""A network's design on a stochastic problem, moved by the closed loop's measured dJ/dρ.

A network's learned ∂V̂/∂ρ can point the wrong way where V̂ itself is right (Algorithm 1
can drive a design to a bound where the closed loop's own dJ/dρ, :mod:`codesign.design_gradient`,
says clearly that the optimum is inside). This polish follows the measured gradient instead:

1. at the design ρ_k, measure g_k = dJ/dρ and its standard error s_k on N_k paths, with the same
   starts and noise at every design (common random numbers);
2. stop where every free component is within two standard errors of zero and s_k is within
   its target c_i·δ_i/2 (c_i the curvature, δ_i = ``design_tol`` of |ρ_i|: the design is
   then known to δ_i), or where the paths needed exceed ``max_paths``;
3. otherwise, where a component is not clearly nonzero, measure again on the paths that reach
   the target, N = (spread/target)² (:func:`~codesign.design_gradient.paths_for`), and go back to 2;
4. step: Δ_i = −g_i/c_i with c_i the secant curvature of the last two measurements (the first
   step, with no curvature yet, is ``design_step`` of the range along −g; a non-positive secant
   doubles the last step), within the bounds and ``stochastic_trust`` of the range;
5. solve the HJB at the new design, warm-started from the last network, and go back to 1.

Each step is recorded. The network is solved again at each design because V̂ is only trained
near the design it was trained at (Algorithm 1's exploration is 15% of |ρ|).

A biased gradient. The paths measure ∂_ρV^π of the feedback π they run; that equals dV*/dρ
only at the optimal π, and the difference is of first order in π's error, while J's is of
second order. So a slightly suboptimal feedback can show a gradient several standard errors
from zero at the optimum (the stochastic LQR at d = 20: −0.042 ± 0.0125 where the truth is
−0.003). The network's own dJ/dρ at the trained design (Algorithm 1 stopped where it is
about zero) is a second estimate. Where the two disagree beyond two standard errors, a
step is kept only where a paired comparison of J at the two designs (same paths and noise)
shows J lower beyond two standard errors; otherwise Algorithm 1's design stands, and the
result's interval (:mod:`.design_interval`) spans both estimates' optima and both designs.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Optional

import numpy as np

from ..check_step import resolved_gradient_step
from ..design_gradient import DesignGradient, measure_design_gradient, paired_difference, paths_for
from ..heartbeat import stage
from ..hjb.base import HJBSolver
from ..integrators import SimulationBudgetError
from ..problem import Problem
from ..selfcheck import SelfCheck, check_horizon, path_gradient_unavailable
from ..vocabulary import RunStatus
from .design_interval import DesignInterval, design_interval
from .result import CoDesignResult

__all__ = ["stochastic_polished", "stochastic_applies", "first_paths"]


def first_paths(check: SelfCheck) -> int:
    """The paths of a first measurement: four times the self-check's, at least 512, so that the
    control variates' features (:func:`~codesign.control_variates.feature_degree`) reach
    degree 4 in two dimensions."""
    return max(4 * int(check.paths), 512)


def stochastic_applies(problem: Problem, solution) -> str | None:
    """None where the measured design gradient can move ``solution``'s design, else why not."""
    if solution is None:
        return "the stochastic polish needs a solution"
    return path_gradient_unavailable(problem, solution.value_function)


def stochastic_polished(problem: Problem, solver: HJBSolver, result: CoDesignResult, polish, check,
                        network=None) -> CoDesignResult:
    """``result`` with its design moved along the closed loop's measured gradient (module
    docstring). ``network`` is (gradient, Hessian) of the network's own J in ρ at the trained
    design: the Hessian's diagonal sizes the paths of a first measurement that finds no clear
    direction (where it is positive; every step takes the curvature the closed loop's own
    gradients show), and the gradient is the second estimate that exposes a biased measurement
    (module docstring, "A biased gradient")."""
    check = check or SelfCheck()
    t0 = time.perf_counter()
    walk = _Walk(problem, polish, check)
    g_net = None
    if network is not None:
        g_net, H = (np.asarray(a, float) for a in network)
        c = np.diag(H)
        walk.curvature = np.where(np.isfinite(c) & (c > 0), c, np.nan)
        walk.network_curvature = walk.curvature.copy()
    record = {"applied": True, "kind": "stochastic", "rho_trained": [float(v) for v in result.rho], "dt": None}
    verdicts = []

    def judge(first, m):  # the first step, where the two gradients disagreed: kept only on J's evidence
        verdicts.append(_verdict(problem, result, first, m, g_net, walk, record))
        reverted = verdicts[-1] is not None and verdicts[-1][0] == "reverted"
        if reverted:  # the closed loop's own curvature along the step not taken, for the interval
            walk.moved(first.rho, first)
            walk.secant(m.rho, m.gradient)
        return reverted

    sol, rho, steps, note, first, last = _walk(problem, solver, result, polish, walk, judge)
    record.update(steps=[m.to_dict() | extra for m, extra in steps], stopped=note, dt=walk.dt)
    if g_net is not None:
        record["gradient_network"] = g_net.tolist()
    settled = note.startswith("the gradient is")
    verdict = next((v for v in verdicts if v is not None), None)
    rejected = ()
    if verdict is not None and verdict[0] == "reverted":  # Algorithm 1's design stands
        rejected = (last.rho,)
        sol, rho, last, settled = result.solution, np.asarray(result.rho, float), first, True
    interval = _interval(problem, rho, last, first, g_net, walk, verdict, rejected)
    record["wall_time_s"] = time.perf_counter() - t0
    return _polished_result(problem, result, sol, rho, record, note, settled, interval, len(steps))


def _walk(problem, solver, result, polish, walk, judge):
    """The measurements and steps (module docstring, 1–5): (the last solution and design, the
    (measurement, record) of each step, why they stopped, the first and last measurement).
    ``judge(first, m)`` is asked after the first step's measurement ``m``; True stops the walk
    there (the step is not taken)."""
    sol, rho = result.solution, np.asarray(result.rho, float)
    steps, note = [], f"the maximum of {polish.stochastic_steps} steps was reached"
    paths, first, last, t0 = walk.least, None, None, time.perf_counter()
    for k in range(int(polish.stochastic_steps)):
        stage(f"stochastic polish: measuring dJ/dρ at ρ = {np.round(rho, 6).tolist()} ({k + 1} of at most "
              f"{polish.stochastic_steps})")
        try:
            m, paths, settled = walk.measure(rho, sol, paths)
        except SimulationBudgetError as e:
            note = f"stopped: {e}"
            break
        if m is None:
            note = "stopped: the closed loop's paths did not all stay finite"
            break
        extra = {}
        steps.append((m, extra))
        first, last = first or m, m
        if len(steps) == 2 and judge(first, m):
            note = "the first step was not taken: J there is not lower beyond two standard errors"
            break
        if settled:
            note = settled
            break
        step = walk.step(rho, m)
        extra["step"] = step.tolist()
        new = problem.clip_rho(rho + step)
        if np.array_equal(new, rho):
            note = "stopped: the step is held by the bounds"
            break
        stage(f"stochastic polish: solving the HJB at ρ = {np.round(new, 6).tolist()} (warm-started)")
        t_solve = time.perf_counter()
        inner = solver.solve(problem, new, warm_start=sol)
        extra["solve"] = {"epochs": int(inner.nit), "wall_time_s": time.perf_counter() - t_solve,
                          "warm_started": bool(inner.info.get("warm_started", False))}
        if not inner.success:
            note = f"stopped: the solve at ρ = {np.round(new, 6).tolist()} failed ({inner.message})"
            break
        walk.moved(rho, m)
        sol, rho, last = inner, new, None
        if time.perf_counter() - t0 > polish.stochastic_max_seconds:
            note = f"stopped: the budget of {polish.stochastic_max_seconds:g} s was spent"
            break
    return sol, rho, steps, note, first, last


def _verdict(problem, result, first, last, g_net, walk, record):
    """Where the closed loop's gradient ``first`` at the trained design disagrees with the
    network's own beyond two standard errors: the paired comparison of J there and at the
    first step's design (``last``; common random numbers), ("kept" or "reverted", ΔJ, its
    standard error); None where no comparison is needed (or none could be made)."""
    if g_net is None:
        return None
    free = walk.free(np.asarray(result.rho, float), first.gradient)
    if not np.any(free & (np.abs(first.gradient - g_net) > 2 * first.standard_error)):
        return None
    if last is None or last.costs is None:
        return None
    base = first
    if first.paths != last.paths:  # the trained design on the final measurement's paths
        base = walk.measure_at(np.asarray(result.rho, float), result.solution, last.paths)
    diff, se = paired_difference(problem, base, last)
    kept = math.isfinite(diff) and diff < -2 * se
    record["comparison"] = {"delta_J": diff, "standard_error": se, "paths": int(last.paths),
                            "gradient_closed_loop": first.gradient.tolist(), "gradient_network": g_net.tolist(),
                            "kept": bool(kept)}
    return ("kept" if kept else "reverted", diff, se)


def _interval(problem, rho, m, first, g_net, walk, verdict, rejected=()) -> Optional[DesignInterval]:
    """The design's interval (:mod:`.design_interval`) from the measurement ``m`` at ``rho``,
    with the curvature the closed loop's secants showed (else the network's); where the
    network's gradient disagreed with the closed loop's at the trained design, the network's
    optimum and the compared design join the hull."""
    if m is None:
        return None
    c = np.where(np.isfinite(walk.curvature), walk.curvature, walk.network_curvature)
    also = []
    if verdict is not None:  # the network's optimum and, where the step was not taken, its design
        known = np.isfinite(c) & (c > 0)
        also.append(np.where(known, first.rho - g_net / np.where(known, c, 1.0), first.rho))
        also.extend(rejected)
    source = "the closed loop's measured dJ/dρ and the secant curvature of its gradients"
    if verdict is not None:
        source += (f"; the network's dJ/dρ disagreed with it, and a paired comparison of J "
                   f"({verdict[1]:+.3g} ± {verdict[2]:.2g}) {'confirmed' if verdict[0] == 'kept' else 'did not confirm'}"
                   " the step")
    return design_interval(rho, m.gradient, m.standard_error, np.zeros(problem.l), c, problem.rho_lower,
                           problem.rho_upper, source=source, also=also)


def _polished_result(problem, result, sol, rho, record, note, settled, interval, count) -> CoDesignResult:
    """The result the polish leaves: its design, solution, record and interval, and a status that
    is not a success where the steps did not settle or ρ lies outside its own interval."""
    wall = result.wall_time + record["wall_time_s"]
    comparison = record.get("comparison")
    outside = interval is not None and not interval.contains(rho)
    if sol is result.solution:
        if outside:  # the gradient at the trained design is significant, and no step was kept
            return dataclasses.replace(
                result, polish=record, wall_time=wall, rho_interval=interval, success=None,
                status=RunStatus.NOT_CONVERGED,
                message=(f"not converged: ρ lies outside the interval its own measurements allow "
                         f"({interval.describe(problem.rho_names)}; {note}); {result.message}"))
        why = ""
        if comparison is not None and not comparison["kept"]:
            why = (f"; the step to ρ = {np.round(record['steps'][-1]['rho'], 6).tolist()} was not taken: the network's "
                   f"dJ/dρ disagrees with the closed loop's, and J there is {comparison['delta_J']:+.3g} ± "
                   f"{comparison['standard_error']:.2g} of J here (no evidence of a decrease)")
        return dataclasses.replace(result, polish=record, wall_time=wall, rho_interval=interval,
                                   message=result.message + why)
    moved = ", ".join(f"{a:.6g} → {b:.6g}" for a, b in zip(result.rho, rho))
    status = {}
    if not settled or outside:
        status = {"success": None, "status": RunStatus.NOT_CONVERGED}
        if outside and settled:
            note += "; ρ lies outside the interval its own measurements allow"
    message = (f"{'' if not status else 'not converged: '}{result.message}; polished on the closed loop's "
               f"measured dJ/dρ in {count} measurement(s): ρ {moved} ({note})")
    return dataclasses.replace(
        result, rho=rho, fun=sol.J, integral_V=sol.integral_V, design_cost=problem.evaluate_design_cost(rho),
        jac=sol.grad_J, solution=sol, wall_time=wall, message=message, polish=record, rho_interval=interval,
        **status)


class _Walk:
    """The polish's state between measurements: the last design and gradient, the curvature
    along each coordinate, and the precision each coordinate needs."""

    def __init__(self, problem: Problem, polish, check: SelfCheck):
        self.problem, self.polish, self.check = problem, polish, check
        lo, hi = (np.asarray(b, float) for b in (problem.rho_lower, problem.rho_upper))
        self.lo, self.hi = lo, hi
        span = hi - lo
        self.span = np.where(np.isfinite(span), span, np.maximum(np.abs(np.asarray(problem.rho0, float)), 1.0))
        self.least = first_paths(check)
        self.curvature = np.full(problem.l, np.nan)
        #: the network's own curvature, where the closed loop's secants have not measured one
        self.network_curvature = np.full(problem.l, np.nan)
        #: the scale each parameter's precision is relative to: |ρ0|, floored at 1% of the
        #: half-width of its bounds (a parameter whose optimum is near 0 is not asked for 0.25%
        #: of nothing)
        rho0 = np.abs(np.asarray(problem.rho0, float))
        self.scale = np.maximum(rho0, 0.005 * self.span)
        self.last = None  # (ρ, g) of the previous design
        self.horizon = check_horizon(problem, check)
        #: the Euler–Maruyama step, resolved at the first design (:mod:`codesign.check_step`)
        self.dt = None

    def measure(self, rho, sol, paths) -> tuple[DesignGradient | None, int, str]:
        """The gradient at ρ on enough paths to say whether it is zero; (measurement, paths, why
        the polish stops there or '')."""
        pol = self.polish
        first = None
        if self.dt is None:  # the step's own measurement at the step is this design's first
            self.dt, first = resolved_gradient_step(self.problem, rho, sol.value_function, self.check, self.horizon,
                                                    paths, pol.stochastic_max_seconds)
        while True:
            m, first = first, None
            if m is None:
                m = measure_design_gradient(self.problem, rho, sol.value_function, paths=paths, seed=self.check.seed,
                                            dt=self.dt, horizon=self.horizon, max_seconds=pol.stochastic_max_seconds)
            if not np.all(np.isfinite(m.gradient)):
                return None, paths, ""
            free = self.free(rho, m.gradient)
            small = np.abs(m.gradient) <= 2 * m.standard_error
            known = np.isfinite(self.curvature) & (self.curvature > 0)
            if np.any(free & ~small) or not np.all(known[free]):
                return m, paths, ""  # a clear direction, or a curvature still to measure: step
            scale = np.maximum(np.abs(rho), self.scale)
            target = 0.5 * self.curvature * pol.design_tol * scale
            if not free.any() or np.all(m.standard_error[free] <= target[free]):
                return m, paths, ("the gradient is within two standard errors of zero on every free coordinate "
                                  f"({paths} paths; the design known to {pol.design_tol:.2%} of |ρ|)")
            need = paths_for(m.spread[free], target[free], self.least, pol.max_paths)
            if need <= paths:
                return m, paths, (f"the gradient is within two standard errors of zero on {paths} paths, the most "
                                  f"the path limit max_paths = {pol.max_paths} allows")
            paths = need

    def measure_at(self, rho, sol, paths) -> DesignGradient:
        """One measurement at ρ on ``paths`` paths, the step and seed of the others."""
        return measure_design_gradient(self.problem, rho, sol.value_function, paths=paths, seed=self.check.seed,
                                       dt=self.dt, horizon=self.horizon, max_seconds=self.polish.stochastic_max_seconds)

    def free(self, rho, g) -> np.ndarray:
        """Coordinates not held at a bound by a gradient pointing out of the box."""
        tol = 1e-9 * self.span
        held = ((rho <= self.lo + tol) & (g > 0)) | ((rho >= self.hi - tol) & (g < 0))
        return ~held

    def step(self, rho, m: DesignGradient) -> np.ndarray:
        """The next step (module docstring, 4), within the bounds and the trust region."""
        g = m.gradient
        first = self.check.design_step * self.span
        last_len = first
        if self.last is not None:
            last_len = np.maximum(np.abs(rho - self.last[0]), first / 4)
            concave = self.secant(rho, g)
        else:
            concave = np.zeros(len(g), bool)
        c = self.curvature
        known = np.isfinite(c) & (c > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            newton = np.where(known, -g / np.where(known, c, 1.0), 0.0)
        # no curvature yet: the first step's length; a secant that is not positive: twice the last
        step = np.where(concave, -np.sign(g) * 2 * last_len, np.where(known, newton, -np.sign(g) * first))
        radius = self.polish.stochastic_trust * self.span
        step = np.clip(step, -radius, radius)
        return np.clip(rho + step, self.lo, self.hi) - rho

    def secant(self, rho, g) -> np.ndarray:
        """Take the curvature along each coordinate from the last design's gradient to ``g`` at
        ρ, where it is positive; returns where it is not (the coordinates that moved into a
        concave stretch)."""
        s, y = np.asarray(rho, float) - self.last[0], np.asarray(g, float) - self.last[1]
        moved = np.abs(s) > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            sec = np.where(moved, y / np.where(moved, s, 1.0), np.nan)
        self.curvature = np.where(moved & (sec > 0), sec, self.curvature)
        return moved & ~(sec > 0)

    def moved(self, rho, m: DesignGradient) -> None:
        """Remember the design a step left and its gradient (for the next secant)."""
        self.last = (np.asarray(rho, float).copy(), m.gradient.copy())
