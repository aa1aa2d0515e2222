"""Mass-spring-damper regulator: co-design of the spring stiffness and the actuator gain.

A mass on a spring and damper, pushed by an actuator of gain b:

    ẋ1 = x2,    ẋ2 = (−k x1 − c x2 + b u) / mass,

running cost x1² + x2² + u², regulator condition V(ρ, 0) = 0, ω uniform on
𝕏 = [−1, 1]². The design is ρ = (k, b): stiffness [N/m] and actuator gain [N per unit
command]. The hardware cost is J_p = α k + β b²: a spring's price grows with its
stiffness, an actuator's with the square of its force rating.

It is linear-quadratic, declared by its matrices, so the exact value function is
V = xᵀP(ρ)x with P the stabilising solution of the algebraic Riccati equation and
∫ωV = tr(P)/3. With the defaults (mass 1, c = 0.4, α = 0.1, β = 0.5) the optimum
J(ρ) = α k + β b² + tr P(ρ)/3 is interior, near k ≈ 0.69, b ≈ 0.71; the tests check
it against a dense grid.
"""

from codesign import Box, linear_quadratic


def problem(mass: float = 1.0, damping: float = 0.4, stiffness_price: float = 0.1,
            gain_price: float = 0.5):
    """Build the mass-spring-damper co-design problem.

    Parameters
    ----------
    mass, damping
        The fixed plant data.
    stiffness_price, gain_price
        α and β of the hardware cost J_p = α k + β b².
    """

    def A(rho, be):
        return be.matrix([[0.0, 1.0], [-rho[0] / mass, -damping / mass]])

    def B(rho, be):
        return be.matrix([[0.0], [rho[1] / mass]])

    def Q(rho, be):
        return be.eye(2)

    def design_cost(rho, be):
        return stiffness_price * rho[0] + gain_price * rho[1] ** 2

    return linear_quadratic(
        A=A, B=B, Q=Q,
        name="mass_spring_damper",
        n=2,
        m=1,
        domain=Box((-1.0, -1.0), (1.0, 1.0)),
        control_weight=[[1.0]],
        rho0=[1.0, 1.0],
        rho_lower=[0.01, 0.05],
        rho_upper=[10.0, 10.0],
        rho_names=("stiffness", "gain"),
        design_cost=design_cost,
        w_p=1.0,
        w_c=1.0,
        params=dict(mass=mass, damping=damping, stiffness_price=stiffness_price, gain_price=gain_price),
        description="Mass-spring-damper with designed stiffness and actuator gain",
    )
