"""Planar regulator with an uncertain cubic coefficient (paper Remark 1 on §IV-A).

    ẋ1 = −a x1³ − x2,    ẋ2 = x1 + x2 + ρ u,    a ~ U[a_low, a_high],

with the cost, domain and objective of ``planar``. Following Remark 1, a is appended to
the state (da = 0) and ω becomes uniform on [−1, 1]² × [a_low, a_high], so
J(ρ) = ρ + E_a[∫ V(ρ, x; a) dx]. The functions below receive x = (x1, x2, a).

No closed form is known; the tests check the augmented Galerkin solution against
Galerkin solves at Gauss–Legendre nodes in a, averaged (an independent computation).
"""

from codesign import Box, Problem, UncertainParameter


def problem(a_low: float = 0.5, a_high: float = 1.5, p: float = 1.0, q: float = 1.0) -> Problem:
    """Build the planar problem with a ~ U[a_low, a_high]."""

    def drift(x, rho, be):
        return be.vector([-x[2] * x[0] ** 3 - x[1], x[0] + x[1]])

    def input_matrix(x, rho, be):
        return be.matrix([[0.0], [rho[0]]])

    def state_cost(x, rho, be):
        return p * (x[0] ** 2 + x[1] ** 2)

    def design_cost(rho, be):
        return be.abs(rho[0])

    return Problem(
        name="planar_uncertain", n=2, m=1, domain=Box((-1.0, -1.0), (1.0, 1.0)),
        drift=drift, input_matrix=input_matrix, state_cost=state_cost, control_weight=[[q]],
        rho0=[1.0], rho_lower=[0.1], rho_upper=[10.0], rho_names=("rho",), design_cost=design_cost,
        w_p=1.0, w_c=4.0, uncertain=(UncertainParameter("a", a_low, a_high),),
        params=dict(a_low=a_low, a_high=a_high, p=p, q=q),
        description="Planar regulator with uncertain cubic coefficient (paper Remark 1)",
    )
