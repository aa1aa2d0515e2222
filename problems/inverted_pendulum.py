"""An inverted pendulum co-designed in its damping and its motor's gain: unstable, not polynomial.

    θ̈ = sin θ − c θ̇ + b u,   x = (θ, θ̇) ∈ [−1, 1]²,   running cost θ² + θ̇² + u²,   V(0) = 0,

with the design ρ = (c, b), a damper and a motor gain, paid for by J_p = p_c c² + p_b b² (each
costs in proportion to its size squared; the damper is cheap, p_c = 0.05, the motor not,
p_b = 0.5), and J = J_p + ∫ωV with ω uniform on 𝕏. Damping helps little where a motor is
steering (∂∫ωV/∂c ≈ −0.003 at the optimum), so its optimum is small but inside the bounds:
Galerkin degrees 8–12 and trajopt put it at c* ≈ 0.033, b* ≈ 1.2716. The upright
equilibrium is unstable (the linearisation's eigenvalues are (−c ± √(c² + 4))/2, one of them
positive for every c), so the open-loop baseline's replay of its controls is ill-conditioned:
a test of a check that does not rest on it. The drift is not polynomial (sin θ), so Galerkin
integrates on a rule, and trajopt and Galerkin serve as each other's check.
"""

from codesign import Box, Problem


def problem(damper_price: float = 0.05, motor_price: float = 0.5) -> Problem:
    """Build the pendulum with the design cost J_p = damper_price·c² + motor_price·b²."""

    def drift(x, rho, be):
        return be.vector([x[1], be.sin(x[0]) - rho[0] * x[1]])

    def input_matrix(x, rho, be):
        return be.matrix([[0.0], [rho[1]]])

    def state_cost(x, rho, be):
        return x[0] ** 2 + x[1] ** 2

    def design_cost(rho, be):
        return damper_price * rho[0] ** 2 + motor_price * rho[1] ** 2

    return Problem(
        name="inverted_pendulum",
        n=2,
        m=1,
        domain=Box((-1.0, -1.0), (1.0, 1.0)),
        drift=drift,
        input_matrix=input_matrix,
        state_cost=state_cost,
        control_weight=[[1.0]],
        rho0=[0.5, 1.5],
        rho_lower=[0.01, 0.3],
        rho_upper=[3.0, 5.0],
        rho_names=("c", "b"),
        design_cost=design_cost,
        w_p=1.0,
        w_c=1.0,
        params=dict(damper_price=damper_price, motor_price=motor_price),
        description="Inverted pendulum θ̈ = sin θ − cθ̇ + bu, co-designed in its damping c and motor gain b",
    )
