"""Problems declared by their matrices: :func:`linear_quadratic`."""

from __future__ import annotations

from typing import Any, Callable, Optional

from .model import Problem

__all__ = ["linear_quadratic"]

PointFunction = Callable[..., Any]


def linear_quadratic(*, A: PointFunction, B: PointFunction, Q: PointFunction,
                     sigma: Optional[PointFunction] = None, q0: Optional[PointFunction] = None,
                     **problem_fields) -> Problem:
    """Declare a linear-quadratic problem by its matrices; f, g, σ, L̂ follow from them.

    ``A(rho, be) -> (n, n)``, ``B(rho, be) -> (n, m)``, ``Q(rho, be) -> (n, n)``,
    ``sigma(rho, be) -> (n, w)`` and ``q0(rho, be) -> scalar``. The dynamics are
    dX = (A X + B U) dt + σ dW and L̂(x) = xᵀQx + q0. The remaining fields are those
    of :class:`Problem`.

    Examples
    --------
    The integrator ẋ = ρu with cost x² + u², whose value is V = x²/ρ:

    >>> import codesign, numpy as np
    >>> pb = codesign.linear_quadratic(
    ...     A=lambda rho, be: be.matrix([[0.0]]), B=lambda rho, be: be.matrix([[rho[0]]]),
    ...     Q=lambda rho, be: be.matrix([[1.0]]), name="integrator", n=1, m=1,
    ...     domain=codesign.Box((-1,), (1,)), control_weight=[[1.0]],
    ...     rho0=[1.0], rho_lower=[0.5], rho_upper=[2.0])
    >>> sol = codesign.RiccatiSolver().solve(pb, np.array([2.0]))
    >>> round(float(sol.value(np.array([[0.5]]))[0]), 10)
    0.125
    """
    n = problem_fields["n"]

    def drift(x, rho, be):
        return A(rho, be) @ x[:n]

    def input_matrix(x, rho, be):
        return B(rho, be)

    def state_cost(x, rho, be):
        xs = x[:n]
        return be.quad(xs, Q(rho, be)) + (q0(rho, be) if q0 is not None else 0.0)

    diffusion = None
    if sigma is not None:
        def diffusion(x, rho, be):
            return sigma(rho, be)

    return Problem(drift=drift, input_matrix=input_matrix, state_cost=state_cost,
                   diffusion=diffusion, **problem_fields)
