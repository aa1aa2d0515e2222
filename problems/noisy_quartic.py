"""A stochastic exit-time problem in any dimension d whose value function is quartic and known.

A converse-HJB construction with noise, a discount and an exit cost (the stochastic sibling of
``problems/mixed_quartic.py``). On the ball 𝕏 = {|x| < r} let

    W(x) = |x|²/2 + |x|⁴/4,   ∇W = (1 + |x|²) x,   ΔW = d + (d + 2)|x|²,

S the skew-symmetric chain S_{i,i+1} = 1 = −S_{i+1,i}, κ = 1/2, b = (2/√d)(1, …, 1), and

    dX = [(S − κI) ∇W(X) + ρ b u] dt + s dW,    R = 1,   discount γ,
    L̂(x; ρ) = (γ(W + c₀) + κ|∇W|² − ½ s² ΔW)/ρ + ¼ (bᵀ∇W)²,   c₀ = s² d / (2γ),
    M(x; ρ) = (W(r) + c₀)/ρ on the sphere |x| = r.

Substituting V = (W + c₀)/ρ into the discounted HJB
0 = −γV + L̂ + ∂Vᵀf − ¼|gᵀ∂V|² + ½ s² ΔV: ∂Vᵀf = −κ|∇W|²/ρ (the skew part drops out),
¼|gᵀ∂V|² = ¼(bᵀ∇W)², ½ s² ΔV = ½ s² ΔW/ρ, so it holds, and V = M on the sphere: by the
verification theorem (a bounded domain, γ > 0)

    V*(ρ, x) = (W(x) + c₀)/ρ,   u* = −½ bᵀ∇W(x),

for every ρ > 0. c₀ makes L̂(0) = 0, and L̂ ≥ 0 on 𝕏 wherever γ/2 + κ ≥ ½ s²(d + 2); the
default s² = (γ/2 + κ)/(d + 2) keeps half of that margin. V* − M = −(r² − |x|²)(½ + (|x|² +
r²)/4)/ρ is the bubble r² − |x|² times a quadratic, so Galerkin's degree-4 basis on the ball
holds it exactly; the problem is polynomial, so its integrals are exact too. With J_p = ρ and ω
uniform on 𝕏 (E|x|² = d r²/(d + 2), E|x|⁴ = d r⁴/(d + 4)),

    ∫ωV* = C/ρ,   C = ½ d r²/(d + 2) + ¼ d r⁴/(d + 4) + c₀,   ρ* = (C/w_p)^{1/2},   J* = 2 (w_p C)^{1/2}.

The default w_p = C/2 puts ρ* at √2 for every d.
"""

import math

from codesign import Ball, Problem


def constants(d: int, radius: float = 1.0, noise: float | None = None, gamma: float = 0.5):
    """(s, c₀, C): the noise level, the value's constant and C in ∫ωV* = C/ρ."""
    kappa = 0.5
    s = math.sqrt((gamma / 2 + kappa) / (d + 2)) if noise is None else float(noise)
    c0 = s * s * d / (2 * gamma)
    r = float(radius)
    C = 0.5 * d * r**2 / (d + 2) + 0.25 * d * r**4 / (d + 4) + c0
    return s, c0, C


def optimum(d: int = 2, radius: float = 1.0, noise: float | None = None, gamma: float = 0.5,
            w_p: float | None = None) -> tuple[float, float]:
    """The exact optimal design and objective (ρ*, J*)."""
    C = constants(d, radius, noise, gamma)[2]
    w_p = C / 2 if w_p is None else w_p
    return math.sqrt(C / w_p), 2 * math.sqrt(w_p * C)


def problem(d: int = 2, radius: float = 1.0, noise: float | None = None, gamma: float = 0.5,
            w_p: float | None = None) -> Problem:
    """Build the problem.

    Parameters
    ----------
    d
        State dimension (≥ 2).
    radius
        Radius r of the ball 𝕏.
    noise
        The additive noise level s (default ((γ/2 + κ)/(d + 2))^{1/2}, which keeps L̂ ≥ 0).
    gamma
        Discount γ > 0.
    w_p
        Weight of the actuator cost J_p = ρ; default C/2 (ρ* = √2).
    """
    d = int(d)
    if d < 2:
        raise ValueError(f"noisy_quartic: d must be at least 2, got {d}")
    if not (gamma > 0 and radius > 0):
        raise ValueError(f"noisy_quartic: gamma and radius must be positive, got {gamma}, {radius}")
    kappa = 0.5
    s, c0, C = constants(d, radius, noise, gamma)
    if 0.5 * s * s * (d + 2) > gamma / 2 + kappa:
        raise ValueError(f"noisy_quartic: noise {s} makes L̂ negative near the origin; keep s² ≤ "
                         f"(γ/2 + κ)/(d + 2) · 2 = {(gamma + 2 * kappa) / (d + 2):.4g}")
    w_p = C / 2 if w_p is None else float(w_p)
    rho_star = optimum(d, radius, noise, gamma, w_p)[0] if w_p > 0 else math.inf
    if not 0.2 <= rho_star <= 20:
        raise ValueError(f"noisy_quartic: w_p = {w_p} puts rho* = {rho_star:.3g} outside the bounds [0.2, 20]")
    b = [2 / math.sqrt(d)] * d
    r = float(radius)
    W_r = r**2 / 2 + r**4 / 4

    def parts(x):
        xs = [x[i] for i in range(d)]
        q = sum(xi * xi for xi in xs)
        return q, [(1 + q) * xi for xi in xs]  # |x|², ∇W

    def drift(x, rho, be):
        w = parts(x)[1]
        return be.vector([(w[i + 1] if i + 1 < d else 0) - (w[i - 1] if i > 0 else 0) - kappa * w[i]
                          for i in range(d)])

    def input_matrix(x, rho, be):
        return be.matrix([[rho[0] * b[i]] for i in range(d)])

    def diffusion(x, rho, be):
        return be.matrix([[s if i == k else 0.0 for k in range(d)] for i in range(d)])

    def state_cost(x, rho, be):
        q, w = parts(x)
        W = q / 2 + q * q / 4
        grad2 = sum(wi * wi for wi in w)
        lap = d + (d + 2) * q
        bw = sum(b[i] * w[i] for i in range(d))
        return (gamma * (W + c0) + kappa * grad2 - 0.5 * s * s * lap) / rho[0] + 0.25 * bw * bw

    def terminal_cost(x, rho, be):
        return (W_r + c0) / rho[0] + 0 * x[0]

    def exact_value(x, rho, be):
        q = parts(x)[0]
        return (q / 2 + q * q / 4 + c0) / rho[0]

    def design_cost(rho, be):
        return rho[0]

    return Problem(
        name="noisy_quartic", n=d, m=1, domain=Ball(dim=d, radius=r), drift=drift, input_matrix=input_matrix,
        state_cost=state_cost, control_weight=[[1.0]], rho0=[1.0], rho_lower=[0.2], rho_upper=[20.0],
        rho_names=("gain",), diffusion=diffusion, terminal_cost=terminal_cost, discount=gamma,
        design_cost=design_cost, exact_value=exact_value, w_p=w_p, w_c=1.0,
        params=dict(d=d, radius=r, noise=noise, gamma=gamma, w_p=w_p),
        description=f"stochastic exit-time problem in {d} states with a quartic value V* = (W + c0)/ρ",
    )
