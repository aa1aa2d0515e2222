"""The value network V̂(ρ, x; θ) and an exact forward pass for its x-derivatives.

The network is an MLP on normalised inputs (ρ̃, x̃) with x̃ = (x − c)/s mapping the
domain to [−1, 1]ⁿ (or the unit ball) and ρ̃ mapping the design bounds to [−1, 1]
(paper Fig. 1: the PINN takes (ρ, x) and returns V̂). The output is
``value_scale · softplus(o)`` (paper §IV-A) or ``value_scale · o``.

:func:`ValueNetwork.derivatives` propagates, with plain tensor operations, the value,
its first derivatives along k directions d_j in x-space, and the weighted sum of second
derivatives Σ_j w_j d_jᵀ ∂²V̂ d_j through every layer at once ("forward Laplacian",
Li et al., Nat. Mach. Intell. 2024). With d_j the unit vectors it gives ∂ₓV̂; with
d_j the columns of σ and w_j = 1 it gives tr(σσᵀ ∂²V̂). It is exact, needs no double
backward, and is differentiable in θ by ordinary autograd. With shared directions on the
CPU the trainer routes it through the fused kernel of :mod:`codesign.hjb.fused` (the same
recursion and its adjoint in C++, blocked over the batch), which returns the same numbers.
"""

from __future__ import annotations

import torch
from torch import nn

from . import fused, quadratic_head

__all__ = ["ValueNetwork", "QUADRATIC_HEADS", "tile_designs"]

#: Heads whose output is an (n × n) matrix A_θ with V̂ = s‖A ξ‖² (plus the quartic terms).
QUADRATIC_HEADS = ("quadratic", "riccati")
#: The quartic terms' d_k start at this fraction of c_k's scale (their terms at its square).
QUARTIC_START = 1e-3


