"""The design gradient a stochastic closed loop realises, measured on its own paths.

For the feedback u = π(x) of V̂ held fixed, ∂_ρV^π solves the HJB linearised in ρ along the
closed loop, so by Feynman–Kac each path from x₀ carries an unbiased estimate of ∂_ρV^π(x₀)
(:func:`~codesign.integrators.euler_maruyama`); at the optimal policy ∂_ρV^π = dV*/dρ (the
envelope theorem), so

    dJ/dρ = w_p ∇J_p + w_c Σ_i w_i G_i,   x_i ~ ω,

needs no ∂V̂/∂ρ of the network, only its ∂ₓV̂ (which the HJB residual trains). The mean is taken
with the control variates of :mod:`codesign.control_variates`, which divide its standard error
by three to twenty on the problems measured. The number of paths follows
from the spread measured per path (:func:`paths_for`), not from a constant.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Optional

import numpy as np

from .control_variates import controlled_mean
from .problem import Problem
from .simulation import simulate

__all__ = ["DesignGradient", "measure_design_gradient", "paths_for", "draw_initial_states", "INITIAL_STATES_STREAM",
           "paired_difference"]

#: Entropy that keeps the initial states' random stream apart from the noise's (the self-check's).
INITIAL_STATES_STREAM = 20


@dataclass(frozen=True)
class DesignGradient:
    """dJ/dρ measured on a stochastic closed loop's paths, with its standard error.

    ``integral_gradient`` is d∫ωV/dρ alone; ``spread`` the controlled estimate's standard
    deviation per path (se·√paths), from which :func:`paths_for` sizes the next measurement;
    ``realised`` and ``predicted`` are Σ w_i cost_i (less its martingale) and Σ w_i V̂(x_i)."""

    rho: np.ndarray
    gradient: np.ndarray
    standard_error: np.ndarray
    integral_gradient: np.ndarray
    standard_error_plain: np.ndarray
    paths: int
    realised: float
    predicted: float
    wall_time_s: float
    #: each path's cost (less its martingale) and its probability weight: a paired comparison of
    #: J at two designs measured with the same seed and paths (common random numbers)
    costs: Optional[np.ndarray] = None
    weights: Optional[np.ndarray] = None

    @property
    def spread(self) -> np.ndarray:
        return self.standard_error * math.sqrt(self.paths)

    @property
    def relative_difference(self) -> float:
        return (self.realised - self.predicted) / abs(self.predicted) if self.predicted else float("nan")

    def to_dict(self) -> dict:
        return {"rho": [float(v) for v in self.rho], "gradient": [float(v) for v in self.gradient],
                "standard_error": [float(v) for v in self.standard_error],
                "standard_error_without_control_variates": [float(v) for v in self.standard_error_plain],
                "paths": int(self.paths), "realised": float(self.realised), "predicted": float(self.predicted),
                "wall_time_s": float(self.wall_time_s)}


def draw_initial_states(problem: Problem, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``count`` states x_i ~ ω and their probability weights w_i ∝ h(x_i), from a stream of
    their own (drawn from the noise's stream, simulate's default_rng(seed), a path's first
    increments would repeat its start)."""
    X0 = problem.sample(np.random.default_rng([INITIAL_STATES_STREAM, seed]), int(count))
    h = problem.weight_density(X0)
    return X0, h / h.sum()


def measure_design_gradient(problem: Problem, rho, value_function, *, paths: int, seed: int, dt: float,
                            horizon, max_seconds) -> DesignGradient:
    """dJ/dρ at ρ from ``paths`` Euler–Maruyama paths of ``value_function``'s feedback (module
    docstring); the same ``seed`` at another ρ gives the same starts and noise (common random
    numbers), so that two measurements' difference is far less noisy than either."""
    t0 = time.perf_counter()
    rho = problem.check_rho(rho)
    X0, w0 = draw_initial_states(problem, int(paths), seed)
    sim = simulate(problem, rho, value_function, samples=int(paths), seed=seed, dt=dt, step_check=False,
                   horizon=horizon, initial_states=(X0, w0), design_gradient=True, max_seconds=max_seconds)
    G = sim.design_gradient
    F, var = sim.design_gradient_features if sim.design_gradient_features is not None else (None, None)
    _, _, cost = sim.trajectories
    if G is None or not np.all(np.isfinite(G)) or not np.all(np.isfinite(cost)):
        nan = np.full(problem.l, np.nan)
        return DesignGradient(rho, nan, nan, nan, nan, int(paths), math.inf, float(w0 @ value_function.value(X0)),
                              time.perf_counter() - t0)
    dI, se, plain = controlled_mean(G, w0, F, var)
    g = problem.objective_gradient(rho, dI)
    controlled = cost - sim.martingale if sim.martingale is not None else np.asarray(cost, float)
    return DesignGradient(rho, g, problem.w_c * se, dI, problem.w_c * plain, int(paths), float(w0 @ controlled),
                          float(w0 @ value_function.value(X0)), time.perf_counter() - t0, controlled, w0)


def paths_for(spread: np.ndarray, target: np.ndarray, least: int, most: int) -> int:
    """The paths that bring every standard error spread/√N down to its ``target``, within [least, most]."""
    spread, target = np.asarray(spread, float), np.asarray(target, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        need = np.where(target > 0, (spread / target) ** 2, np.inf)
    n = float(np.max(need)) if need.size else float(least)
    if not math.isfinite(n):
        return int(most)
    return int(min(max(math.ceil(n), least), most))


def paired_difference(problem: Problem, a: DesignGradient, b: DesignGradient) -> tuple[float, float]:
    """J(b.ρ) − J(a.ρ) and its standard error, from two measurements on the same paths (the same
    seed and count: common random numbers, so the paths' noise largely cancels in the
    difference of their costs)."""
    if a.costs is None or b.costs is None or a.paths != b.paths:
        raise ValueError("a paired comparison needs two measurements on the same paths")
    w = np.asarray(a.weights, float)
    d = problem.w_c * (np.asarray(b.costs) - np.asarray(a.costs))
    N = len(d)
    diff = float(w @ d) + problem.w_p * (problem.evaluate_design_cost(b.rho) - problem.evaluate_design_cost(a.rho))
    se = float(np.std(N * w * d, ddof=1) / math.sqrt(N)) if N > 1 else math.inf
    return diff, se
