"""Planar nonlinear regulator co-design (paper §IV-A; Hoshino et al. 2023, NOLTA).

Dynamics (deterministic, no discount):

    ẋ1 = −a x1³ − x2,    ẋ2 = x1 + x2 + ρ u,

running cost p‖x‖² + q u², boundary condition V(ρ, 0) = 0, domain 𝕏 = [−1, 1]².
Objective J = w_p |ρ| + w_c ∫ ω V dx with ω ≡ 1/4, w_p = 1, w_c = 4, i.e.
J(ρ) = ρ + ∫_{[−1,1]²} V dx.

No closed form is known. Published and reproduced values:

* the LQR of the linearisation, A = [[0, −1], [1, 1]], B = [0, ρ]ᵀ, gives
  ρ* = 2.4234330425 and J = 5.4926202356 (an approximation, not the answer);
* Galerkin with even monomials up to degree 10 gives ρ* = 2.127, J* = 4.643;
  the paper quotes ρ* ≈ 2.1.

The linearisation is unstable, so every admissible control must stabilise it.
"""

from codesign import Box, Problem


def problem(p: float = 1.0, q: float = 1.0, a: float = 1.0) -> Problem:
    """Build the planar problem.

    Parameters
    ----------
    p, q
        State and control weights of the running cost p‖x‖² + q u².
    a
        Coefficient of the cubic term in ẋ1.
    """

    def drift(x, rho, be):
        return be.vector([-a * x[0] ** 3 - x[1], x[0] + x[1]])

    def input_matrix(x, rho, be):
        return be.matrix([[0.0], [rho[0]]])

    def state_cost(x, rho, be):
        return p * (x[0] ** 2 + x[1] ** 2)

    def design_cost(rho, be):
        return be.abs(rho[0])

    return Problem(
        name="planar",
        n=2,
        m=1,
        domain=Box((-1.0, -1.0), (1.0, 1.0)),
        drift=drift,
        input_matrix=input_matrix,
        state_cost=state_cost,
        control_weight=[[q]],
        rho0=[1.0],
        rho_lower=[0.1],
        rho_upper=[10.0],
        rho_names=("rho",),
        design_cost=design_cost,
        w_p=1.0,
        w_c=4.0,
        params=dict(p=p, q=q, a=a),
        description="Planar nonlinear regulator, paper §IV-A (Hoshino et al. 2023)",
    )
