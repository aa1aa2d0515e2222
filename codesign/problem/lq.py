"""Linear-quadratic structure: the LQ data of a problem at x = 0, as data.

A problem is linear-quadratic when f = A(ρ)x, g and σ do not depend on x and
L̂ = xᵀQx + q0; for any other problem the same data are its linearisation at 0, which
the LQR solver and the LQR warm starts use.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["LinearQuadraticData", "linear_quadratic_data", "linear_quadratic_defects"]


@dataclass(frozen=True)
class LinearQuadraticData:
    """Linear-quadratic data at one (ρ, φ) and their derivatives in ρ.

    The dynamics are dX = (A X + B U) dt + σ dW and the running cost is
    xᵀQx + q0 + uᵀRu. ``Sigma`` is σσᵀ. Each ``d*`` array has a trailing axis of
    length l: ``dA[..., i] = ∂A/∂ρ_i``.

    Examples
    --------
    The linearisation of planar at the origin, ρ = 2 (f = (−a x₁³ − x₂, x₁ + x₂), g = (0, ρ)):

    >>> import codesign
    >>> problem, _ = codesign.load_problem("planar")
    >>> lq = problem.linear_quadratic_data([2.0])
    >>> lq.A.tolist(), lq.B.ravel().tolist()
    ([[0.0, -1.0], [1.0, 1.0]], [0.0, 2.0])
    """

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    q0: float
    Sigma: np.ndarray
    dA: np.ndarray
    dB: np.ndarray
    dQ: np.ndarray
    dq0: np.ndarray
    dSigma: np.ndarray



def linear_quadratic_defects(problem) -> tuple[str, ...]:
    """Why the problem is not linear-quadratic; empty when it is.

    Linear-quadratic means f = A(ρ)x, g and σ independent of x, L̂ = xᵀQx + q0,
    detected from the CasADi expressions.
    """
    s = problem.symbolic
    x = s.x
    reasons = []
    Jf = ca.jacobian(s.f_phys, x)
    if ca.depends_on(Jf, x):
        reasons.append("the drift f is nonlinear in x")
    if ca.depends_on(s.g_phys, x):
        reasons.append("the input matrix g depends on x")
    if problem.diffusion is not None and ca.depends_on(s.sigma_phys, x):
        reasons.append("the diffusion σ depends on x")
    H = ca.hessian(s.L, x)[0]
    if ca.depends_on(H, x):
        reasons.append("the state cost L̂ is not quadratic in x")
    rng = np.random.default_rng(1)
    zero = ca.Function("zero_checks", [x, s.phi, s.rho],
                       [ca.substitute(s.f_phys, x, ca.DM.zeros(problem.n)),
                        ca.substitute(ca.gradient(s.L, x), x, ca.DM.zeros(problem.n))])
    for _ in range(3):
        phi = problem.sample(rng, 1)[0, problem.n:]
        rho = rng.uniform(problem.rho_lower, problem.rho_upper)
        f0, gl0 = (np.asarray(v).ravel() for v in zero(np.zeros(problem.n), phi, rho))
        if np.max(np.abs(f0), initial=0) > 1e-12 and "the drift f has an offset f(0) ≠ 0" not in reasons:
            reasons.append("the drift f has an offset f(0) ≠ 0")
        if np.max(np.abs(gl0), initial=0) > 1e-12 and "the state cost L̂ has a linear term" not in reasons:
            reasons.append("the state cost L̂ has a linear term")
    return tuple(reasons)


def linear_quadratic_data(problem, rho, phi=None) -> LinearQuadraticData:
    """A = ∂f/∂x, B = g, Q = ½∂²L̂/∂x², q0 = L̂, σσᵀ, all at x = 0, and their ρ-derivatives.

    Exact for a linear-quadratic problem; the linearisation at 0 otherwise.
    """
    phi = np.zeros(0) if phi is None else np.asarray(phi, float)
    out = [np.asarray(v) for v in problem.symbolic.lq_function(phi, np.asarray(rho, float))]
    n, m, l = problem.n, problem.m, problem.l
    A, B, Q, q0, Sig, dA, dB, dQ, dq0, dSig = out
    # CasADi's vec() stacks columns, hence order="F".
    return LinearQuadraticData(
        A=A, B=B.reshape(n, m), Q=Q, q0=float(q0.ravel()[0]), Sigma=Sig,
        dA=dA.reshape(n, n, l, order="F"), dB=dB.reshape(n, m, l, order="F"),
        dQ=dQ.reshape(n, n, l, order="F"), dq0=dq0.reshape(l), dSigma=dSig.reshape(n, n, l, order="F"),
    )
