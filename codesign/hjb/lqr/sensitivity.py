"""The LQR of the linearisation as a function of ρ: P(ρ), ∂P/∂ρ and the Cholesky factor's derivative.

The PINN's Riccati head (:class:`~codesign.hjb.pinn.network.ValueNetwork`) fixes the Hessian of
V̂ at 0 to P(ρ) and needs it, with its ρ-derivative, once per batch as ρ moves; a
Newton–Kleinman step from the previous P is then cheaper than the Schur method.
"""

from __future__ import annotations

from typing import Optional

import numpy as np
import scipy.linalg as sla

from ...problem import Problem
from .riccati import discounted_care

__all__ = ["riccati_sensitivity", "cholesky_sensitivity"]


def riccati_sensitivity(problem: Problem, rho, phi=None, guess: Optional[np.ndarray] = None
                        ) -> tuple[np.ndarray, np.ndarray]:
    """P of the LQR of the linearisation at ρ and its derivatives ∂P/∂ρ_k, shape (l, n, n).

    Differentiating (A − γ/2)ᵀP + P(A − γ/2) − PBR⁻¹BᵀP + Q = 0 in ρ_k gives the Lyapunov
    equation A_clᵀ dP + dP A_cl + N_k = 0 with A_cl = A − γ/2 − BR⁻¹BᵀP and
    N_k = dA_kᵀP + P dA_k − P(dB_k R⁻¹Bᵀ + BR⁻¹dB_kᵀ)P + dQ_k. With ``guess`` (P at a nearby
    design) P comes from Newton–Kleinman steps, each one Lyapunov solve, until it changes by
    less than 1e-12 relative (else from the Schur method). Raises as :func:`discounted_care`
    does, and ``LinAlgError`` where P is not stabilising.
    """
    phi = problem.uncertain_midpoint if phi is None else list(phi)
    d = problem.linear_quadratic_data(rho, phi)
    R = np.asarray(problem.control_weight, float)
    n = problem.n
    R_inv_Bt = np.linalg.solve(R, d.B.T)
    Ag = d.A - 0.5 * problem.discount * np.eye(n)
    Q = d.Q + 1e-12 * np.eye(n)
    P = None if guess is None else _newton_kleinman(Ag, d.B, Q, R, R_inv_Bt, np.asarray(guess, float))
    if P is None:
        P = discounted_care(d, R, problem.discount, 1e-12)
        P = 0.5 * (P + P.T)
    A_cl = Ag - d.B @ R_inv_Bt @ P
    if not np.max(np.linalg.eigvals(A_cl).real) < 0:
        raise np.linalg.LinAlgError("the Riccati solution is not stabilising")
    dP = np.empty((problem.l, n, n))
    for k in range(problem.l):
        dA, dB = d.dA[..., k], d.dB[..., k]
        dBRB = dB @ R_inv_Bt
        N = dA.T @ P + P @ dA - P @ (dBRB + dBRB.T) @ P + d.dQ[..., k]
        X = sla.solve_continuous_lyapunov(A_cl.T, -N)
        dP[k] = 0.5 * (X + X.T)
    return P, dP


def _newton_kleinman(Ag, B, Q, R, R_inv_Bt, P, steps: int = 8) -> Optional[np.ndarray]:
    """The stabilising CARE solution by Newton–Kleinman from P, or None if it does not settle."""
    for _ in range(steps):
        K = R_inv_Bt @ P
        A_k = Ag - B @ K
        if not np.max(np.linalg.eigvals(A_k).real) < 0:
            return None
        P_new = sla.solve_continuous_lyapunov(A_k.T, -(Q + K.T @ R @ K))
        P_new = 0.5 * (P_new + P_new.T)
        if not np.all(np.isfinite(P_new)):
            return None
        change = np.max(np.abs(P_new - P)) / max(np.max(np.abs(P_new)), 1e-300)
        P = P_new
        if change <= 1e-12:
            return P
    return None


def cholesky_sensitivity(P: np.ndarray, dP: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The lower Cholesky factor L of P = LLᵀ and its derivatives dL_k for dP_k, shape (l, n, n).

    dL = L Φ(L⁻¹ dP L⁻ᵀ), Φ taking the lower triangle with the diagonal halved. Raises
    ``LinAlgError`` where P is not positive definite.
    """
    L = np.linalg.cholesky(P)
    dL = np.empty_like(dP)
    for k in range(dP.shape[0]):
        Y = sla.solve_triangular(L, sla.solve_triangular(L, dP[k], lower=True).T, lower=True).T
        Phi = np.tril(Y, -1) + 0.5 * np.diag(np.diag(Y))
        dL[k] = L @ Phi
    return L, dL
