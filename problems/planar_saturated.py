"""The planar regulator with a saturating actuator, |u| ≤ u_max.

The planar co-design (``problems/planar.py``: ẋ1 = −x1³ − x2, ẋ2 = x1 + x2 + ρu, running cost
‖x‖² + u², J = ρ + ∫_{[−1,1]²} V dx) with its input confined to |u| ≤ u_max, so that the force
the actuator can apply is ρ·u_max: the design ρ is the actuator's size, paid for by J_p = ρ.

Why these numbers (measured 2026-12-18 with Galerkin, trajopt and the closed loop):

* u_max = 1 (default). Without a limit the optimal feedback at ρ* = 2.1274 commands |u| up to
  1.78; a limit of 1 binds at 37% of ω's states at the start of their trajectories, so the
  bound shapes the design and its cost, not only a corner of the domain.
* ρ ≥ 1.5 / u_max. The linearisation at 0 is unstable (eigenvalues ½ ± i√3/2), so a small
  actuator cannot bring every state of 𝕏 = [−1, 1]² back to the origin: at ρ·u_max = 0.7 and
  0.4 the saturated LQR leaves 2% and 11% of 64 states of ω unstabilised, and at 1.0 and 1.25
  (where it still brings them back) Galerkin finds no admissible feedback; at ρ·u_max = 1.5
  Galerkin converges and its feedback steers every one of 400 Gauss nodes of ω to the
  origin (realised cost within 1% of V). The lower bound keeps every admissible design
  null-controllable on ω, with a margin, and solvable.
* ρ ≤ 10 as for planar.

``saturation="tanh"`` gives the smooth non-quadratic cost of Lyshevski and Abu-Khalaf &
Lewis instead of the clipped quadratic one (:mod:`codesign.problem.actuator`).
"""

import dataclasses

from codesign import Problem
from problems import planar

#: The clipped law's value function has a Hessian that jumps where the limit starts to bind,
#: so the polynomial converges more slowly than on planar (nested ρ* by degree 8, 10, 12, 14, 16, 18:
#: 2.1463, 2.1597, 2.1662, 2.1644, 2.1595, 2.1556 against trajopt's 2.1581): degree 16 on a 36-node rule.
SOLVER_DEFAULTS = {"galerkin": {"degree": 16, "quadrature_order": 36}}


def problem(u_max: float = 1.0, saturation: str = "clip", p: float = 1.0, q: float = 1.0, a: float = 1.0) -> Problem:
    """Build the saturated planar problem: ``problems/planar.py``'s functions, with the bound.

    Parameters
    ----------
    u_max
        The input's bound |u| ≤ u_max (the applied force is ρ·u).
    saturation
        ``clip`` (cost p‖x‖² + q u², u confined to the bound) or ``tanh`` (the non-quadratic cost).
    p, q, a
        As in ``problems/planar.py``.
    """
    lower = max(0.1, 1.5 / float(u_max))
    return dataclasses.replace(
        planar.problem(p=p, q=q, a=a),
        name="planar_saturated",
        control_limit=[float(u_max)],
        saturation=saturation,
        rho0=[max(2.0, lower)],
        rho_lower=[lower],
        rho_upper=[max(10.0, 2 * lower)],
        params=dict(u_max=u_max, saturation=saturation, p=p, q=q, a=a),
        description="Planar nonlinear regulator with |u| ≤ u_max (the actuator's size is the design)",
    )
