"""Where a regulator's HJB residual is sampled: ω's domain, widened to where its closed loop goes.

A regulator's value function is defined on all of ℝⁿ, and ω only weights the integral ∫ωV.
Along a characteristic, V(x₀) is the cost of the optimal trajectory from x₀, so the HJB must
hold wherever the trajectories from ω go: where they leave 𝕏, V̂ on 𝕏 rests on the
network's extrapolation outside it, which no residual constrains (on a lightly damped plant,
half of the self-check's trajectories can leave the box, and V̂ is then several percent off
from those states: the design notes, "The PINN's defaults").

The training box is ω's box with each state's half-width scaled by the ``REACH_QUANTILE``
(95%) quantile over x₀ of the largest excursion max_t |x_i(t)|/half-width_i of the
linearisation's LQR closed loop, x(t) = e^{(A − BK)t}x₀, from ``REACH_SAMPLES`` samples of ω
(floored at 1, capped at ``REACH_CAP``): a matrix exponential stepped in NumPy, 40–70 ms on
the plant, so it follows ρ at every policy refresh. The quantile, not the maximum: a few states at ω's corners whose
loop leaves a little (planar's x1 by 7%, mixed_quartic's by up to 25%) add little to ∫ωV,
and widening the box for them thins the residual on ω (mixed_quartic at d = 8: V̂'s error
1.3% → 2.5%). Where 95% of the trajectories stay inside (planar, Nevistić–Primbs,
mixed_quartic) the box is ω's and training is unchanged; the plant's base leaves it by up
to 1.8× in velocity. Exit-time problems (their trajectories stop at ∂𝕏) and problems on a
ball keep ω's domain.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from ...domains import Box
from ...problem import Problem
from ..lqr.riccati import lqr_gain

__all__ = ["training_box", "region_applies", "boundary_points", "REACH_CAP", "REACH_QUANTILE", "REACH_SAMPLES"]

#: Samples of ω whose linear closed loop sets the training box.
REACH_SAMPLES = 256
#: The quantile over the samples of the excursion that sizes the box.
REACH_QUANTILE = 0.95
#: The training box is at most this many times ω's box in each state.
REACH_CAP = 2.0
#: Time steps of the linear closed loop, at least (more where a fast mode needs them).
REACH_STEPS = 2000
#: Seed of those samples (apart from the training's own stream).
REACH_SEED = 11


def region_applies(problem: Problem) -> bool:
    """Whether the residual may be sampled beyond ω's domain: a regulator on a box."""
    return problem.is_regulator and isinstance(problem.domain, Box)


def training_box(problem: Problem, rho, P: Optional[np.ndarray]) -> Optional[Box]:
    """The box on which the residual is sampled (the augmented coordinates φ keep Φ), or None
    where it is ω's own domain: not a regulator, not a box, no LQR ``P``, or every trajectory
    of the linear closed loop stays in 𝕏."""
    if P is None or not region_applies(problem):
        return None
    factor = reach_factors(problem, rho, P)
    if factor is None or np.all(factor <= 1.0):
        return None
    box = problem.aug_domain
    c, h = (np.asarray(a, float) for a in box.center_and_half_widths())
    h[: problem.n] *= factor
    return Box(tuple(c - h), tuple(c + h))


def reach_factors(problem: Problem, rho, P) -> Optional[np.ndarray]:
    """The ``REACH_QUANTILE`` quantile over samples x₀ ~ ω of max_{t ≥ 0} |x_i(t) − c_i|/half-width_i
    of ẋ = (A − BK)x, floored at 1 and capped at ``REACH_CAP``, (n,); None where the closed loop
    is not stable."""
    n = problem.n
    d = problem.linear_quadratic_data(rho, problem.uncertain_midpoint)
    Acl = np.asarray(d.A) - np.asarray(d.B) @ lqr_gain(problem, d.B, P)
    lam = np.linalg.eigvals(Acl)
    if not np.all(np.isfinite(lam)) or np.max(lam.real) >= 0:
        return None
    c, h = (np.asarray(a, float)[:n] for a in problem.domain.center_and_half_widths())
    X = problem.sample(np.random.default_rng(REACH_SEED), REACH_SAMPLES)[:, :n] - c
    # to 4 slowest decay times (amplitudes e^{-4} of the start: no later peak), in steps of at
    # most 0.2/|λ|max (a fifth of a radian of the fastest mode: each trajectory's peak within
    # 1%) and at least REACH_STEPS of them
    T = 4.0 / (-float(np.max(lam.real)))
    dt = min(T / REACH_STEPS, 0.2 / float(np.max(np.abs(lam))))
    steps = int(min(np.ceil(T / dt), 50 * REACH_STEPS))
    from scipy.linalg import expm

    E = expm(Acl * dt).T
    top = np.abs(X)
    for _ in range(steps):
        X = X @ E
        np.maximum(top, np.abs(X), out=top)
    return np.clip(np.quantile(top / h, REACH_QUANTILE, axis=0), 1.0, REACH_CAP)


def boundary_points(problem: Problem, rng: np.random.Generator, count: int) -> np.ndarray:
    """Where the boundary condition is imposed, (count, n_aug): the origin for a regulator
    (V(0) = 0, with φ drawn from Φ), else uniform on ∂𝕏 (with φ from Φ)."""
    if problem.is_regulator:
        X = np.zeros((count, problem.n_aug))
        if problem.p:
            X[:, problem.n:] = problem.sample(rng, count)[:, problem.n:]
        return X
    Xb = problem.domain.sample_boundary(rng, count)
    if problem.p:
        Xb = np.hstack([Xb, problem.sample(rng, count)[:, problem.n:]])
    return Xb
