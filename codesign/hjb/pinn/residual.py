"""The PINN's HJB residual on a batch: the two formulations, as functions of a trainer's batch.

* policy iteration (``u`` given): the generalised HJB of a fixed policy,
  F = ½ tr(σσᵀ ∂²V̂) + (f + g u)ᵀ ∂V̂ + L̂ + uᵀRu − γ V̂ (Beard's successive approximation);
* the HJB itself (``u`` None), with the minimising control substituted (paper eq. (14)),
  F = ½ tr(σσᵀ ∂²V̂) + fᵀ∂V̂ − ¼ ∂V̂ᵀ g R⁻¹ gᵀ ∂V̂ + L̂ − γ V̂;
  with bounded inputs the control terms are the actuator's W(u) and min_u W(u) + uᵀgᵀ∂V̂.

The diffusion term comes from the exact forward pass (along the coordinate axes for an
isotropic σ, else along the axes and σ's columns) or from an unbiased estimate in two
independent groups, whose two residual estimates multiply to an unbiased F²: k of σ's w
columns drawn without replacement and weighted w/k (``sampled``, SDGD's sampled dimensions:
Hu, Shukla, Karniadakis & Kawaguchi, Neural Networks 2024; for an isotropic σ they are k
coordinate axes shared by the batch, which the fused kernel runs), or k Rademacher probes σv
weighted 1/k (``hutchinson``). For an isotropic σ the sampled estimate is exact where the
Hessian's diagonal is constant; Hutchinson's where it is diagonal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Optional

from ...problem.sparse_input import SparseInput, apply, apply_transpose

__all__ = ["Batch", "batch_residual", "residual_from", "terminal_derivatives"]


@dataclass(frozen=True)
class Batch:
    """Interior samples and everything about them that θ does not change, reused for
    ``resample_every`` epochs.

    X (N, n_aug), ρ_i (N, l), f (N, n), g (N, n, m) or its nonzeros
    (:class:`~codesign.problem.sparse_input.SparseInput`), L̂ (N,); σ (N, n_aug, w) where it is
    not isotropic; M with its derivatives (the bubble head); u (N, m) the frozen policy's
    control (policy iteration); ``designs`` the distinct rows of ρ_i where they tile the batch
    (the Riccati head). ``epoch`` and ``policy_round`` say when it was drawn.
    """

    epoch: int
    policy_round: int
    X: Any
    rho: Any
    f: Any
    g: Any
    L: Any
    sigma: Any = None
    u: Any = None
    M: Optional[tuple] = None
    designs: Any = None  # (U, l) the distinct ρ_i, tiled over the points (the Riccati head)
    u_max: Any = None  # (N, m) the input bounds a(ρ_i) of a bounded problem

    def __getitem__(self, name: str):
        return getattr(self, name)

    def state(self) -> dict:
        """Plain values for a checkpoint."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["M"] = None if self.M is None else list(self.M)
        if isinstance(self.g, SparseInput):
            d["g"] = {"values": self.g.values, "rows": self.g.rows, "cols": self.g.cols, "n": self.g.n, "m": self.g.m}
        return d

    @classmethod
    def from_state(cls, d: dict) -> "Batch":
        d = dict(d)
        d["M"] = None if d["M"] is None else tuple(d["M"])
        if isinstance(d["g"], dict):
            d["g"] = SparseInput(**d["g"])
        return cls(**d)


def terminal_derivatives(tr, X, rho_i, sigma):
    """M, its derivatives along the residual's directions and its weighted second derivatives
    (the bubble head's V̂ = M + C), detached: they do not depend on θ."""
    torch, pb = tr.torch, tr.pb
    n = pb.n
    if not tr.M_depends_on_x:
        M = tr.tp.terminal_cost(X, rho_i)
        return M, X.new_zeros(X.shape[0], n), X.new_zeros(X.shape[0])
    with torch.enable_grad():
        Xg = X.detach().requires_grad_(True)
        M = tr.tp.terminal_cost(Xg, rho_i)
        gM = torch.autograd.grad(M.sum(), Xg, create_graph=True)[0]
        H = torch.stack([torch.autograd.grad(gM[:, i].sum(), Xg, retain_graph=True)[0] for i in range(n)], 1)
    H = H[:, :n, :n].detach()
    if not pb.is_stochastic:
        lap = X.new_zeros(X.shape[0])
    elif tr.iso is not None:
        lap = tr.iso * torch.einsum("nii->n", H)
    else:
        s = sigma[:, :n]
        lap = torch.einsum("niw,nij,njw->n", s, H, s)
    return M.detach(), gM[:, :n].detach(), lap


