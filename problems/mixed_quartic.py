"""A nonlinear regulator in any dimension d whose value function is quartic, coupled and known.

Converse-HJB construction (as Nevistić & Primbs 1996; see ``problems/nevistic_primbs.py``) with
a value function that is *not* quadratic and *not* separable. Let Q be the orthonormal DCT-II
matrix (dense: it mixes every coordinate into every other), z = Qx and

    W(z) = Σ_i ( z_i²/2 + z_i⁴/4 ),   ∇W(z)_i = z_i + z_i³.

With S the skew-symmetric chain S_{i,i+1} = 1 = −S_{i+1,i}, κ = 1/2 and b = (2/√d)(1, …, 1):

    ẋ = Qᵀ (S − κ I) ∇W(Qx) + ρ Qᵀ b u,
    L̂(x; ρ) = ¼ (bᵀ∇W)² + (κ/ρ) |∇W|²,   R = 1,   V(0) = 0,

on 𝕏 = [−1, 1]^d with ω uniform. Substituting V = W(Qx)/ρ into 0 = L̂ + ∂Vᵀf − ¼ |gᵀ∂V|²:
∂Vᵀf = −κ|∇W|²/ρ (the skew part drops out) and ¼|gᵀ∂V|² = ¼(bᵀ∇W)², so

    V*(ρ, x) = W(Qx)/ρ,   u* = −½ bᵀ∇W(Qx),

for every ρ > 0; L̂ ≥ 0 and V* is a Lyapunov function of the closed loop. V* is a polynomial
of degree 4 with every monomial of degrees 2 and 4 present, so the LQR of the linearisation
(V ≈ |x|²/(2ρ)) is not exact, and a separable ansatz cannot represent it. With J_p = ρ,

    ∫ωV* = C/ρ,   C = d/4 − (1/30) Σ_ik Q_ik⁴,   ρ* = (C/w_p)^{1/2},   J* = 2 (w_p C)^{1/2},

using E[z_i²] = 1/3 and E[z_i⁴] = 1/3 − (2/15) Σ_k Q_ik⁴ for x uniform on the cube. The default
w_p = d/8 puts ρ* near √2 for every d.
"""

import math

import numpy as np

from codesign import Box, Problem


def mixing_matrix(d: int) -> np.ndarray:
    """The orthonormal DCT-II matrix Q (d × d)."""
    i, k = np.meshgrid(np.arange(d), np.arange(d), indexing="ij")
    Q = np.sqrt(2.0 / d) * np.cos(np.pi * (2 * k + 1) * i / (2 * d))
    Q[0] /= np.sqrt(2.0)
    return Q


def constant(d: int) -> float:
    """C in ∫ωV* = C/ρ."""
    return d / 4 - np.sum(mixing_matrix(d) ** 4) / 30


def optimum(d: int = 6, w_p: float | None = None) -> tuple[float, float]:
    """The exact optimal design and objective (ρ*, J*)."""
    w_p = d / 8 if w_p is None else w_p
    C = constant(d)
    return math.sqrt(C / w_p), 2 * math.sqrt(w_p * C)


def problem(d: int = 6, w_p: float | None = None) -> Problem:
    """Build the problem.

    Parameters
    ----------
    d
        State dimension (≥ 2).
    w_p
        Weight of the actuator cost J_p = ρ; default d/8. ρ* = (C/w_p)^{1/2} must lie in [0.2, 20].
    """
    d = int(d)
    if d < 2:
        raise ValueError(f"mixed_quartic: d must be at least 2, got {d}")
    w_p = d / 8 if w_p is None else float(w_p)
    rho_star = optimum(d, w_p)[0] if w_p > 0 else math.inf
    if not 0.2 <= rho_star <= 20:
        raise ValueError(f"mixed_quartic: w_p = {w_p} puts rho* = {rho_star:.3g} outside the bounds [0.2, 20]")
    Q = mixing_matrix(d).tolist()
    kappa = 0.5
    b = [2 / math.sqrt(d)] * d

    def grad_W(x):
        z = [sum(Q[i][k] * x[k] for k in range(d)) for i in range(d)]
        return [zi + zi**3 for zi in z]

    def drift(x, rho, be):
        w = grad_W(x)
        y = [(w[i + 1] if i + 1 < d else 0) - (w[i - 1] if i > 0 else 0) - kappa * w[i] for i in range(d)]  # (S − κ) ∇W
        return be.vector([sum(Q[i][k] * y[i] for i in range(d)) for k in range(d)])  # Qᵀ y

    def input_matrix(x, rho, be):
        return be.matrix([[rho[0] * sum(Q[i][k] * b[i] for i in range(d))] for k in range(d)])

    def state_cost(x, rho, be):
        w = grad_W(x)
        bw = sum(b[i] * w[i] for i in range(d))
        return 0.25 * bw**2 + kappa / rho[0] * sum(wi**2 for wi in w)

    def exact_value(x, rho, be):
        z = [sum(Q[i][k] * x[k] for k in range(d)) for i in range(d)]
        return sum(zi**2 / 2 + zi**4 / 4 for zi in z) / rho[0]

    def design_cost(rho, be):
        return rho[0]

    return Problem(
        name="mixed_quartic",
        n=d,
        m=1,
        domain=Box((-1.0,) * d, (1.0,) * d),
        drift=drift,
        input_matrix=input_matrix,
        state_cost=state_cost,
        control_weight=[[1.0]],
        rho0=[1.0],
        rho_lower=[0.2],
        rho_upper=[20.0],
        rho_names=("gain",),
        design_cost=design_cost,
        exact_value=exact_value,
        w_p=w_p,
        w_c=1.0,
        params=dict(d=d, w_p=w_p),
        description=f"Nonlinear regulator in {d} states with a coupled quartic value function V* = W(Qx)/ρ",
    )
