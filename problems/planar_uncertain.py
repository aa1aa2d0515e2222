"""Planar regulator with an uncertain cubic coefficient (paper Remark 1 on §IV-A).

    ẋ1 = −a x1³ − x2,    ẋ2 = x1 + x2 + ρ u,    a ~ U[a_low, a_high],

with the cost, domain and objective of ``planar`` (built from it, not written again).
Following Remark 1, a is appended to the state (da = 0) and ω becomes uniform on
[−1, 1]² × [a_low, a_high], so J(ρ) = ρ + E_a[∫ V(ρ, x; a) dx]. The drift receives
x = (x1, x2, a).

No closed form is known; the tests check the augmented Galerkin solution against
Galerkin solves at Gauss–Legendre nodes in a, averaged (an independent computation).
"""

import dataclasses

from codesign import Problem, UncertainParameter
from problems import planar


def problem(a_low: float = 0.5, a_high: float = 1.5, p: float = 1.0, q: float = 1.0) -> Problem:
    """Build the planar problem with a ~ U[a_low, a_high]."""

    def drift(x, rho, be):
        return be.vector([-x[2] * x[0] ** 3 - x[1], x[0] + x[1]])

    return dataclasses.replace(
        planar.problem(p=p, q=q), name="planar_uncertain", drift=drift,
        uncertain=(UncertainParameter("a", a_low, a_high),),
        params=dict(a_low=a_low, a_high=a_high, p=p, q=q),
        description="Planar regulator with uncertain cubic coefficient (paper Remark 1)",
    )
