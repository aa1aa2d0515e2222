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
