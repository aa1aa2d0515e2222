"""Stochastic LQR co-design in a ball (paper §IV-B, after Zhou, Han & Lu 2021, SISC 43(6)).

Dynamics dX = ρ U dt + √2 dW in 𝕏 = {‖x‖ < R} ⊂ ℝᵈ, with cost

    E[ ∫₀^τ (p‖X‖² + q‖U‖² − 2kd) e^{−γs} ds + e^{−γτ} k R² ],

where k(ρ) = (√(q²γ² + 4pqρ²) − γq) / (2ρ²) and τ is the exit time.

Exact solution: V(ρ, x) = k(ρ)‖x‖², u* = −(kρ/q) x. With ω uniform on the ball,
∫ωV = k dR²/(d+2), so J(ρ) = |ρ| + k(ρ) dR²/(d+2) (w_p = w_c = 1).

Published optima with p = q = γ = 1:
d = 5, R = 2: ρ* = 0.97324755131957, J* = 2.76549088673297;
d = 10, R = 4: ρ* = 3.08770998709517, J* = 6.76289922497045.
J has a local maximum at small ρ (about 0.2 for d = 5), hence ρ0 = 1.
"""

import math

from codesign import Ball, Problem


def value_coefficient(rho: float, p: float = 1.0, q: float = 1.0, gamma: float = 1.0) -> float:
    """k(ρ) in V = k‖x‖²."""
    return (math.sqrt(q**2 * gamma**2 + 4 * p * q * rho**2) - gamma * q) / (2 * rho**2)


def optimum(d: int = 5, R: float = 2.0, p: float = 1.0, q: float = 1.0, gamma: float = 1.0) -> tuple[float, float]:
    """(ρ*, J*) of J(ρ) = ρ + k(ρ) dR²/(d + 2) on the design bounds [0.05, 20], from the closed
    form: the least of a log-spaced grid, refined by a root of J'(ρ) = 1 + k'(ρ) dR²/(d + 2)
    between its neighbours (J has a local maximum at small ρ)."""
    import numpy as np
    from scipy.optimize import brentq

    c = d * R**2 / (d + 2)

    def J(r):
        return r + value_coefficient(r, p, q, gamma) * c

    def dJ(r):
        S = math.sqrt(q**2 * gamma**2 + 4 * p * q * r**2)
        return 1 + c * (2 * p * q / (S * r) - (S - gamma * q) / r**3)

    grid = np.geomspace(0.05, 20.0, 4001)
    i = int(np.argmin([J(r) for r in grid]))
    if i in (0, len(grid) - 1):
        return float(grid[i]), float(J(grid[i]))
    rho = brentq(dJ, grid[i - 1], grid[i + 1], xtol=1e-15, rtol=4 * np.finfo(float).eps)
    return float(rho), float(J(rho))


def problem(d: int = 5, R: float = 2.0, p: float = 1.0, q: float = 1.0, gamma: float = 1.0) -> Problem:
    """Build the d-dimensional stochastic LQR problem on the ball of radius R."""

    def k(rho, be):
        r = rho[0]
        return (be.sqrt(q**2 * gamma**2 + 4 * p * q * r**2) - gamma * q) / (2 * r**2)

    def drift(x, rho, be):
        return be.zeros(d)

    def input_matrix(x, rho, be):
        return rho[0] * be.eye(d)

    def diffusion(x, rho, be):
        return 2**0.5 * be.eye(d)

    def state_cost(x, rho, be):
        return p * be.sum(x * x) - 2 * k(rho, be) * d

    def terminal_cost(x, rho, be):
        return k(rho, be) * R**2

    def exact_value(x, rho, be):
        return k(rho, be) * be.sum(x * x)

    def design_cost(rho, be):
        return be.abs(rho[0])

    return Problem(
        name="stochastic_lqr",
        n=d,
        m=d,
        domain=Ball(dim=d, radius=R),
        drift=drift,
        input_matrix=input_matrix,
        diffusion=diffusion,
        state_cost=state_cost,
        terminal_cost=terminal_cost,
        control_weight=[[q if i == j else 0.0 for j in range(d)] for i in range(d)],
        discount=gamma,
        rho0=[1.0],
        rho_lower=[0.05],
        rho_upper=[20.0],
        rho_names=("rho",),
        design_cost=design_cost,
        exact_value=exact_value,
        params=dict(d=d, R=R, p=p, q=q, gamma=gamma),
        description="Stochastic LQR in a ball, paper §IV-B (Zhou, Han & Lu 2021)",
    )
