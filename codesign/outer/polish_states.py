"""The polish's samples of ω: where its closed-loop trajectories start, how many it needs,
and on how many the network's own ∫ω∂_ρV̂ is taken.

Up to n_aug = :data:`GAUSS_UP_TO` the states are a tensor Gauss rule of ω, whose error on
the smooth integrand is far below the integrator's. Beyond it they are samples of ω (the
self-check's), and the closed loop's d∫ωV/dρ = ∫ω∂_ρV̂ + Σ_i w_i (W(x_i) − ∂_ρV̂(x_i))
carries two Monte Carlo errors: the states' (the spread of W − ∂_ρV̂, the network's own error
in ∂V̂/∂ρ) and the integral's (the spread of ∂_ρV̂ itself). Near the optimum they set how well
the design is known: δρ_k ≈ se_k / c_k with c_k the curvature of J. :func:`states_needed`
sizes the states so that two standard errors are within c_k · ``precision`` · scale_k
(``Polish.precision``), the paths rule of the stochastic polish
(:func:`~codesign.design_gradient.paths_for`) applied to states, and
:func:`network_integral_gradient` the integral's samples to half of that.

Measured on mixed_quartic at d = 20 (the design notes, "The polish on samples of ω"): 64
states and 4096 integral samples left the polished design 0.45% below the optimum, the
sized samples 0.08% above it."""

from __future__ import annotations

import dataclasses

import numpy as np

from ..design_gradient import paths_for
from ..problem import Problem
from ..selfcheck import SelfCheck, initial_states

__all__ = ["GAUSS_UP_TO", "CURVATURE_NODES", "INTEGRAL_NODES", "polish_states", "states_are_sampled",
           "standard_error", "states_needed", "curvature_points", "network_integral_gradient",
           "values_and_rho_derivatives", "network_design_derivatives"]

#: The polish starts its trajectories at the Gauss rule of ω up to this many augmented states.
GAUSS_UP_TO = 4
#: Nodes of the rule on which the network's ∫ω∂_ρV̂ and its ρ-Hessian are taken (the full
#: ω rule, 2·10⁵ nodes in 4-d, made the Hessian cost as much as the simulation).
CURVATURE_NODES = 4096
#: The most samples of ω on which ∫ω∂_ρV̂ is taken beyond the Gauss rule, their seed and the
#: chunk evaluated at once.
INTEGRAL_NODES = 2 ** 18
INTEGRAL_SEED = 21
INTEGRAL_CHUNK = 4096


def states_are_sampled(problem: Problem) -> bool:
    """Whether the polish's states are samples of ω (beyond :data:`GAUSS_UP_TO` states)."""
    return problem.n_aug > GAUSS_UP_TO


