"""A nonlinear regulator whose value function and optimal design are known in closed form.

The example of Nevistić & Primbs (converse HJB construction; Caltech CDS technical report
96-021, 1996), widely used to check HJB solvers (Beard's successive Galerkin papers,
Vamvoudakis & Lewis, Automatica 2010), with c(x1) = cos(2 x1) + 2:

    ẋ1 = −x1 + x2,    ẋ2 = −x1/2 − x2 (1 − c(x1)²)/2 + c(x1) u,

running cost x1² + x2² + u², V(0) = 0, whose value function is V* = x1²/2 + x2² and
optimal feedback u* = −c(x1) x2.

Here the actuator gain ρ ≥ 1 multiplies the input, g = (0, ρ c(x1)), and the running cost
is L̂ = (x1² + x2² + (ρ − 1) c(x1)² x2²) / ρ (non-negative for ρ ≥ 1). Substituting
V = (x1²/2 + x2²)/ρ into the HJB equation 0 = L̂ + ∂ₓV f − ¼ |gᵀ∂ₓV|² shows that it solves it
for every ρ, with u* = −c(x1) x2; at ρ = 1 this is the published example. With ω uniform on
𝕏 = [−1, 1]², ∫ωV = 1/(2ρ), so the co-design objective with J_p = ρ is

    J(ρ) = w_p ρ + 1/(2ρ),    ρ* = (2 w_p)^(−1/2),    J* = (2 w_p)^(1/2),

ρ* = √5 = 2.2360680 and J* = 0.4472136 with the default w_p = 0.1. The dynamics are
non-polynomial, so a polynomial Galerkin basis meets them only through quadrature, but V*
itself is a quadratic: the degree-2 basis already contains it.
"""

from codesign import Box, Problem


def problem(w_p: float = 0.1) -> Problem:
    """Build the problem.

    Parameters
    ----------
    w_p
        Weight of the actuator cost J_p = ρ; ρ* = (2 w_p)^(−1/2) must lie in [1, 10].
    """
    if not 0.005 <= w_p <= 0.5:
        raise ValueError(f"nevistic_primbs: w_p must be in [0.005, 0.5] so that ρ* = (2 w_p)^(-1/2) lies in "
                         f"the design bounds [1, 10]; got {w_p}")

    def c(x, be):
        return be.cos(2 * x[0]) + 2

    def drift(x, rho, be):
        return be.vector([-x[0] + x[1], -0.5 * x[0] - 0.5 * x[1] * (1 - c(x, be) ** 2)])

    def input_matrix(x, rho, be):
        return be.matrix([[0.0], [rho[0] * c(x, be)]])

    def state_cost(x, rho, be):
        return (x[0] ** 2 + x[1] ** 2 + (rho[0] - 1) * c(x, be) ** 2 * x[1] ** 2) / rho[0]

    def design_cost(rho, be):
        return rho[0]

    def exact_value(x, rho, be):  # V* = (x1²/2 + x2²)/ρ, the same as value() below
        return (0.5 * x[0] ** 2 + x[1] ** 2) / rho[0]

    return Problem(
        name="nevistic_primbs",
        n=2,
        m=1,
        domain=Box((-1.0, -1.0), (1.0, 1.0)),
        drift=drift,
        input_matrix=input_matrix,
        state_cost=state_cost,
        control_weight=[[1.0]],
        rho0=[1.2],
        rho_lower=[1.0],
        rho_upper=[10.0],
        rho_names=("gain",),
        design_cost=design_cost,
        exact_value=exact_value,
        w_p=w_p,
        w_c=1.0,
        params=dict(w_p=w_p),
        description="Nevistić–Primbs nonlinear regulator with an actuator gain: V* = (x1²/2 + x2²)/ρ",
    )


def value(x, rho):
    """The exact value function V*(ρ, x) = (x1²/2 + x2²)/ρ (NumPy, x of shape (N, 2))."""
    return (0.5 * x[:, 0] ** 2 + x[:, 1] ** 2) / rho


def optimum(w_p: float = 0.1) -> tuple[float, float]:
    """The exact optimal design and objective (ρ*, J*)."""
    return (2 * w_p) ** -0.5, (2 * w_p) ** 0.5
