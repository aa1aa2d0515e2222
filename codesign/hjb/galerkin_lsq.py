"""Least squares on the HJB residual: the Galerkin solver's way out of a spurious root.

The projected (Bubnov–Galerkin) equations ⟨χ_j, F(V_c)⟩ = 0 are quadratic in the coefficients
and can have roots that solve nothing. Their successive approximation is Newton's method,
which is policy iteration, and policy iteration only improves monotonically when the
projected generalised HJB keeps the comparison principle. On an exit-time problem whose drift
contracts (div f < 0) the projection of γ − (f + gu)·∇ − ½ tr(σσᵀ∂²) is not coercive, and the
iteration can land on such a root: measured 2026-12-18 on ``problems/noisy_quartic.py`` at
d = 6, whose exact V lies in the degree-4 basis, Newton converged to a root 6.1 away from the
exact coefficients with an HJB residual of 35% of the equation's terms, and on
``problems/noisy_oscillator.py`` at ρ = 1 (degree 8) to one of 36%.

:class:`LeastSquaresSystem` minimises instead Φ(c) = ½ Σ_k w_k F(x_k; V_c)² over a scrambled
Sobol' set of the uniform law on 𝕏 × Φ (Levenberg–Marquardt on the Gauss–Newton model, the
gradient and Hessian of Φ exact from CasADi). Its minimum is zero wherever the exact V is in
the span, so no spurious zero exists. Elsewhere it is the least-squares approximation, which
the solver uses only where it leaves at most 1% of the HJB: on the oscillator at ρ = 1 it left
6.4%, and its ∫ωV was 16% off what its feedback realises. Its stationarity conditions ∇_cΦ = 0
play the role of the projected equations for the design gradient (the adjoint of
:meth:`~codesign.hjb.galerkin.GalerkinSolver._finish`): ``evaluate`` returns them, with the
∫ωV parts left to the exact or quadrature system.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..problem import Problem
from .galerkin_system import hjb_expression, sobol_rule

__all__ = ["LeastSquaresSystem", "lsq_points"]

#: Levenberg–Marquardt's iteration limit and the relative decrease of Φ below which it stops.
MAX_ITER = 200
FTOL = 1e-14


def lsq_points(basis_size: int) -> int:
    """Sobol' points of the fit: 64 per coefficient (an overdetermined fit), at least 4096."""
    return max(4096, 64 * basis_size)


class LeastSquaresSystem:
    """Φ(c, ρ) = ½ Σ w_k F_k(c, ρ)², its c-gradient g, c-Hessian H and ∂g/∂ρ, compiled once."""

    def __init__(self, problem: Problem, exps: list, points: int, seed: int = 11):
        s = problem.symbolic
        c, _, _, _, F, _, _ = hjb_expression(problem, exps)
        X, w, _ = sobol_rule(problem, points, seed=seed)
        self.n_points = len(w)
        node = ca.Function("lsq_node", [s.xa, s.rho, c], [F, ca.gradient(F, c)])
        cm, rm = ca.MX.sym("c", len(exps)), ca.MX.sym("rho", problem.l)
        Fq, dFq = node.map(len(w))(ca.DM(X.T), rm, cm)  # (1, N), (nb, N)
        wd = ca.DM(w[None, :])
        phi = 0.5 * ca.mtimes(wd, (Fq ** 2).T)
        grad = ca.mtimes(dFq, (wd * Fq).T)                      # Σ w F ∂F/∂c
        self._gn = ca.Function("lsq_gn", [cm, rm], [phi, grad, ca.mtimes(dFq * ca.repmat(wd, len(exps), 1), dFq.T)])
        self._second = ca.Function("lsq_h", [cm, rm], [ca.jacobian(grad, cm), ca.jacobian(grad, rm)])

    def cost(self, c, rho):
        phi, g, JWJ = (np.asarray(v) for v in self._gn(c, rho))
        return float(phi.ravel()[0]), g.ravel(), JWJ

    def refine(self, c, rho, max_iter: int = MAX_ITER):
        """Levenberg–Marquardt from ``c``; returns (c, Φ, iterations)."""
        c = np.asarray(c, float).copy()
        phi, g, JWJ = self.cost(c, rho)
        mu = 1e-3
        for it in range(1, max_iter + 1):
            try:
                step = np.linalg.solve(JWJ + mu * np.diag(np.diag(JWJ) + 1e-300), g)
            except np.linalg.LinAlgError:
                mu *= 10
                continue
            trial = c - step
            phi_t, g_t, JWJ_t = self.cost(trial, rho)
            if np.isfinite(phi_t) and phi_t < phi:
                done = phi - phi_t <= FTOL * max(phi, 1e-300)
                c, phi, g, JWJ = trial, phi_t, g_t, JWJ_t
                mu = max(mu / 3, 1e-12)
                if done or phi <= 1e-30:
                    return c, phi, it
            else:
                mu *= 4
                if mu > 1e12:
                    return c, phi, it
        return c, phi, max_iter

    def stationarity(self, c, rho):
        """(∇_cΦ, its c-Jacobian, its ρ-Jacobian) at (c, ρ): the equations c solves."""
        g = self.cost(c, rho)[1]
        H, Hr = (np.asarray(v) for v in self._second(c, rho))
        return g, H, Hr
