"""Load positioning: a nonlinear regulator with five design parameters (a real plant).

The plant of Jiang, Jiang & Yin (IEEE TNNLS 2015), co-designed in Hoshino's public MATLAB
code ``hoshino06/codesign_NOR`` (``fun_codesign_once.m``, ``main_load_positioning.m``): a
load of mass m_L on a base of mass m_B, with load damping d_L and a base mount of
stiffness k_B (hardening, x3 + 0.2 x3³) and damping d_B; the input u drives the load
against the base.

    ẋ1 = x2
    ẋ2 = −(1/m_L + 1/m_B) d_L x2 + (k_B/m_B)(x3 + 0.2 x3³) + (d_B/m_B) x4 + (1/m_L + 1/m_B) u
    ẋ3 = x4
    ẋ4 = (d_L/m_B) x2 − (k_B/m_B)(x3 + 0.2 x3³) − (d_B/m_B) x4 − (1/m_B) u

Running cost 1000 x1² + x2² + x3² + x4² + u², no discount, V(0) = 0 (a regulator); 𝕏 =
[−1.5, 1.5]³ × [−2, 2] with ω uniform. Design ρ = (m_L, m_B, d_L, k_B, d_B) within
(1, 15, 10, 10, 0.1) … (3, 25, 20, 20, 1), starting at (2, 20, 15, 15, 0.5). The objective
is J = α·100 d_B² + ∫ωV (α = 0 in the anchor's main script).

Reference numbers (the anchor's public script and codesign's runs): the anchor's saved result is
Jc = 347.261445 at ρ = (1, 15, 10, 10, 1); Galerkin degree 4, nested, reaches that design
with J = 347.2607 (α = 0); with α = 10 degree 4 puts d_B inside its bounds at 0.2769,
J = 537.30. The anchor's own gradient of the structural term adds α·J_s rather than its
derivative, so its Pareto points with α > 0 are not stationary points; these numbers are
codesign's.

The cost weight 1000 on x1 makes V of order hundreds and the base mode lightly damped:
the plant on which the PINN defaults were first tried by someone who did not choose them.
"""

from codesign import Box, Problem

#: The anchor's Galerkin degree (Hoshino's codesign_NOR), which reproduces its saved Jc = 347.261445.
#: The solver's default degree 8 fits as well since its integrals are exact (0.4 s per solve;
#: J = 347.557 at the anchor's optimum, against 347.2607 at degree 4 and 347.4315 at degree 6).
SOLVER_DEFAULTS = {"galerkin": {"degree": 4}}


def problem(alpha: float = 0.0) -> Problem:
    """The load-positioning co-design problem with structural weight ``alpha`` (J = α·100 d_B² + ∫ωV)."""

    def spring(x):
        return x[2] + 0.2 * x[2] ** 3

    def drift(x, rho, be):
        mL, mB, dL, kB, dB = rho[0], rho[1], rho[2], rho[3], rho[4]
        inv = 1 / mL + 1 / mB
        return be.vector([
            x[1],
            -inv * dL * x[1] + (kB / mB) * spring(x) + (dB / mB) * x[3],
            x[3],
            (dL / mB) * x[1] - (kB / mB) * spring(x) - (dB / mB) * x[3],
        ])

    def input_matrix(x, rho, be):
        mL, mB = rho[0], rho[1]
        return be.matrix([[0.0], [1 / mL + 1 / mB], [0.0], [-1 / mB]])

    def state_cost(x, rho, be):
        return 1000 * x[0] ** 2 + x[1] ** 2 + x[2] ** 2 + x[3] ** 2

    def design_cost(rho, be):
        return 100 * rho[4] ** 2

    return Problem(
        name="load_positioning",
        n=4,
        m=1,
        domain=Box((-1.5, -1.5, -1.5, -2.0), (1.5, 1.5, 1.5, 2.0)),
        drift=drift,
        input_matrix=input_matrix,
        state_cost=state_cost,
        control_weight=[[1.0]],
        rho0=[2.0, 20.0, 15.0, 15.0, 0.5],
        rho_lower=[1.0, 15.0, 10.0, 10.0, 0.1],
        rho_upper=[3.0, 25.0, 20.0, 20.0, 1.0],
        rho_names=("m_L", "m_B", "d_L", "k_B", "d_B"),
        design_cost=design_cost,
        w_p=float(alpha),
        w_c=1.0,
        params=dict(alpha=alpha),
        description="load positioning (Jiang et al. 2015; Hoshino, codesign_NOR): 4 states, 5 design parameters",
    )