def polish_states(problem: Problem, check: SelfCheck, count: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Where the trajectories start: up to n_aug = 4 the tensor Gauss rule of ω of order
    max(3, samples^(1/n_aug)) (8² = 64 nodes in 2-d, 4³ in 3-d, 3⁴ = 81 in 4-d: the
    integrand is smooth, and 64 samples of ω would leave a Monte Carlo error of about 8% of
    the network's own error in ∂V̂/∂ρ), beyond it ``count`` (default: the self-check's
    ``samples``) of the self-check's samples of ω."""
    na = problem.n_aug
    if not states_are_sampled(problem):
        return problem.omega_quadrature(max(3, int(round(int(check.samples) ** (1.0 / na)))))
    return initial_states(problem, check if count is None else dataclasses.replace(check, samples=int(count)))


def standard_error(correction: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The standard error (l,) of Σ_i w_i c_i over samples x_i, from the per-state
    corrections c (N, l) and the probability weights w (N,)."""
    c, w = np.asarray(correction, float), np.asarray(weights, float)
    N = len(w)
    if N < 2:
        return np.full(c.shape[1], np.inf)
    mean = w @ c
    return np.sqrt((w[:, None] ** 2 * (c - mean) ** 2).sum(0) * N / (N - 1))


def states_needed(gradient, se, curvature, scale, precision: float, count: int, most: int) -> int:
    """The states a measurement needs: ``count`` while every component of the gradient is
    clearly nonzero (beyond two standard errors: the step is then set by the gradient, not
    its noise); else enough that two standard errors lie within |c_k| · precision · scale_k,
    within [count, most]."""
    g, se = np.asarray(gradient, float), np.asarray(se, float)
    if np.all(np.abs(g) > 2 * se):
        return int(count)
    target = 0.5 * np.abs(np.asarray(curvature, float)) * precision * np.asarray(scale, float)
    return paths_for(se * np.sqrt(count), target, int(count), int(most))


def curvature_points(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and weights of ω for the network's ∫ω∂_ρV̂ and its ρ-Hessian."""
    na = problem.n_aug
    if na <= GAUSS_UP_TO:
        return problem.omega_quadrature(max(3, int(CURVATURE_NODES ** (1.0 / na))))
    X = problem.sample(np.random.default_rng(0), CURVATURE_NODES)
    h = problem.weight_density(X)
    return X, h / h.sum()


def network_integral_gradient(problem: Problem, vf, r, curvature, scale, precision: float) -> np.ndarray:
    """∫ω∂_ρV̂ (l,) at the design r on samples of ω, as many as bring its standard error within
    a quarter of |c_k| · ``precision`` · scale_k / w_c (half what the states are held to; at
    least :data:`CURVATURE_NODES`, at most :data:`INTEGRAL_NODES`), in chunks. Its Monte Carlo
    error is the spread of ∂_ρV̂ itself, not of the network's error in it: at mixed_quartic
    d = 20, 4096 samples left 1% of d∫ωV/dρ. Without a curvature (NaN: the nested strategy's
    gradient, which takes no Hessian) the sample is not sized."""
    import torch

    rng = np.random.default_rng(INTEGRAL_SEED)
    target = 0.25 * np.abs(np.asarray(curvature, float)) * precision * np.asarray(scale, float) / max(problem.w_c, 1e-300)
    hs, dVs, count, need = [], [], 0, CURVATURE_NODES
    while count < need:
        X = problem.sample(rng, min(INTEGRAL_CHUNK, need - count))
        hs.append(problem.weight_density(X))
        dVs.append(values_and_rho_derivatives(vf, r, torch.as_tensor(X))[1])
        count += len(X)
        if count >= need and np.all(np.isfinite(target)):  # the spread so far sizes the sample
            h = np.concatenate(hs)
            se = standard_error(np.concatenate(dVs), h / h.sum())
            need = paths_for(se * np.sqrt(count), target, count, INTEGRAL_NODES)
    h = np.concatenate(hs)
    return (h / h.sum()) @ np.concatenate(dVs)


def values_and_rho_derivatives(vf, r, X):
    """V̂(ρ, x_i) (N,) and ∂_ρV̂(ρ, x_i) (N, l) at every state, by one forward-mode pass per
    component of ρ."""
    import torch

    def value(rr):
        return vf.torch_value(rr, X)

    columns = [torch.func.jvp(value, (r,), (e,)) for e in torch.eye(len(r), dtype=r.dtype)]
    V = columns[0][0].detach().numpy()
    return V, np.stack([c[1].detach().numpy() for c in columns], axis=1)


def network_design_derivatives(problem: Problem, solution) -> tuple[np.ndarray, np.ndarray]:
    """The gradient (l,) and Hessian (l, l) in ρ of J = w_p J_p + w_c ∫ωV̂ of a parametric value
    function at its design: what the network itself says of the design."""
    import torch

    tp = problem.torch(dtype=torch.float64)
    Xq, wq = (torch.as_tensor(a) for a in curvature_points(problem))
    vf = solution.value_function

    def J(r):
        return problem.w_p * tp.design_cost(r) + problem.w_c * (wq * vf.torch_value(r, Xq)).sum()

    r = torch.tensor(np.asarray(solution.rho, float), dtype=torch.float64)
    with torch.enable_grad():
        g = torch.func.grad(J)(r).detach().numpy()
    H = torch.autograd.functional.hessian(J, r).detach().numpy()
    return g, 0.5 * (H + H.T)
