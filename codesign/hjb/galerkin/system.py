"""The Galerkin solver's projected equations at the nodes of a rule on 𝕏 × Φ, compiled:
r(c, ρ) = ⟨χ_n, F(V_c)⟩, the policy evaluation of an initial linear control, and ∫ωV_c.

The rule is the tensor Gauss cubature (exact for polynomial integrands up to its order) or,
where that is too large, a scrambled Sobol' set (:func:`sobol_rule`). The exact alternative
for polynomial problems is :mod:`~codesign.hjb.galerkin.exact`; both expose the same methods.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ...problem import Problem
from .basis import value_expression, value_functions

__all__ = ["ProjectedSystem", "build_system", "hjb_expression", "sobol_rule", "LastPoint", "half_net_estimate"]


class LastPoint:
    """``evaluate(c, ρ)`` through ``_evaluate``, keeping the last point's result: IPOPT asks for
    the residual and its Jacobian at the same point (the systems whose residual is a Callback)."""

    _last = None

    def evaluate(self, c, rho):
        """r, ∂r/∂c, ∂r/∂ρ, I, ∂I/∂c, ∂I/∂ρ in float64."""
        key = np.concatenate([np.asarray(c, float).ravel(), np.asarray(rho, float).ravel()]).tobytes()
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        out = self._evaluate(np.asarray(c, float), rho)
        self._last = (key, out)
        return out


def half_net_estimate(Psi, weights, omega_weights, F, V, J) -> dict:
    """For a Sobol' rule: the change of ∫ωV from swapping the rule for either half of it (each
    half a Sobol' net), to first order in the coefficients:
    ΔI = ½ (I₁ − I₂) − ∂I/∂c · ½ J⁻¹ (r₁ − r₂), with r_k, I_k the projected residual and ∫ωV on
    half k at the solution (Psi: χ at the nodes (nb, N); F, V: at the nodes) and J = ∂r/∂c on
    the whole rule."""
    N = len(weights)
    halves = (slice(0, N // 2), slice(N // 2, None))
    r = [Psi[:, h] @ (weights[h] / weights[h].sum() * F[h]) for h in halves]
    I = [float(omega_weights[h] @ V[h] / omega_weights[h].sum()) for h in halves]
    dc = np.linalg.solve(J, 0.5 * (r[0] - r[1]))
    dI = 0.5 * (I[0] - I[1]) - (Psi @ omega_weights) @ dc
    return {"integral_error_estimate": float(abs(dI)), "integral_halves": I}


@dataclass
class ProjectedSystem:
    """The compiled projected equations of one (problem, basis, quadrature)."""

    exponents: list
    bubble_kind: str
    n_nodes: int
    residual: ca.Function          # (c, ρ) -> r, I  (MX, for the simultaneous NLP)
    policy_function: ca.Function   # (c, ρ, K) -> r_K (linear in c), ∂r_K/∂c
    values: ca.Function            # (c, ρ) -> V at the nodes
    value_fns: dict
    node_all: ca.Function          # per-node F, V and their c- and ρ-gradients, mapped over the nodes
    nodes: np.ndarray              # (n_aug, N)
    weights: np.ndarray            # (N,) projection weights (uniform law)
    omega_weights: np.ndarray      # (N,) weights of ω, for ∫ωV
    Psi: np.ndarray                # χ_n at the nodes, (nb, N)
    info: dict                     # how it integrates, for solution.info
    integration: str = "tensor"

    def evaluate(self, c, rho):
        """r, ∂r/∂c, ∂r/∂ρ, I, ∂I/∂c, ∂I/∂ρ in float64, from one mapped evaluation."""
        F, V, dFdc, dFdr, dVdr = (np.asarray(v) for v in self.node_all(self.nodes, rho, c))
        Pw = self.Psi * self.weights
        w = self.omega_weights
        return (Pw @ F.ravel(), Pw @ dFdc.T, Pw @ dFdr.T, float(w @ V.ravel()), self.Psi @ w, dVdr @ w)

    def check_values(self, c, rho) -> np.ndarray:
        """V at the nodes."""
        return np.asarray(self.values(c, rho)).ravel()

    def error_estimate(self, c, rho) -> dict:
        """:func:`half_net_estimate` at the solution c."""
        F, V, dFdc = (np.asarray(v) for v in self.node_all(self.nodes, rho, c)[:3])
        J = (self.Psi * self.weights) @ dFdc.T
        return half_net_estimate(self.Psi, self.weights, self.omega_weights, F.ravel(), V.ravel(), J)

    def policy_evaluation(self, rho, K):
        """The projected generalised HJB of u = −Kx, linear in c: (r at c = 0, ∂r/∂c)."""
        r0, J0 = self.policy_function(np.zeros(len(self.exponents)), rho, K)
        return np.asarray(r0).ravel(), np.asarray(J0)


def sobol_rule(problem: Problem, count: int, seed: int = 0):
    """``count`` scrambled Sobol' points of the uniform law on 𝕏 × Φ (a ball's by rejection
    from its bounding box) with equal weights, and ω's weights at them."""
    from scipy.stats import qmc

    dom = problem.aug_domain
    lo, hi = (np.asarray(v, float) for v in dom.bounding_box())
    eng = qmc.Sobol(dom.dim, scramble=True, seed=seed)
    pts = np.empty((0, dom.dim))
    while len(pts) < count:
        X = lo + (hi - lo) * eng.random(max(count, 1024))
        pts = np.concatenate([pts, X[dom.contains(X)]])
    X = pts[:count]
    h = problem.weight_density(X)
    return X, np.full(count, 1.0 / count), h / h.sum()