def batch_residual(tr, b: Batch):
    """F at the batch; with the Hutchinson Laplacian, two independent estimates (F1, F2)."""
    torch, pb = tr.torch, tr.pb
    n = pb.n
    X, rho_i = b.X, b.rho
    if tr.estimated:
        Xg = X.detach().requires_grad_(True)
        V = tr.net(rho_i, Xg)
        D = torch.autograd.grad(V.sum(), Xg, create_graph=True)[0]
        draw = _sampled if tr.laplacian == "sampled" else _probes
        F0 = residual_from(tr, b, V, D, 0.0)  # F is affine in the Laplacian term: F0 + ½ lap
        return tuple(F0 + 0.5 * tr._derivatives(rho_i, X, *draw(tr, X, b.sigma))[2] for _ in range(2))
    if not pb.is_stochastic and tr.fused_gradient:
        # first derivatives only, from the fused kernel: its forward pass and hand-written backward
        V, D = tr.net.value_and_gradient(rho_i, X, b.designs)
        lap = 0.0
    elif not pb.is_stochastic:
        # first derivatives only: double backward is cheaper here than torch's forward pass
        Xg = X.detach().requires_grad_(True)
        V = tr.net(rho_i, Xg, b.designs)
        D = torch.autograd.grad(V.sum(), Xg, create_graph=True)[0]
        lap = 0.0
    elif tr.iso is not None:
        V, D, lap = tr._derivatives(rho_i, X, tr.eye, float(tr.iso))
    else:
        sig = b.sigma  # (N, n_aug, w)
        dirs = torch.cat([tr.eye.expand(X.shape[0], -1, -1), sig.transpose(1, 2)], dim=1)
        w = torch.cat([X.new_zeros(n), X.new_ones(sig.shape[2])])
        V, D, lap = tr._derivatives(rho_i, X, dirs, w)
    return residual_from(tr, b, V, D, lap)


def _probes(tr, X, sigma):
    """Rademacher probes d = σv (N, k, n_aug) with weights 1/k: E[Σ w dᵀHd] = tr(σσᵀH)."""
    torch = tr.torch
    k, N = int(tr.s.loss.probes), X.shape[0]
    if sigma is None:  # isotropic σσᵀ = s² I on the physical coordinates
        v = _rademacher(torch, (N, k, tr.pb.n), tr.torch_gen, X)
        if X.shape[1] == tr.pb.n:
            return v.mul_(math.sqrt(tr.iso)), X.new_full((k,), 1.0 / k)
        d = X.new_zeros(N, k, X.shape[1])
        d[:, :, : tr.pb.n] = v * math.sqrt(tr.iso)
    else:
        v = _rademacher(torch, (N, k, sigma.shape[2]), tr.torch_gen, X)
        d = torch.einsum("niw,nkw->nki", sigma, v)
    return d, X.new_full((k,), 1.0 / k)


def _sampled(tr, X, sigma):
    """k = ``probes`` of σ's w columns, drawn without replacement, with the weight w/k:
    E[(w/k) Σ_S σ_jᵀ H σ_j] = tr(σσᵀH). For an isotropic σ the columns are the coordinate axes
    (k, n_aug), shared by the batch; else (N, k, n_aug)."""
    torch = tr.torch
    n = tr.pb.n
    width = n if sigma is None else sigma.shape[2]
    k = min(int(tr.s.loss.probes), width)
    S = torch.randperm(width, generator=tr.torch_gen, device="cpu")[:k].to(X.device)
    if sigma is None:  # isotropic σσᵀ = s² I on the physical coordinates
        return tr.eye.index_select(0, S), float(tr.iso) * width / k
    return sigma[:, :, S].transpose(1, 2), float(width) / k


def _rademacher(torch, shape, generator, like):
    """±1 with equal probability, drawn on the CPU (reproducible on any device) as int8, half
    the time of the default int64 at d = 1000, then cast to ``like``'s dtype and device."""
    v = torch.randint(0, 2, shape, generator=generator, device="cpu", dtype=torch.int8).to(like)
    return v.mul_(2).sub_(1)


def residual_from(tr, b: Batch, V, D, lap):
    """F from V̂, its gradient D and its Laplacian term at the batch (either formulation)."""
    pb = tr.pb
    n = pb.n
    dV = D[:, :n]
    if b.M is not None:
        M, dM, lapM = b.M
        V, dV, lap = V + M, dV + dM, lap + lapM
    f, g, L, u = b.f, b.g, b.L, b.u
    if u is not None:
        W = tr.tp.control_cost(u, b.u_max) if pb.is_bounded else tr.tp.weighted(u)
        F = (f + apply(g, u)).mul(dV).sum(1) + L + W
    elif pb.is_bounded:  # the actuator's min_u W(u) + uᵀgᵀ∂V̂ (codesign.problem.actuator)
        F = (f * dV).sum(1) + tr.tp.hamiltonian_min(apply_transpose(g, dV), b.u_max) + L
    else:
        gTdV = apply_transpose(g, dV)
        F = (f * dV).sum(1) - 0.25 * tr.tp.inverse_weighted(gTdV) + L
    F = F + 0.5 * lap
    if pb.discount:
        F = F - pb.discount * V
    return F
