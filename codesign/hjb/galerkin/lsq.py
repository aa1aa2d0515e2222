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
:meth:`~codesign.hjb.galerkin.solver.GalerkinSolver._finish`): ``evaluate`` returns them, with the
∫ωV parts left to the exact or quadrature system.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ...heartbeat import stage
from ...problem import Problem
from ..base import hjb_residual_norms
from .basis import GalerkinValue
from .system import hjb_expression, sobol_rule

__all__ = ["LeastSquaresSystem", "lsq_points", "checked_root", "RELATIVE_RESIDUAL", "LSQ_RELATIVE_RESIDUAL",
           "spurious_root_message"]

#: The largest HJB residual of a converged solution, relative to the sum of the equation's terms'
#: magnitudes on samples of ω (:func:`~codesign.hjb.base.relative_hjb_residual`). Measured
#: 2026-12-18: exact solutions 1e-16; planar degree 6 and 10 0.0038 and 0.0002, planar_saturated
#: 12 0.001, load positioning 4 0.0002, noisy_oscillator 6 and 8 at ρ = 0.7 0.089 and 0.084
#: (its self-check +0.8%); spurious roots 0.35 (noisy_oscillator 8 at ρ = 1, noisy_quartic d = 6).
RELATIVE_RESIDUAL = 0.2
#: The largest relative residual of a least-squares solution that is used: least squares weighs
#: the residual uniformly on 𝕏, not as the closed loop's paths do, so an inexact fit can be far
#: off in ∫ωV. Measured 2026-12-18 on noisy_oscillator degree 8 at ρ = 1: a fit leaving 6.4%
#: predicted J = 2.729 where its feedback realises 2.34 ± 0.06 (−14%); exact fits leave 1e-16.
LSQ_RELATIVE_RESIDUAL = 0.01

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


def checked_root(problem: Problem, sysm, rho, c, Xr, least_squares, admissible):
    """The root ``c`` of the projected equations, or, where its HJB residual on ``Xr`` is more than
    :data:`RELATIVE_RESIDUAL` of the equation's terms (a spurious root), the least-squares
    coefficients from ``least_squares()`` where they leave at most :data:`LSQ_RELATIVE_RESIDUAL`
    and ``admissible(c)`` finds nothing wrong (it returns a reason or None). Returns (c, its value
    function, the RMS and the relative HJB residual on ``Xr``, the least-squares record or None,
    the stationarity equations the returned c solves or None: the projected ones)."""
    V = GalerkinValue(problem, rho, c, sysm.exponents, sysm.bubble_kind, sysm.value_fns)
    rms, rel = hjb_residual_norms(problem, rho, V, Xr)
    if not rel > RELATIVE_RESIDUAL:  # (NaN is left to the finiteness check)
        return c, V, rms, rel, None, None
    stage(f"galerkin at ρ = {np.round(rho, 6).tolist()}: the projected root leaves {rel:.0%} of the HJB; "
          "least squares on the residual")
    lsq = least_squares()
    c2, phi, it = lsq.refine(c, rho)
    V2 = GalerkinValue(problem, rho, c2, sysm.exponents, sysm.bubble_kind, sysm.value_fns)
    rms2, rel2 = hjb_residual_norms(problem, rho, V2, Xr)
    record = {"root_relative_residual": rel, "relative_residual": rel2, "iterations": it,
              "points": lsq.n_points, "objective": phi}
    if not rel2 <= LSQ_RELATIVE_RESIDUAL:
        return c, V, rms, rel, dict(record, used=False), None
    reason = admissible(c2)
    if reason is not None:
        return c, V, rms, rel, dict(record, used=False, reason=reason), None
    return c2, V2, rms2, rel2, dict(record, used=True), lsq.stationarity(c2, rho)


def spurious_root_message(projected: float, rel: float, rms: float, lsq) -> str:
    """Why a solve whose projected equations are solved is still not converged."""
    how = (f"; least squares on the residual left {lsq['relative_residual']:.1%}, more than the "
           f"{LSQ_RELATIVE_RESIDUAL:.0%} it must reach to be used" if lsq is not None and not lsq["used"] else "")
    return (f"the projected equations are solved (projected residual {projected:.3g}), but the HJB residual on "
            f"samples of ω is {rel:.1%} of the equation's terms (RMS {rms:.3g}), more than {RELATIVE_RESIDUAL:.0%}: "
            f"a spurious root or a basis too coarse{how}; raise the degree or use the pinn solver")