def hjb_expression(problem: Problem, exps: list):
    """The HJB residual F of V_c = M + Σ c_j χ_j at one point, as SX in (xa, ρ, c).

    Returns (c, V, χ, bubble kind, F, dV, ½ tr(σσᵀ∂²V) or 0)."""
    s = problem.symbolic
    x = s.x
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
    if problem.is_bounded:  # the actuator's min_u W(u) + uᵀgᵀ∂V (codesign.problem.actuator)
        F = second + ca.dot(s.f_phys, dV) + s.control_hamiltonian(s.g_phys.T @ dV) + s.L - gamma * V
    else:
        F = second + ca.dot(s.f_phys, dV) - 0.25 * ca.bilin(G, dV, dV) + s.L - gamma * V
    return c, V, chi, kind, F, dV, second


def build_system(problem: Problem, exps: list, rule, info: dict) -> ProjectedSystem:
    """The projected equations of ``problem`` on the basis of exponents ``exps`` with
    ``rule`` = (nodes (N, n_aug), weights of the uniform law for ⟨·,·⟩, weights of ω for ∫ωV)."""
    s = problem.symbolic
    n = problem.n
    xa, x, rho = s.xa, s.x, s.rho
    gamma = problem.discount
    c, V, chi, kind, F, dV, second = hjb_expression(problem, exps)
    # policy evaluation of u = −K x (linear in c), for the initial stabilising control
    K = ca.SX.sym("K", problem.m, n)
    u0 = -K @ x
    if problem.is_bounded:  # within the bounds
        from ...problem.actuator import CASADI

        u0 = problem.actuator.saturate(u0, s.u_max, CASADI)
    F0 = second + ca.dot(s.f_phys + s.g_phys @ u0, dV) + s.control_cost(u0) + s.L - gamma * V

    # quadrature on 𝕏 × Φ; ∫ω V uses ω = h·uniform, the projection ⟨·,·⟩ keeps the uniform weights
    Xq, wq, wI = rule
    N = len(wq)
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
                           node_all=node_all, nodes=Xq.T, weights=wq, omega_weights=wI, Psi=Psi,
                           info=dict(info), integration=info["integration"])
