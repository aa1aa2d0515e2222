"""Actuator sizing with a known answer: a bounded-input regulator in any dimension whose value
function is quartic, coupled and known in closed form.

Converse-HJB construction with bounded inputs (:mod:`codesign.problem.actuator`). As in
``problems/mixed_quartic.py`` let Q be the orthonormal DCT-II matrix, z = Qx, W(z) = Σ_i (z_i²/2 +
z_i⁴/4), S the skew chain and κ = 1/2, b = (2/√d)(1, …, 1). The design ρ is the actuator's size:

    ẋ = Qᵀ(S − κI)∇W(Qx) + Qᵀb u,   |u| ≤ ρ,   R = r,   J = w_p ρ + ∫ωV.

With V = W(Qx)/ρ, s = gᵀ∂ₓV = bᵀ∇W/ρ and the actuator's Hamiltonian minimum h(s; a = ρ)
(clip: r u² + s u at u = clip(−s/(2r), −ρ, ρ); tanh: −2rρ² ln cosh(s/(2rρ))), choose

    L̂(x; ρ) = κ|∇W|²/ρ − h(bᵀ∇W/ρ; ρ) ≥ 0,

so that 0 = L̂ + ∂ₓVᵀf + h holds identically (∂ₓVᵀf = −κ|∇W|²/ρ, the skew part drops out).
V is a Lyapunov function of the saturated closed loop (V̇ = −L̂ − W(u*) < 0 off the origin), so

    V*(ρ, x) = W(Qx)/ρ,   u* = clip(−bᵀ∇W/(2rρ), −ρ, ρ)   or   −ρ tanh(bᵀ∇W/(2rρ²)),

for every ρ > 0 and either saturation, and ∫ωV* = C/ρ with C = d/4 − (1/30)Σ Q_ik⁴ as for
mixed_quartic: ρ* = (C/w_p)^{1/2}, J* = 2(w_p C)^{1/2}, the same for both saturations (the bound
changes L̂, not V*). With the defaults (r = 0.1, w_p = d/8, ρ* ≈ 1.4) the bound binds where
|bᵀ∇W| > 2rρ² (clip): on about half of ω at d = 2.

V* is a quartic polynomial inside the span of a degree-4 Galerkin basis, so the projected
equations hold exactly at its coefficients whatever the quadrature: Galerkin is exact to
round-off while L̂, not polynomial, sends it down the rule path.
"""

import math

import dataclasses

from codesign import Problem
from problems import mixed_quartic
from problems.mixed_quartic import constant, mixing_matrix


def optimum(d: int = 2, w_p: float | None = None) -> tuple[float, float]:
    """The exact optimal design and objective (ρ*, J*)."""
    w_p = d / 8 if w_p is None else w_p
    C = constant(d)
    return math.sqrt(C / w_p), 2 * math.sqrt(w_p * C)


def problem(d: int = 2, saturation: str = "tanh", r: float = 0.1, w_p: float | None = None) -> Problem:
    """Build the problem.

    Parameters
    ----------
    d
        State dimension (≥ 2).
    saturation
        ``tanh`` (the non-quadratic cost) or ``clip``.
    r
        The control weight R = r (smaller: the bound binds on more of ω).
    w_p
        Weight of the actuator's cost J_p = ρ; default d/8.
    """
    d = int(d)
    if d < 2:
        raise ValueError(f"saturated_quartic: d must be at least 2, got {d}")
    if saturation not in ("tanh", "clip"):
        raise ValueError(f"saturated_quartic: saturation must be tanh or clip, got {saturation!r}")
    w_p = d / 8 if w_p is None else float(w_p)
    r = float(r)
    Q = mixing_matrix(d).tolist()
    kappa = 0.5  # mixed_quartic's
    b = [2 / math.sqrt(d)] * d

    def z_of(x):
        return [sum(Q[i][k] * x[k] for k in range(d)) for i in range(d)]

    def grad_W(x):
        return [zi + zi**3 for zi in z_of(x)]

    def input_matrix(x, rho, be):
        return be.matrix([[sum(Q[i][k] * b[i] for i in range(d))] for k in range(d)])

    def control_min(s, a, be):
        """The actuator's min_u r u² + s u (clip) or −2ra² ln cosh(s/(2ra)) (tanh), in the namespace be."""
        if saturation == "tanh":
            # ln cosh z, finite for every z and smooth at 0 to every order (a form through |z| there
            # has CasADi's Hessian at z = 0 wrong, and with it the linearisation's LQR): ln cosh of z
            # clamped to ±30, plus the linear growth beyond
            z = s / (2 * r * a)
            zc = 0.5 * (be.abs(z + 30) - be.abs(z - 30))
            return -2 * r * a**2 * (be.log(be.cosh(zc)) + be.abs(z) - be.abs(zc))
        v = -s / (2 * r)
        u = 0.5 * (be.abs(v + a) - be.abs(v - a))  # clip(v, −a, a)
        return r * u * u + s * u

    def state_cost(x, rho, be):
        w = grad_W(x)
        s = sum(b[i] * w[i] for i in range(d)) / rho[0]
        return kappa / rho[0] * sum(wi**2 for wi in w) - control_min(s, rho[0], be)

    def control_limit(rho, be):
        return be.vector([rho[0]])

    def design_cost(rho, be):
        return rho[0]

    return dataclasses.replace(  # mixed_quartic's drift and V*; its input, cost and bound here
        mixed_quartic.problem(d, w_p),
        name="saturated_quartic",
        input_matrix=input_matrix,
        state_cost=state_cost,
        control_weight=[[r]],
        control_limit=control_limit,
        saturation=saturation,
        rho0=[1.0],
        rho_lower=[0.3],
        rho_upper=[10.0],
        rho_names=("u_max",),
        design_cost=design_cost,
        params=dict(d=d, saturation=saturation, r=r, w_p=w_p),
        description=f"Actuator sizing in {d} states with a known quartic V* = W(Qx)/ρ and |u| ≤ ρ ({saturation})",
    )
