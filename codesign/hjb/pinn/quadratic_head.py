"""The quadratic heads' algebra: V̂ = value_scale · (‖y‖² + ‖t‖²) from the trunk's output o.

y = B(ρ, x) ξ is the quadratic part, ξ = x/s the state in the network's units:

* full correction: B = O(x), the trunk's first q² outputs as a (q × q) matrix (``quadratic``),
  or B = Lᵀ(ρ) + O(x) − O(0) (``riccati``: the Hessian at 0 is the Riccati solution's);
* low-rank correction (``rank`` r > 0): B = U diag(f(x)) Vᵀ, or Lᵀ(ρ) + U diag(f(x) − f(0)) Vᵀ,
  f the trunk's first r outputs and U, V learned (q × r). Its last layer has H·r weights where
  the full one has H·q², so the pass costs O(q·r) per point instead of O(q²·H).

t are the quartic terms t_k = μ_k (c_kᵀξ)(d_kᵀξ), μ = 1 + the trunk's next K outputs, c_k and d_k
learned: a sum of squares of products of two linear forms, the next even order of the value's
expansion about the origin (Lukes 1969), which a tanh trunk builds only slowly in many states.
Both keep V̂ ≥ 0, V̂(0) = 0 and ∂V̂(0) = 0; t = O(‖x‖²), so the Hessian at 0 is y's alone.

Each function returns the unscaled parts; :class:`~.network.ValueNetwork` multiplies by
value_scale.
"""

from __future__ import annotations

import torch

__all__ = ["correction_outputs", "quadratic_value", "value_and_gradient", "reverse_parts"]


def correction_outputs(q: int, rank: int) -> int:
    """The trunk outputs that carry the quadratic part's correction."""
    return rank if rank else q * q


def _origin(net, rho, x, designs):
    """The trunk's correction outputs at x = 0 (N or 1 rows), by a pass with no path to x."""
    return net._trunk_at_origin(rho, x, designs)[:, : correction_outputs(net.n_quad, net.rank)]


def _base(net, rho, designs):
    """The Riccati head's Lᵀ(ρ): (q, q) where every point has one design, (U, q, q) at the U
    ``designs`` that tile the points, else (N, q, q) (one per point)."""
    if rho.ndim == 1 or rho.shape[0] == 1:
        return net._riccati_hessian_root(rho.reshape(-1))
    return net._riccati_hessian_root(rho if designs is None else designs)


def _times(A, v, transpose: bool = False):
    """Row i of v (N, q) times A (q, q), A[i % U] (U, q, q: tiled designs) or A[i] (N, q, q), or
    times Aᵀ with ``transpose``: one (q × q) matrix per design, never one per point where the
    points share a few designs (at d = 50, 30 000 points would hold 75 million entries)."""
    if A.ndim == 2:
        return v @ (A if transpose else A.t())
    eq = "ujk,ruj->ruk" if transpose else "ukj,ruj->ruk"
    N, U = v.shape[0], A.shape[0]
    if U == N:
        return torch.einsum(eq, A, v.unsqueeze(0)).squeeze(0)
    R = -(-N // U)
    padded = torch.cat([v, v.new_zeros(R * U - N, v.shape[1])]) if R * U > N else v
    return torch.einsum(eq, A, padded.view(R, U, -1)).reshape(R * U, -1)[:N]


def _parts(net, o, rho, x, designs):
    """ξ, y and what the derivatives need: the full B (N, q, q), or Lᵀ (None, or as
    :func:`_base`), φ = f(x) (− f(0)) and w = Vᵀξ for the low-rank correction."""
    q, r = net.n_quad, net.rank
    xi = x[:, :q] / net.x_scale[:q]
    base = _base(net, rho, designs) if net.output == "riccati" else None
    if not r:
        B = o[:, : q * q].reshape(-1, q, q)
        if base is not None:
            if base.ndim == 3 and base.shape[0] != B.shape[0]:  # U designs tiled over the points
                base = base.repeat(-(-B.shape[0] // base.shape[0]), 1, 1)[: B.shape[0]]
            B = base + (B - _origin(net, rho, x, designs).reshape(-1, q, q))
        return xi, torch.einsum("nkj,nj->nk", B, xi), {"B": B}
    phi = o[:, :r] - _origin(net, rho, x, designs) if base is not None else o[:, :r]
    w = xi @ net.rank_right
    y = (phi * w) @ net.rank_left.t()
    if base is not None:  # Lᵀξ
        y = y + _times(base, xi)
    return xi, y, {"base": base, "phi": phi, "w": w}


def _quartic(net, o, xi):
    """t (N, K), μ, a = Cξ, b = Dξ."""
    mu = 1 + o[:, correction_outputs(net.n_quad, net.rank):]
    a, b = xi @ net.quartic_left.t(), xi @ net.quartic_right.t()
    return mu * a * b, mu, a, b


def quadratic_value(net, o, rho, x, designs):
    """‖y‖² + ‖t‖² (N,)."""
    xi, y, _ = _parts(net, o, rho, x, designs)
    V = (y * y).sum(1)
    if net.quartic:
        t = _quartic(net, o, xi)[0]
        V = V + (t * t).sum(1)
    return V


def value_and_gradient(net, o, Do, rho, x, designs):
    """‖y‖² + ‖t‖² and its x-gradient (N, n), from the trunk's output o and its derivatives Do
    (N, n, outputs) along the axes: the chain rule through :func:`reverse_parts`'s
    ∂V/∂o, contracted with Do, plus the head's own use of ξ."""
    V, dVdo, direct = reverse_parts(net, o, rho, x, designs)
    DV = torch.einsum("nao,no->na", Do, dVdo)
    return V, torch.cat([DV[:, : net.n_quad] + direct, DV[:, net.n_quad:]], 1)


def reverse_parts(net, o, rho, x, designs):
    """‖y‖² + ‖t‖², its derivative in the trunk's outputs (N, outputs) and its derivative through
    the head's own use of ξ, in x (N, q): the start of a reverse pass through the trunk."""
    q, r = net.n_quad, net.rank
    s = net.x_scale[:q]
    xi, y, p = _parts(net, o, rho, x, designs)
    V = (y * y).sum(1)
    if not r:
        dVdo = 2 * (y.unsqueeze(2) * xi.unsqueeze(1)).reshape(-1, q * q)
        direct = 2 * torch.einsum("nkj,nk->nj", p["B"], y)
    else:
        Uty = y @ net.rank_left
        dVdo = 2 * Uty * p["w"]
        direct = 2 * (Uty * p["phi"]) @ net.rank_right.t()
        if p["base"] is not None:  # L y
            direct = direct + 2 * _times(p["base"], y, transpose=True)
    if net.quartic:
        t, mu, a, b = _quartic(net, o, xi)
        V = V + (t * t).sum(1)
        dVdo = torch.cat([dVdo, 2 * t * a * b], 1)
        direct = direct + 2 * ((t * mu * b) @ net.quartic_left + (t * mu * a) @ net.quartic_right)
    return V, dVdo, direct / s
