"""The Euler–Maruyama step of the self-check and of the measured design gradient, refined until
the realised cost no longer depends on it.

Euler–Maruyama with the Brownian-bridge exit correction is weakly first order: the realised
cost J(h) ≈ J + c·h, so J(2h) − J(h) ≈ c·h is the bias of J(h). A fixed step does not carry
over between problems. On the stochastic LQR at d = 1000 (a ball of radius 8, σ = √2 I) a step
of 2e-3 moves a path by √(tr σσᵀ · dt) = 2 against a mean distance to the sphere of 0.008: with
the closed form's own feedback, the realised cost was 1.6% below V and the measured dJ/dρ
+0.0155 where it is zero (a design error of 0.8%); at dt = 1e-4 they were 0.05% and +0.0003
(the design notes, "The self-check's time step").

:func:`resolved_step` starts from the check's ``dt`` and halves it while the controlled
realised costs at 2h and h differ by more than :data:`STEP_BIAS` of the check's tolerance and
by more than :data:`STEP_BIAS_SIGMAS` standard errors of their difference, at most
:data:`STEP_REFINEMENTS` times. Where the two agree the step is the check's own (a problem that
needs no finer step pays one run at 2h, half the check's cost), and the last run is the check's.
:func:`resolved_gradient_step` refines it further for a measured design gradient, whose bias
can matter where the cost's does not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
import numpy as np

from .design_gradient import draw_initial_states, measure_design_gradient
from .simulation import simulate

__all__ = ["resolved_step", "resolved_gradient_step", "StepChoice", "STEP_BIAS", "STEP_BIAS_SIGMAS", "STEP_REFINEMENTS"]

#: The step is refined while J(2h) − J(h) exceeds this fraction of the check's tolerance (of |J(h)|) ...
STEP_BIAS = 0.125
#: ... and this many standard errors of the difference (fresh noise at each step) ...
STEP_BIAS_SIGMAS = 3.0
#: ... at most this many times (h down to dt/64).
STEP_REFINEMENTS = 6


@dataclass(frozen=True)
class StepChoice:
    """The step chosen, the last simulation (at that step), and the realised cost of each step
    tried: [(h, J(h), its standard error)], coarsest first."""

    dt: float
    simulation: object
    trials: tuple

    def to_dict(self) -> dict:
        return {"dt": self.dt, "trials": [{"dt": h, "realised": J, "standard_error": se} for h, J, se in self.trials]}


def resolved_step(problem, rho, value_function, check, horizon, **simulate_options) -> StepChoice:
    """The step for ``check``'s paths of ``value_function``'s feedback at ρ (module docstring);
    ``simulate_options`` are the check's own (:func:`~codesign.simulation.simulate`'s keywords),
    so that the returned simulation is the check's."""
    X0, w0 = draw_initial_states(problem, int(check.paths), check.seed)
    predicted = value_function.value(X0)

    def run(h):
        sim = simulate(problem, rho, value_function, samples=len(X0), seed=check.seed, dt=h, step_check=False,
                       horizon=horizon, initial_states=(X0, w0), max_seconds=check.max_seconds, **simulate_options)
        return sim, _realised(sim, w0, predicted)

    h = float(check.dt)
    _, coarse = run(2 * h)
    trials = [(2 * h, *coarse)]
    for k in range(STEP_REFINEMENTS + 1):
        sim, fine = run(h)
        trials.append((h, *fine))
        if k == STEP_REFINEMENTS or _agree(coarse, fine, check.tolerance):
            return StepChoice(h, sim, tuple(trials))
        coarse, h = fine, h / 2
    raise AssertionError("unreachable")


def resolved_gradient_step(problem, rho, value_function, check, horizon, paths: int, max_seconds):
    """(h, the gradient measured at h on ``paths`` paths, or None where the last halving was not
    measured): the step for measuring dJ/dρ (the stochastic polish), from :func:`resolved_step`'s,
    halved while the gradients measured at 2h and h differ in a component by more than
    :data:`STEP_BIAS_SIGMAS` standard errors of their difference, at most :data:`STEP_REFINEMENTS`
    more times. The cost's own bias can be within the check's budget while the gradient's is not
    (the stochastic LQR at d = 1000: at 2.5e-4 the realised cost was 0.13% below V and the
    measured dJ/dρ +0.0016 ± 0.0002 where it is zero). The measurement at h is the polish's
    first, so it is returned rather than repeated (at d = 100 it is 155 s)."""
    def measure(h):
        return measure_design_gradient(problem, rho, value_function, paths=paths, seed=check.seed, dt=h,
                                       horizon=horizon, max_seconds=max_seconds)

    h = resolved_step(problem, rho, value_function, check, horizon).dt
    coarse = measure(2 * h)
    for _ in range(STEP_REFINEMENTS):
        fine = measure(h)
        if not (np.all(np.isfinite(coarse.gradient)) and np.all(np.isfinite(fine.gradient))):
            return h, fine
        spread = STEP_BIAS_SIGMAS * np.hypot(coarse.standard_error, fine.standard_error)
        if np.all(np.abs(coarse.gradient - fine.gradient) <= spread):
            return h, fine
        coarse, h = fine, h / 2
    return h, None


def _realised(sim, w0, predicted) -> tuple[float, float]:
    """(Σ w_i (cost_i − martingale_i), its standard error); (inf, nan) where a path diverged."""
    _, _, cost = sim.trajectories
    if sim.martingale is not None:
        cost = cost - sim.martingale
    if not np.all(np.isfinite(cost)):
        return math.inf, math.nan
    N = len(cost)
    return float(np.sum(w0 * cost)), float(np.std(N * w0 * (cost - predicted), ddof=1) / math.sqrt(N))


def _agree(coarse, fine, tolerance: float) -> bool:
    """Whether J(2h) and J(h) agree: within the bias allowed, or within their noise."""
    (Jc, sc), (Jf, sf) = coarse, fine
    if not (math.isfinite(Jc) and math.isfinite(Jf)):
        return not math.isfinite(Jf)  # a diverging finer step is the check's to report
    diff = abs(Jc - Jf)
    return diff <= STEP_BIAS * tolerance * abs(Jf) or diff <= STEP_BIAS_SIGMAS * math.hypot(sc, sf)
