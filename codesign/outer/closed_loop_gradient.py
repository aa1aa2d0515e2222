"""The closed loop's design gradient at one design: d∫ωV/dρ integrated beside the cost along
the trajectories of V̂'s feedback from states of ω, with the network's own gradient and
Hessian in ρ, for the polish (:mod:`.polish`) and the nested strategy's inner solves (the
formulas: :mod:`.polish`'s docstring)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..integrators import Flow, deterministic_regulator
from ..problem import Problem
from ..selfcheck import CHECK_SETTLED, CHECK_TAIL
from .polish_states import (curvature_points, network_integral_gradient, standard_error, states_are_sampled,
                            values_and_rho_derivatives)

__all__ = ["ClosedLoopGradient", "scale_floor"]


def scale_floor(problem: Problem) -> np.ndarray:
    """1% of the half-width of each parameter's bounds (1e-3 where unbounded): the floor of the
    scale the steps are relative to."""
    half = 0.5 * (problem.rho_upper - problem.rho_lower)
    return np.where(np.isfinite(half), 0.01 * half, 1e-3)


@dataclass(frozen=True)
class ClosedLoopGradient:
    """d∫ωV/dρ from the closed loop, and what the loop realised on the way.

    ``realised`` = Σ w_i cost_i and ``predicted`` = Σ w_i V̂(x_i) on the same nodes of ω: the
    self-check's comparison (:mod:`codesign.selfcheck`) at no extra cost, since the costs are
    integrated beside the gradient."""

    gradient: np.ndarray
    realised: float
    predicted: float

    @property
    def relative_difference(self) -> float:
        """(realised − predicted)/|predicted|; NaN where the loop diverged."""
        return (self.realised - self.predicted) / abs(self.predicted) if self.predicted else float("nan")

    def to_dict(self) -> dict:
        return {"realised": float(self.realised), "predicted": float(self.predicted),
                "relative_difference": float(self.relative_difference)}


def _gradients(problem, vf, rho, X0, w0, horizon, polish, budget, hessian: bool = True):
    """dJ/dρ from the closed loop (control variate on V̂'s own ∂_ρV̂), the network's dJ/dρ, its
    Hessian in ρ, (realised, predicted): Σ w_i cost_i of the loop and Σ w_i V̂(x_i), and the
    standard error (l,) of the gradient where the states are samples of ω (zeros for a rule), at ρ."""
    import torch

    l = problem.l
    loop = _loop_with_design_gradient(problem, rho, vf)
    traj = deterministic_regulator(problem, rho, loop, X0, horizon, polish.rtol, vf.value, CHECK_TAIL, budget=budget,
                                   method="BDF", settle_tol=CHECK_SETTLED, channels=1 + l)
    cost, diverged, info = traj.cost, traj.diverged, traj.info
    tp = problem.torch(dtype=torch.float64)
    r = torch.tensor(np.asarray(rho, float), dtype=torch.float64)
    V_i, dV_i = values_and_rho_derivatives(vf, r, torch.as_tensor(X0))  # V̂(x_i) (N,), ∂_ρV̂(x_i) (N, l)
    predicted = float(np.asarray(w0) @ V_i)
    if np.any(diverged):
        nan = np.full(l, np.nan)
        return nan, nan, np.full((l, l), np.nan), (float("inf"), predicted, nan), nan
    W = info["channels"]  # (N, l): W(x_i)
    Xq, wq = (torch.as_tensor(a) for a in curvature_points(problem))
    r.requires_grad_(True)
    with torch.enable_grad():
        I_net = (wq * vf.torch_value(r, Xq)).sum()
        J_net = problem.w_p * tp.design_cost(r) + problem.w_c * I_net
        (dI_rule,) = torch.autograd.grad(I_net, [r], retain_graph=True)
        (g_net,) = torch.autograd.grad(J_net, [r], create_graph=hessian)
        H = torch.stack([torch.autograd.grad(g_net[i], [r], retain_graph=True)[0] for i in range(l)]) \
            if hessian else torch.full((l, l), float("nan"))
    H = 0.5 * (H + H.T).detach().numpy()
    r = r.detach()
    if states_are_sampled(problem):  # ∫ω∂_ρV̂ on as many samples as the precision asks
        scale = np.maximum(np.abs(rho), scale_floor(problem))
        dI_net = network_integral_gradient(problem, vf, r, np.diag(H), scale, polish.precision)
        se = problem.w_c * standard_error(W - dV_i, w0)
    else:
        dI_net, se = dI_rule.numpy(), np.zeros(l)
    dI = dI_net + np.asarray(w0) @ (W - dV_i)
    g_net = problem.objective_gradient(rho, dI_net)
    realised = float(np.asarray(w0) @ np.asarray(cost, float))
    magnitude = problem.w_c * (np.asarray(w0) @ np.abs(W))  # the per-state ∂_ρV's size: the bias's scale
    return problem.objective_gradient(rho, dI), g_net, H, (realised, predicted, magnitude), se


def _loop_with_design_gradient(problem, rho, vf):
    """The closed loop of V̂'s feedback with, beside the running cost, ∂_ρ[L̂ + ∂ₓV̂ᵀ(f + g u)] at
    u held fixed (the integrand of W): ∂ₓV̂ in one batched torch call, the rest from the
    problem's compiled CasADi functions."""
    import torch

    r = torch.as_tensor(np.asarray(rho, float), dtype=torch.float64)
    n, p = problem.n, problem.p

    def dynamics(X, t, rows):
        dV = vf.torch_gradient(r, torch.as_tensor(np.asarray(X, float)))[:, :n].numpy()
        U = problem.feedback(X, rho, np.hstack([dV, np.zeros((len(X), p))]) if p else dV)
        dx = problem.f(X, rho) + np.einsum("nim,nm->ni", problem.g(X, rho), U)
        cost = problem.L(X, rho) + problem.control_cost(U, rho)
        return Flow(dx, np.hstack([cost[:, None], problem.hamiltonian_drho(X, rho, dV, U)]), dV, U)

    return dynamics


