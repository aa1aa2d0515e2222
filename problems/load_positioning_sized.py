"""Actuator sizing on the load-positioning plant: the motor's force limit F_max as a sixth design
parameter, paid for by a hardware cost.

The plant, its running cost and its five structural parameters are those of
``problems/load_positioning.py`` (Jiang, Jiang & Yin 2015; Hoshino's ``codesign_NOR``), used
unchanged; the force that drives the load is now bounded, |u| ≤ F_max, with F_max = ρ₆ ∈ [20, 60]:

    J = α·100 d_B² + β·F_max + ∫ωV,   R = 1,   saturation "tanh" (default) or "clip".

Where the numbers come from (measured 2026-12-18; the optimum's reference 2026-12-22):

* The bound's range. Without a limit the optimal feedback at the anchor's design (1, 15, 10, 10, 1)
  commands up to 52 (median 24) over ω (Galerkin degree 4, 20 000 states of ω), so F_max = 60
  is a motor that barely saturates there. The plant is marginally stable with u = 0 (the load is
  a free mass on the base), so every F_max > 0 can bring every state back; but below F_max = 20
  Galerkin finds no admissible feedback (at 5 and 10 its projection of the saturated LQR's value
  dips negative), so the range starts at 20, where the bound binds over much of ω.
* β, the price of force. A motor's price grows roughly in proportion to its peak force; β is
  the cost of one unit of force in units of the running cost. With β = 1 (default) the optimum
  lies inside the range, where the bound binds over much of ω. The reference for where it lies
  is the open-loop optimum (trajopt from the nodes of ω's tensor Gauss rule, with the rule's
  weights, 100 intervals) at the structure (1, 15, 10, 10, 1) that every solver chooses: its
  envelope derivative gives dJ/dF_max = −0.105, +0.046, +0.243 at F_max = 30, 31.5, 34
  (5 nodes per dimension) and −0.0012 at 31 (6 nodes), so F_max* = 31.01. J is flat there
  (about 0.09 per unit²): placing F_max within 1% needs ∫ωV's F_max-derivative to about 3%.
  β → 0 recovers the unbounded design.
* ``tanh`` by default: the smooth cost of Lyshevski and Abu-Khalaf & Lewis, whose value function
  a polynomial Galerkin basis represents better; with ``clip`` V's Hessian jumps where the bound
  starts to bind. Galerkin needs degree 10 here (580 functions, 18⁴ nodes, about 17 s a solve
  and 23 s to build the system once): its dJ/dF_max at 31 is +0.004 (F_max* = 30.96 with the
  structure free, −0.16%), where degree 8's is −0.029 (F_max* = 31.27, +0.84%), degree 6's is
  0.24 off at F_max = 34 (F_max* = 33.98), and degree 4's ∫ωV is not even monotone in F_max.
* α as in load_positioning (0: the anchor's main script).
"""

import dataclasses

from problems import load_positioning

SOLVER_DEFAULTS = {"galerkin": {"degree": 10}}


def problem(alpha: float = 0.0, beta: float = 1.0, saturation: str = "tanh"):
    """The load-positioning plant with its motor's force limit F_max (ρ₆) sized against β·F_max."""
    base = load_positioning.problem(alpha)
    alpha, beta = float(alpha), float(beta)

    def design_cost(rho, be):
        return alpha * 100 * rho[4] ** 2 + beta * rho[5]

    def control_limit(rho, be):
        return be.vector([rho[5]])

    return dataclasses.replace(
        base,
        name="load_positioning_sized",
        control_limit=control_limit,
        saturation=saturation,
        rho0=list(base.rho0) + [30.0],
        rho_lower=list(base.rho_lower) + [20.0],
        rho_upper=list(base.rho_upper) + [60.0],
        rho_names=tuple(base.rho_names) + ("F_max",),
        design_cost=design_cost,
        w_p=1.0,
        params=dict(alpha=alpha, beta=beta, saturation=saturation),
        description="load positioning with its motor's force limit F_max as a sixth design parameter",
    )
