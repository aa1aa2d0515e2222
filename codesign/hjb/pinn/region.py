"""Where a regulator's HJB residual is sampled: ω's domain, widened to where its closed loop goes.

A regulator's value function is defined on all of ℝⁿ, and ω only weights the integral ∫ωV.
Along a characteristic, V(x₀) is the cost of the optimal trajectory from x₀, so the HJB must
hold wherever the trajectories from ω go: where they leave 𝕏, V̂ on 𝕏 rests on the
network's extrapolation outside it, which no residual constrains. On the load-positioning
plant at α = 10 (base damping 0.28) 30 of the self-check's 64 trajectories leave the box
(the base position by up to 1.54 of its half-width); the network's V̂ was 3.9% above the
cost its feedback realised from those states and 0.9% from the rest, 2.0% over ω.

The training box is ω's box with each state's half-width scaled by the largest excursion
|x_i(t)|/half-width_i of the linearisation's LQR closed loop, x(t) = e^{(A − BK)t}x₀, from
``REACH_SAMPLES`` samples of ω (floored at 1, capped at ``REACH_CAP``): a matrix exponential,
microseconds, so it follows ρ at every policy refresh. Where every trajectory stays inside
(planar, Nevistić–Primbs) the box is ω's and training is unchanged. Exit-time problems
(their trajectories stop at ∂𝕏) and problems on a ball keep ω's domain.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from ...domains import Box
from ...problem import Problem

__all__ = ["training_box", "boundary_points", "REACH_CAP", "REACH_SAMPLES"]

#: Samples of ω whose linear closed loop sets the training box.
REACH_SAMPLES = 256
#: The training box is at most this many times ω's box in each state.
REACH_CAP = 2.0
#: Time steps of the linear closed loop.
REACH_STEPS = 2000
#: Seed of those samples (apart from the training's own stream).
REACH_SEED = 11


def training_box(problem: Problem, rho, P: Optional[np.ndarray]) -> Optional[Box]:
    """The box on which the residual is sampled (the augmented coordinates φ keep Φ), or None
    where it is ω's own domain: not a regulator, not a box, no LQR ``P``, or every trajectory
    of the linear closed loop stays in 𝕏."""
    if P is None or not problem.is_regulator or not isinstance(problem.domain, Box):
        return None
    factor = reach_factors(problem, rho, P)
    if factor is None or np.all(factor <= 1.0):
        return None
    box = problem.aug_domain
    c, h = (np.asarray(a, float) for a in box.center_and_half_widths())
    h[: problem.n] *= factor
    return Box(tuple(c - h), tuple(c + h))


def reach_factors(problem: Problem, rho, P) -> Optional[np.ndarray]:
    """max over samples x₀ ~ ω and t ≥ 0 of |x_i(t) − c_i|/half-width_i of ẋ = (A − BK)x, floored
    at 1 and capped at ``REACH_CAP``, (n,); None where the closed loop is not stable."""
    n = problem.n
    d = problem.linear_quadratic_data(rho, problem.uncertain_midpoint)
    K = np.linalg.solve(np.atleast_2d(problem.control_weight), np.asarray(d.B).T @ np.asarray(P))  # u = −Kx
    Acl = np.asarray(d.A) - np.asarray(d.B) @ K
    lam = np.linalg.eigvals(Acl)
    if not np.all(np.isfinite(lam)) or np.max(lam.real) >= 0:
        return None
    c, h = (np.asarray(a, float)[:n] for a in problem.domain.center_and_half_widths())
    X = problem.sample(np.random.default_rng(REACH_SEED), REACH_SAMPLES)[:, :n] - c
    # to 8 slowest decay times, in REACH_STEPS steps (coarse for a fast mode: the maximum is
    # then a little under-estimated, which only leaves the box a little smaller)
    dt = 8.0 / (-float(np.max(lam.real))) / REACH_STEPS
    dt = min(dt, 0.1 / float(np.max(np.abs(lam))) * 10.0)
    from scipy.linalg import expm

    E = expm(Acl * dt).T
    top = np.abs(X)
    for _ in range(REACH_STEPS):
        X = X @ E
        np.maximum(top, np.abs(X), out=top)
    return np.clip(np.max(top, axis=0) / h, 1.0, REACH_CAP)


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
