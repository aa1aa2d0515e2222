"""A damped oscillator with state-dependent noise and an exit cost: co-design of the damping.

    dX₁ = X₂ dt + 0.5(1 + q X₁²) dW₁,    dX₂ = (−X₁ − ρ X₂ + u) dt + 0.5 dW₂,

on the disc 𝕏 = {|x| < 2} with running cost |x|² + u², discount γ, exit cost M = 3 on the
circle, ω uniform on 𝕏, design cost J_p = 0.3 ρ², ρ ∈ [0.1, 4] (q = 0.5, γ = 0.5).

Written as a plant nobody had tuned the defaults on. References, measured when it was written:
Galerkin degree 8, nested: ρ* = 0.69406, J* = 2.25732 (self-check +0.76%). Galerkin-8's J at
ρ = 0.1, 0.3, 0.5: 2.4272, 2.3329, 2.2742. Beyond ρ ≈ 1 (degree 6) and 1.2 (degree 8) the
successive approximation does not converge and says so (not_converged); at ρ = 1, degree 8, it
converged to a spurious root of the projected equations (36% of the HJB left on samples of ω);
least squares on the residual leaves 6.4% there, with an ∫ωV 16% off the simulated cost, so
the solver now reports it not_converged (2026-12-18; see codesign/hjb/galerkin_lsq.py). A nested
Galerkin-8 run from ρ0 = 1 therefore stops at its start; its optimum is reproduced by evaluating
designs where it converges (``codesign evaluate noisy_oscillator --solver galerkin --rho 0.65
--rho 0.69 --rho 0.73``). An independent reference, finite differences with policy
iteration (``benchmarks/noisy_oscillator_reference.py``), puts the optimum at ρ* = 0.6980,
0.6971, 0.6964 on grids h = 0.04, 0.02, 0.01 (0.695 extrapolated), curvature d²J/dρ² = 0.94.

Algorithm 1 with the defaults follows the network's ∂V̂/∂ρ, whose sign is wrong here, to the
lower bound (ρ = 0.1, J = 2.4219 predicted, 7% above J*, with V̂ right at that design); the
closed loop measures dJ/dρ = −0.53 ± 0.008 there. The stochastic polish
(``codesign/outer/stochastic_polish.py``) follows that measured gradient, solving the HJB
again at each design. Adam alone leaves that solve 7% high in J near the optimum (at ρ = 0.69
a smooth residual of one sign, relative 1.8%); the L-BFGS finish of fixed-design solves
(``codesign/hjb/pinn/finish.py``) takes it to 0.2%, and the polished design of seed 0 is
ρ = 0.6874, J = 2.26338 (+0.07% against the reference's 2.2617 at 0.69), a success with the
self-check at +0.09% (2026-12-21).
"""

from codesign import Ball, Problem

SOLVER_DEFAULTS = {"galerkin": {"degree": 8}}


def problem(q: float = 0.5, gamma: float = 0.5) -> Problem:
    """Build the noisy oscillator; ``q`` scales the state dependence of the first noise channel."""

    def drift(x, rho, be):
        return be.vector([x[1], -x[0] - rho[0] * x[1]])

    def input_matrix(x, rho, be):
        return be.matrix([[0.0], [1.0]])

    def diffusion(x, rho, be):
        return be.matrix([[0.5 * (1 + q * x[0] * x[0]), 0.0], [0.0, 0.5]])

    def state_cost(x, rho, be):
        return x[0] * x[0] + x[1] * x[1]

    def terminal_cost(x, rho, be):
        return 3.0 + 0 * x[0]

    def design_cost(rho, be):
        return 0.3 * rho[0] ** 2

    return Problem(
        name="noisy_oscillator", n=2, m=1, domain=Ball(dim=2, radius=2.0), drift=drift,
        input_matrix=input_matrix, state_cost=state_cost, control_weight=[[1.0]], rho0=[1.0],
        rho_lower=[0.1], rho_upper=[4.0], diffusion=diffusion, terminal_cost=terminal_cost,
        design_cost=design_cost, discount=gamma, rho_names=("damping",), params=dict(q=q, gamma=gamma),
        description="damped oscillator, state-dependent noise, exit cost on a disc",
    )