def tile_designs(designs, count: int):
    """``count`` rows that cycle through the rows of ``designs``: row i is designs[i % U]."""
    reps = -(-count // designs.shape[0])
    return designs.repeat(reps, 1)[:count]


class ValueNetwork(nn.Module):
    """MLP V̂(ρ, x; θ) with input normalisation and a positive (softplus) or linear output.

    Parameters
    ----------
    n_in
        Dimension of the (augmented) state x.
    l
        Dimension of ρ.
    hidden
        Widths of the hidden layers.
    x_center, x_scale
        x̃ = (x − x_center) / x_scale, each of length n_in.
    rho_center, rho_scale
        ρ̃ = (ρ − rho_center) / rho_scale, each of length l.
    value_scale
        Output scale (a typical size of V).
    output
        ``softplus``, ``linear`` or ``quadratic``. The quadratic head, for regulators,
        is V̂ = value_scale · ‖A_θ(ρ, x̃) ξ‖² with ξ = x_phys / x_scale and A_θ an (n_quad × n_quad)
        matrix output: V̂ ≥ 0, V̂(0) = 0 and ∂V̂(0) = 0 hold exactly, and the Hessian at 0,
        2AᵀA, can be any positive semidefinite matrix (the Riccati solution of the
        linearisation is the exact one).
        ``riccati``, for deterministic regulators whose linearisation has an LQR, is the
        quadratic head with its Hessian at 0 fixed to the Riccati solution P(ρ) of the
        linearisation, which is exact for the HJB's value (Lukes 1969):
        V̂ = value_scale · ‖(Lᵀ(ρ) + N_θ(ρ, x̃) − N_θ(ρ, x̃₀))ξ‖², x̃₀ the point x = 0 and
        s·LLᵀ = P in ξ-coordinates. V̂ − xᵀP(ρ)x = O(‖x‖³), so the network learns only what the
        linearisation misses; its last layer starts at zero (V̂ = the LQR value). Lᵀ(ρ) is
        the first-order expansion about ``riccati_rho`` set by :meth:`set_riccati` (exact
        there, with the exact ∂/∂ρ).
        ``ball_bubble``, for exit-time problems on a ball, returns the correction
        C = value_scale · (1 − ‖ξ‖²) · o with ξ = (x_phys − center)/R, which vanishes on the
        sphere; the caller adds the Dirichlet data M, so V̂ = M + C meets V = M exactly.
    n_quad
        Physical state dimension, for the quadratic and bubble heads.
    quartic
        K quartic terms added to the quadratic heads, V̂ += value_scale·‖t‖² with
        t_k = μ_k (c_kᵀξ)(d_kᵀξ), μ = 1 + K more trunk outputs (:mod:`.quadratic_head`); d_k
        starts at :data:`QUARTIC_START` of c_k's scale. 0: none.
    rank
        The quadratic heads' correction: 0 for the full (q × q) matrix of trunk outputs, r > 0
        for U diag(f) Vᵀ with r trunk outputs f and U, V learned (q × r).
    """

    def __init__(self, n_in: int, l: int, hidden=(64, 64, 64), *, x_center, x_scale, rho_center, rho_scale,
                 value_scale: float = 1.0, output: str = "softplus", n_quad: int = 0, quartic: int = 0,
                 rank: int = 0):
        super().__init__()
        if (quartic or rank) and output not in QUADRATIC_HEADS:
            raise ValueError(f"ValueNetwork: quartic terms and a low-rank correction belong to the quadratic heads, "
                             f"not {output!r}")
        self.n_in, self.l, self.output, self.n_quad, self.quartic = n_in, l, output, n_quad, int(quartic)
        self.rank = int(rank)
        #: run :meth:`derivatives` with shared directions through the fused CPU kernel
        #: (codesign.hjb.fused) where it applies; set by the PINN solver's ``fused`` option
        self.fused = False
        outputs = quadratic_head.correction_outputs(n_quad, self.rank) + self.quartic
        widths = [l + n_in, *hidden, outputs if output in QUADRATIC_HEADS else 1]
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:]))
        dt = torch.get_default_dtype()
        if self.rank:  # U and V of the low-rank correction U diag(f) Vᵀ
            self.rank_left = nn.Parameter(torch.randn(n_quad, self.rank, dtype=dt) / n_quad ** 0.5)
            self.rank_right = nn.Parameter(torch.randn(n_quad, self.rank, dtype=dt) / n_quad ** 0.5)
        if self.quartic:  # c_k and d_k of the quartic terms; d_k starts small, so V̂ starts near the quadratic head's
            self.quartic_left = nn.Parameter(torch.randn(self.quartic, n_quad, dtype=dt) / n_quad ** 0.5)
            self.quartic_right = nn.Parameter(QUARTIC_START * torch.randn(self.quartic, n_quad, dtype=dt) / n_quad ** 0.5)
        if output == "riccati":
            with torch.no_grad():
                self.layers[-1].weight.zero_()
                self.layers[-1].bias.zero_()
            self.register_buffer("riccati_rho", torch.zeros(l, dtype=dt))
            self.register_buffer("riccati_lt", torch.zeros(n_quad, n_quad, dtype=dt))
            self.register_buffer("riccati_dlt", torch.zeros(l, n_quad, n_quad, dtype=dt))
        self.register_buffer("x_center", torch.as_tensor(x_center, dtype=torch.get_default_dtype()))
        self.register_buffer("x_scale", torch.as_tensor(x_scale, dtype=torch.get_default_dtype()))
        self.register_buffer("rho_center", torch.as_tensor(rho_center, dtype=torch.get_default_dtype()))
        self.register_buffer("rho_scale", torch.as_tensor(rho_scale, dtype=torch.get_default_dtype()))
        self.register_buffer("value_scale", torch.as_tensor(float(value_scale), dtype=torch.get_default_dtype()))

    def config(self) -> dict:
        """Constructor arguments, to rebuild the network from a saved state dict."""
        return {"n_in": self.n_in, "l": self.l, "hidden": [layer.out_features for layer in self.layers[:-1]],
                "quartic": self.quartic, "rank": self.rank, "x_center": self.x_center.tolist(), "x_scale": self.x_scale.tolist(),
                "rho_center": self.rho_center.tolist(), "rho_scale": self.rho_scale.tolist(),
                "value_scale": float(self.value_scale), "output": self.output, "n_quad": self.n_quad}

    @classmethod
    def from_config(cls, cfg: dict) -> "ValueNetwork":
        cfg = dict(cfg)
        return cls(cfg.pop("n_in"), cfg.pop("l"), tuple(cfg.pop("hidden")), **cfg)

    @property
    def meets_boundary_exactly(self) -> bool:
        """Whether the head satisfies the boundary condition by construction (V(0) = 0 for the
        quadratic heads, V = M on the sphere for the bubble), so no boundary loss is needed."""
        return self.output in (*QUADRATIC_HEADS, "ball_bubble")

    def set_riccati(self, rho, lt, dlt) -> None:
        """Fix the Riccati head's Hessian at 0 about the design ``rho``: Lᵀ(ρ') = lt + Σ_k (ρ' − ρ)_k dlt_k,
        with s·LLᵀ = D P D (D = diag(x_scale)) and dlt its ρ-derivatives (l, n, n)."""
        with torch.no_grad():
            self.riccati_rho.copy_(torch.as_tensor(rho))
            self.riccati_lt.copy_(torch.as_tensor(lt))
            self.riccati_dlt.copy_(torch.as_tensor(dlt))

    def _inputs(self, rho, x):
        rho = rho.expand(x.shape[0], -1) if rho.ndim == 1 or rho.shape[0] == 1 else rho
        return torch.cat([(rho - self.rho_center) / self.rho_scale, (x - self.x_center) / self.x_scale], dim=1)

    def _trunk(self, z):
        *hidden, last = self.layers  # unpacked: slicing a ModuleList builds a new one on every call
        for layer in hidden:
            z = torch.tanh(layer(z))
        return last(z)

    def _trunk_at_origin(self, rho, x, designs):
        """The trunk's output at x = 0 (N, U or 1 rows, as ``rho`` and ``designs`` ask): a separate
        pass with no path to x, so that ∂ₓV̂ does not differentiate through it."""
        if rho.ndim == 1 or rho.shape[0] == 1:  # one design for every point: one row
            return self._trunk(self._inputs(rho.reshape(1, -1), x.new_zeros(1, self.n_in)))
        if designs is not None:  # U designs tiled over the N points: U rows
            return tile_designs(self._trunk(self._inputs(designs, x.new_zeros(designs.shape[0], self.n_in))),
                                x.shape[0])
        return self._trunk(self._inputs(rho, x.new_zeros(x.shape[0], self.n_in)))

    def _riccati_hessian_root(self, rho):
        """Lᵀ(ρ) = lt + Σ_k (ρ − ρ₀)_k dlt_k, the Riccati head's fixed part (:meth:`set_riccati`)."""
        return self.riccati_lt + torch.tensordot(rho - self.riccati_rho, self.riccati_dlt, dims=1)

    def forward(self, rho, x, designs=None):
        """V̂ at (ρ, x): ρ of shape (l,) or (N, l), x of shape (N, n_in); returns (N,).

        ``designs`` (U, l), optional: the distinct rows of a per-point ρ that tiles them (row i
        is ``designs[i % U]``, :func:`tile_designs`); the Riccati head's pass at x = 0 then runs
        on these U rows instead of N."""
        o = self._trunk(self._inputs(rho, x))
        if self.output in QUADRATIC_HEADS:
            return self.value_scale * quadratic_head.quadratic_value(self, o, rho, x, designs)
        o = o.squeeze(-1)
        if self.output == "softplus":
            return self.value_scale * nn.functional.softplus(o)
        if self.output == "ball_bubble":
            xi = (x[:, : self.n_quad] - self.x_center[: self.n_quad]) / self.x_scale[: self.n_quad]
            return self.value_scale * (1 - (xi * xi).sum(1)) * o
        return self.value_scale * o

    def value_and_gradient(self, rho, x, designs=None):
        """V̂ (N,) and ∂ₓV̂ (N, n_in) in one pass of the fused kernel (first derivatives along the
        coordinate axes, differentiable in θ by the kernel's own backward), for every head; the
        deterministic residual needs nothing more, and this costs about half the double
        backward through torch. ``designs`` as in :meth:`forward`. Needs the fused kernel
        (:func:`fused.applies`)."""
        z0 = self._inputs(rho, x)
        N, n = x.shape
        dx = torch.diag(1.0 / self.x_scale)  # the axes, in normalised input coordinates
        o, Do, _ = fused.trunk(self, z0, dx, None)
        vs = self.value_scale
        if self.output in QUADRATIC_HEADS:
            V, DV = quadratic_head.value_and_gradient(self, o, Do, rho, x, designs)
            return vs * V, vs * DV
        if self.output == "softplus":
            return vs * nn.functional.softplus(o), vs * torch.sigmoid(o).unsqueeze(1) * Do
        if self.output == "ball_bubble":
            raise NotImplementedError("value_and_gradient: the ball_bubble head goes through derivatives()")
        return vs * o, vs * Do

    def value_and_input_gradient(self, rho, x, designs=None):
        """V̂ (N,) and ∂ₓV̂ (N, n_in) by one reverse pass written out (no autograd graph), for
        every head: a vector-Jacobian product through the trunk, from the head's ∂V̂/∂o. The
        closed-loop simulations call it once per step; it costs about 0.7 of autograd's
        forward and backward. ``designs`` as in :meth:`forward`."""
        z = self._inputs(rho, x)
        hs = []
        *hidden, last = self.layers
        for layer in hidden:
            z = torch.tanh(nn.functional.linear(z, layer.weight, layer.bias))
            hs.append(z)
        o = nn.functional.linear(z, last.weight, last.bias)
        vs, N = self.value_scale, x.shape[0]
        direct = None  # ∂V̂/∂x through the head's own use of x (N, n_quad)
        if self.output in QUADRATIC_HEADS:
            q = self.n_quad
            V, dVdo, direct = quadratic_head.reverse_parts(self, o, rho, x, designs)
            V, dVdo, direct = vs * V, vs * dVdo, vs * direct
        else:
            o = o.squeeze(-1)
            if self.output == "softplus":
                V, dVdo = vs * nn.functional.softplus(o), vs * torch.sigmoid(o)
            elif self.output == "ball_bubble":
                q = self.n_quad
                xi = (x[:, :q] - self.x_center[:q]) / self.x_scale[:q]
                B = 1 - (xi * xi).sum(1)
                V, dVdo = vs * B * o, vs * B
                direct = -(2 * vs) * o.unsqueeze(1) * xi / self.x_scale[:q]
            else:
                V, dVdo = vs * o, vs.expand(N)
            dVdo = dVdo.unsqueeze(1)
        d = dVdo @ last.weight
        for layer, h in zip(reversed(hidden), reversed(hs)):
            d = (d * (1 - h * h)) @ layer.weight
        grad = d[:, self.l:] / self.x_scale
        if direct is not None:
            grad = torch.cat([grad[:, :q] + direct, grad[:, q:]], dim=1)
        return V, grad

    def derivatives(self, rho, x, directions, weights=None):
        """V̂, its derivatives along ``directions`` and a weighted sum of second derivatives.

        Parameters
        ----------
        rho, x
            As in :meth:`forward`.
        directions
            (k, n_in) shared or (N, k, n_in) per-point directions d_j in x-space.
        weights
            None (no second derivatives), a float (the same w for every direction), or
            (k,) / (N, k) weights w_j.

        Returns
        -------
        V (N,), D (N, k) with D_j = d_jᵀ ∂ₓV̂, and Lap (N,) = Σ_j w_j d_jᵀ ∂²ₓV̂ d_j (zeros if
        weights is None).
        """
        if self.output in QUADRATIC_HEADS:
            raise NotImplementedError("the forward derivative pass supports the softplus and linear heads")
        z0 = self._inputs(rho, x)
        N = z0.shape[0]
        shared = directions.ndim == 2  # the same directions at every point (e.g. the coordinate axes)
        dx = directions / self.x_scale  # derivatives of the normalised input (ρ̃ does not move)
        second = weights is not None
        scalar_w = second and not torch.is_tensor(weights)
        w = None
        if second and not scalar_w:
            w = weights if weights.ndim == 2 else weights.unsqueeze(0).expand(N, -1)
        elif second:
            w = weights

        def wsum(A):  # Σ_j w_j A_j over the direction axis 1 of (N, k, ...)
            return w * A.sum(1) if scalar_w else torch.einsum("nk,nk...->n...", w, A)

        # Layer by layer, with h = tanh(a) and s = 1 − h²:
        #   ∂_j h = s ⊙ ∂_j a,   Σ_j w_j ∂_j² h = s ⊙ (Σ_j w_j ∂_j² a − 2 h ⊙ Σ_j w_j (∂_j a)²).
        # The input is affine in x, so ∂_j z0 = dx_j and ∂_j² z0 = 0. With shared directions
        # the first layer's ∂_j a = A_j is the same at every point: the (N, k, H) tensor
        # s ⊙ A is never formed, and the next layer's ∂_j a = (s ⊙ A_j) W becomes one matmul
        # s @ M with M[p, (j, q)] = A_jp W_pq. The last hidden layer's ∂_j h is contracted
        # with the output weights directly.
        if self.fused and shared and fused.applies(self, z0, dx, weights):
            o, Do, Lo = fused.trunk(self, z0, dx, weights if second else None)
        else:
            o, Do, Lo = self._trunk_derivatives(z0, dx, shared, second, scalar_w, w if second else None, wsum)
        return self._head_derivatives(o, Do, Lo, z0, dx, shared, second, wsum)

    def _trunk_derivatives(self, z0, dx, shared, second, scalar_w, w, wsum):
        """The tanh trunk's output o (N,), its directional derivatives Do (N, k) and, with
        ``second``, the weighted sum of second derivatives Lo (N,), in eager torch
        (:meth:`derivatives` explains the recursion)."""
        N, k = z0.shape[0], dx.shape[-2]
        *hidden, last = self.layers
        first = hidden[0]
        h = torch.tanh(torch.addmm(first.bias, z0, first.weight.t()))
        s = 1 - h * h
        A = dx @ first.weight[:, self.l:].t()  # (k, H) shared, or (N, k, H)
        L = None
        if second:
            if not shared:
                q2 = wsum(A * A)
            else:
                q2 = w * (A * A).sum(0) if scalar_w else w @ (A * A)
            L = -2 * s * h * q2
        Da = A  # ∂_j a of the current layer; ∂_j h = s ⊙ Da
        factored = shared
        for layer in hidden[1:]:
            Wt = layer.weight.t()
            if factored:
                M = (Da.t().unsqueeze(2) * Wt.unsqueeze(1)).reshape(Wt.shape[0], -1)  # (H_in, k·H_out)
                Da_next = (s @ M).view(N, k, -1)
                factored = False
            else:
                Da_next = ((s.unsqueeze(1) * Da).reshape(N * k, -1) @ Wt).view(N, k, -1)
            h_next = torch.tanh(torch.addmm(layer.bias, h, Wt))
            s_next = 1 - h_next * h_next
            if second:
                L = s_next * (L @ Wt - 2 * h_next * wsum(Da_next * Da_next))
            Da, h, s = Da_next, h_next, s_next
        w_out = last.weight[0]
        o = torch.addmv(last.bias, h, w_out)
        sw = s * w_out
        Do = sw @ Da.t() if factored else torch.bmm(Da, sw.unsqueeze(2)).squeeze(2)  # (N, k)
        Lo = L @ w_out if second else None
        return o, Do, Lo

    def _head_derivatives(self, o, Do, Lo, z0, dx, shared, second, wsum):
        """V̂, its directional derivatives and its weighted Laplacian through the output head."""
        N = z0.shape[0]
        if self.output == "softplus":
            sig = torch.sigmoid(o)
            V = self.value_scale * nn.functional.softplus(o)
            DV = self.value_scale * sig.unsqueeze(1) * Do
            LV = self.value_scale * (sig * Lo + sig * (1 - sig) * wsum(Do * Do)) if second else V.new_zeros(N)
        elif self.output == "ball_bubble":
            q = self.n_quad
            xi = z0[:, self.l:self.l + q]  # (x − c)/R, physical part
            dxi = dx[..., :q]              # directions in ξ
            B = 1 - (xi * xi).sum(1)
            if shared:
                dB = -2 * xi @ dxi.t()
                d2B = (-2 * (dxi * dxi).sum(1)).expand(N, -1)
            else:
                dB = -2 * torch.einsum("ni,nki->nk", xi, dxi)
                d2B = -2 * (dxi * dxi).sum(2)
            vs = self.value_scale
            V = vs * B * o
            DV = vs * (dB * o.unsqueeze(1) + B.unsqueeze(1) * Do)
            LV = vs * (wsum(d2B) * o + 2 * wsum(dB * Do) + B * Lo) if second else V.new_zeros(N)
        else:
            V, DV = self.value_scale * o, self.value_scale * Do
            LV = self.value_scale * Lo if second else V.new_zeros(N)
        return V, DV, LV
