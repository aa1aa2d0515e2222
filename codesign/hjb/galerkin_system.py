"""The Galerkin solver's projected equations, compiled: r(c, ρ) = ⟨χ_n, F(V_c)⟩ at the nodes of a
quadrature rule on 𝕏 × Φ, the policy evaluation of an initial linear control, and ∫ωV_c.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..problem import Problem
from .galerkin_basis import value_expression, value_functions

__all__ = ["ProjectedSystem", "build_system"]


@dataclass
class ProjectedSystem:
    """The compiled projected equations of one (problem, basis, quadrature)."""

    exponents: list
    bubble_kind: str
    n_nodes: int
    residual: ca.Function          # (c, ρ) -> r, I  (MX, for the simultaneous NLP)
    policy_evaluation: ca.Function  # (c, ρ, K) -> r_K (linear in c), ∂r_K/∂c
    values: ca.Function            # (c, ρ) -> V at the nodes
    value_fns: dict
    node_all: ca.Function          # per-node F, V and their c- and ρ-gradients, mapped over the nodes
    nodes: np.ndarray              # (n_aug, N)
    weights: np.ndarray            # (N,) projection weights (uniform law)
    omega_weights: np.ndarray      # (N,) weights of ω, for ∫ωV
    Psi: np.ndarray                # χ_n at the nodes, (nb, N)

    def evaluate(self, c, rho):
        """r, ∂r/∂c, ∂r/∂ρ, I, ∂I/∂c, ∂I/∂ρ in float64, from one mapped evaluation."""
        F, V, dFdc, dFdr, dVdr = (np.asarray(v) for v in self.node_all(self.nodes, rho, c))
        Pw = self.Psi * self.weights
        w = self.omega_weights
        return (Pw @ F.ravel(), Pw @ dFdc.T, Pw @ dFdr.T, float(w @ V.ravel()), self.Psi @ w, dVdr @ w)


def build_system(problem: Problem, exps: list, q: int) -> ProjectedSystem:
    """The projected equations of ``problem`` on the basis of exponents ``exps``, with the
    order-``q`` rule on 𝕏 × Φ (uniform weights for ⟨·,·⟩, ω's for ∫ωV)."""
    s = problem.symbolic
    n = problem.n
    xa, x, rho = s.xa, s.x, s.rho
    c = ca.SX.sym("c", len(exps))
    V, chi, kind = value_expression(problem, exps, c)
    dV = ca.gradient(V, x)
    Rinv = ca.DM(np.linalg.inv(problem.control_weight))
    G = s.g_phys @ Rinv @ s.g_phys.T
    gamma = problem.discount
    second = 0
    if s.sigma_phys is not None:
        H = ca.hessian(V, x)[0]
        second = 0.5 * ca.sum1(ca.sum2((s.sigma_phys @ s.sigma_phys.T) * H))
    F = second + ca.dot(s.f_phys, dV) - 0.25 * ca.bilin(G, dV, dV) + s.L - gamma * V
    # policy evaluation of u = −K x (linear in c), for the initial stabilising control
    K = ca.SX.sym("K", problem.m, n)
    u0 = -K @ x
    F0 = (second + ca.dot(s.f_phys + s.g_phys @ u0, dV) + ca.bilin(ca.DM(problem.control_weight), u0, u0)
          + s.L - gamma * V)

    # quadrature on 𝕏 × Φ; ∫ω V uses ω = h·uniform, the projection ⟨·,·⟩ keeps the uniform weights
    Xq, wq = problem.aug_domain.quadrature(q)
    N = len(wq)
    _, wI = problem.omega_quadrature(q)
    chi_f = ca.Function("chi", [xa], [chi])
    Psi = np.asarray(chi_f(Xq.T))  # (nb, N)
    Psi_w = ca.DM(Psi * wq[None, :])
    W = ca.DM(wI[None, :])

    node = ca.Function("node", [xa, rho, c], [F, V])
    node_all = ca.Function("node_all", [xa, rho, c],
                           [F, V, ca.gradient(F, c), ca.gradient(F, rho), ca.gradient(V, rho)]).map(N)
    node0 = ca.Function("node0", [xa, rho, c, K], [F0])
    cm, rm, Km = ca.MX.sym("c", len(exps)), ca.MX.sym("rho", problem.l), ca.MX.sym("K", problem.m, n)
    nodes = ca.DM(Xq.T)
    Fq, Vq = node.map(N)(nodes, rm, cm)
    F0q = node0.map(N)(nodes, rm, cm, Km)
    r = ca.mtimes(Psi_w, Fq.T)
    I = ca.mtimes(W, Vq.T)
    r0 = ca.mtimes(Psi_w, F0q.T)
    residual = ca.Function("galerkin_r", [cm, rm], [r, I])
    policy_eval = ca.Function("galerkin_pe", [cm, rm, Km], [r0, ca.jacobian(r0, cm)])
    values = ca.Function("galerkin_V", [cm, rm], [Vq])
    return ProjectedSystem(exps, kind, N, residual, policy_eval, values, value_functions(problem, V, c),
                           node_all=node_all, nodes=Xq.T, weights=wq, omega_weights=wI, Psi=Psi)
