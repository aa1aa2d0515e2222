"""The torch form of a problem: batched evaluators (``torch.func.vmap`` of the per-point code), autograd-ready."""

from __future__ import annotations

import numpy as np

from ..backend import TorchOps
from .native import native
from .sparse_input import SparseInput, apply_transpose

__all__ = ["TorchProblem", "DIAGONAL_WEIGHT_FROM"]

#: A diagonal R with at least this many inputs is applied by its diagonal (N·m operations
#: instead of N·m²); below, the full products are kept (they cost nothing there).
DIAGONAL_WEIGHT_FROM = 16


class TorchProblem:
    """Batched torch evaluators of a :class:`Problem` (``torch.func.vmap`` of the per-point code).

    Every method takes X of shape (N, n_aug) and ρ of shape (l,) (shared) or (N, l)
    (one per point, as with exploration noise), and supports autograd.
    """

    def __init__(self, problem, dtype=None, device="cpu"):
        import torch

        self.problem = problem
        self.torch = torch
        self.dtype = dtype or torch.get_default_dtype()
        self.device = torch.device(device)
        self.ops = TorchOps(self.dtype, self.device)
        self.R = torch.as_tensor(problem.control_weight, dtype=self.dtype, device=self.device)
        self.R_inv = torch.linalg.inv(self.R)
        diagonal = problem.m >= DIAGONAL_WEIGHT_FROM and bool(torch.all(self.R == torch.diag(torch.diagonal(self.R))))
        #: (R's diagonal, R⁻¹'s diagonal) where R is applied by its diagonal, else None
        self._diagonal = (torch.diagonal(self.R).clone(), 1.0 / torch.diagonal(self.R)) if diagonal else None
        self._vmapped = {}

    def weighted(self, u):
        """uᵀRu (N,) for u (N, m)."""
        if self._diagonal is not None:
            return (u * u * self._diagonal[0]).sum(1)
        return ((u @ self.R) * u).sum(1)

    def inverse_weighted(self, v):
        """vᵀR⁻¹v (N,) for v (N, m)."""
        if self._diagonal is not None:
            return (v * v * self._diagonal[1]).sum(1)
        return self.torch.einsum("nm,mk,nk->n", v, self.R_inv, v)

    def inverse_applied(self, v):
        """R⁻¹v as rows (N, m) for v (N, m)."""
        return v * self._diagonal[1] if self._diagonal is not None else v @ self.R_inv.T

    def _mapped(self, fname, per_point_rho: bool):
        key = (fname, per_point_rho)
        if key not in self._vmapped:
            fn, ops = getattr(self.problem, fname), self.ops

            def point(x, r):
                return ops._t(fn(x, r, ops))

            self._vmapped[key] = self.torch.func.vmap(point, in_dims=(0, 0 if per_point_rho else None))
        return self._vmapped[key]

    def _map(self, fname, X, rho, pad_rows: bool):
        torch, pb = self.torch, self.problem
        out = self._mapped(fname, rho.ndim == 2)(X, rho)
        if pad_rows and pb.p:
            pad = torch.zeros(out.shape[0], pb.p, *out.shape[2:], dtype=out.dtype, device=out.device)
            out = torch.cat([out, pad], dim=1)
        return out

    def drift_input_cost(self, X, rho, sparse_input: bool = False):
        """(f, g, L̂) of the physical state in one vmapped call: (N, n), (N, n, m), (N,).

        With ``sparse_input`` g is a :class:`~codesign.problem.sparse_input.SparseInput` where
        the problem's g is large and sparse (its values carry no autograd graph: a batch's
        data); use :func:`~codesign.problem.sparse_input.apply` and ``apply_transpose`` on it."""
        if sparse_input and self.problem.symbolic.input_pattern is not None:
            return self._drift_sparse_input_cost(X, rho)
        f, g, L = self._mapped_together(("drift", "input_matrix", "state_cost"), rho)(X, rho)
        N, pb = X.shape[0], self.problem
        return f.reshape(N, pb.n), g.reshape(N, pb.n, pb.m), L.reshape(N)

    def batch_data(self, X, rho, sparse_input: bool = False):
        """(f, g, L̂) as :meth:`drift_input_cost` returns them, as data: values with no autograd
        graph (a training batch's, a simulation step's). Where one of the three runs in native
        code (:mod:`.native`: large per-point code) they come from the problem's CasADi
        functions: at d = 50, mixed_quartic's took 6 ms for 1000 points where the vmap of its
        per-point torch code, every scalar operation one batched torch call, took 190 ms
        (2026-12-24). Not for a traced or transformed computation (an export): the values are
        taken out of torch."""
        torch, pb, s = self.torch, self.problem, self.problem.symbolic
        if all(native(s.functions[k]) is s.functions[k] for k in ("drift", "input_matrix", "state_cost")):
            with torch.no_grad():
                return self.drift_input_cost(X, rho, sparse_input)
        n, Xn, rn = pb.n, X.detach().cpu().double().numpy(), rho.detach().cpu().double().numpy()
        f, L = (torch.as_tensor(a, dtype=self.dtype, device=self.device) for a in (pb.f(Xn, rn)[:, :n], pb.L(Xn, rn)))
        if sparse_input and s.input_pattern is not None:
            return f, self._sparse_input(Xn, rn), L
        return f, torch.as_tensor(pb.g(Xn, rn)[:, :n], dtype=self.dtype, device=self.device), L

    def _sparse_input(self, Xn, rn):
        """g's structural nonzeros at the rows of Xn, as a :class:`SparseInput`."""
        torch, pb, s = self.torch, self.problem, self.problem.symbolic
        rows, cols = (torch.as_tensor(i, device=self.device) for i in s.input_pattern)
        values = s.evaluate_function(s.input_nonzeros_function, Xn, rn)
        values = torch.as_tensor(values.reshape(len(Xn), -1), dtype=self.dtype, device=self.device)
        return SparseInput(values, rows, cols, pb.n, pb.m)

    def _mapped_together(self, fnames: tuple, rho):
        """The problem's functions ``fnames`` in one vmapped call of (X, ρ)."""
        key = (fnames, rho.ndim == 2)
        if key not in self._vmapped:
            fns, ops = [getattr(self.problem, name) for name in fnames], self.ops

            def point(x, r):
                return tuple(ops._t(fn(x, r, ops)) for fn in fns)

            self._vmapped[key] = self.torch.func.vmap(point, in_dims=(0, 0 if rho.ndim == 2 else None))
        return self._vmapped[key]

    def _drift_sparse_input_cost(self, X, rho):
        pb = self.problem
        f, L = self._mapped_together(("drift", "state_cost"), rho)(X, rho)
        N = X.shape[0]
        g = self._sparse_input(X.detach().cpu().numpy(), rho.detach().cpu().numpy())
        return f.reshape(N, pb.n), g, L.reshape(N)

    def drift(self, X, rho):
        """f, (N, n_aug)."""
        return self._map("drift", X, rho, True).reshape(X.shape[0], -1)

    def input_matrix(self, X, rho):
        """g, (N, n_aug, m)."""
        pb = self.problem
        g = self._map("input_matrix", X, rho, False).reshape(X.shape[0], pb.n, pb.m)
        if pb.p:
            g = self.torch.cat([g, g.new_zeros(X.shape[0], pb.p, pb.m)], dim=1)
        return g

    def diffusion(self, X, rho):
        """σ, (N, n_aug, w)."""
        pb = self.problem
        s = self._map("diffusion", X, rho, False).reshape(X.shape[0], pb.n, -1)
        if pb.p:
            s = self.torch.cat([s, s.new_zeros(X.shape[0], pb.p, s.shape[2])], dim=1)
        return s

    def state_cost(self, X, rho):
        return self._map("state_cost", X, rho, False).reshape(X.shape[0])

    def terminal_cost(self, X, rho):
        return self._map("terminal_cost", X, rho, False).reshape(X.shape[0])

    def exact_value(self, X, rho):
        return self._map("exact_value", X, rho, False).reshape(X.shape[0])

    def feedback(self, g, dV, u_max=None):
        """u = −½ R⁻¹ gᵀ ∂ₓV from g (N, n, m) and ∂ₓV (N, n), saturated by ``u_max`` (the
        :meth:`control_limit`) where the inputs are bounded: :meth:`Problem.feedback` in torch."""
        gTdV = apply_transpose(g, dV)
        if self.problem.actuator is not None:
            from .actuator import TORCH

            return self.problem.actuator.law(gTdV, u_max, TORCH)
        return -0.5 * self.inverse_applied(gTdV)

    def control_limit(self, rho):
        """a(ρ): (m,) for one design (l,), (N, m) for one per row (N, l); None when unbounded."""
        pb = self.problem
        if pb.control_limit is None:
            return None
        if not callable(pb.control_limit):
            a = self.torch.as_tensor(np.asarray(pb.control_limit, float).ravel(), dtype=self.dtype, device=self.device)
            return a if rho.ndim == 1 else a.expand(rho.shape[0], pb.m)
        key = ("_limit", rho.ndim == 2)
        if key not in self._vmapped:
            ops = self.ops
            point = lambda r: ops._t(pb.control_limit(r, ops)).reshape(pb.m)  # noqa: E731
            self._vmapped[key] = self.torch.func.vmap(point) if rho.ndim == 2 else point
        return self._vmapped[key](rho)

    def control_cost(self, u, u_max=None):
        """W(u) (N,): uᵀRu, or the ``tanh`` saturation's cost."""
        pb = self.problem
        if pb.actuator is None or pb.actuator.kind == "clip":
            return self.weighted(u)
        from .actuator import TORCH

        return pb.actuator.cost(u, u_max, TORCH)

    def hamiltonian_min(self, gTdV, u_max=None):
        """min_u W(u) + uᵀgᵀ∂ₓV (N,) from gᵀ∂ₓV (N, m)."""
        pb = self.problem
        if pb.actuator is None:
            return -0.25 * self.inverse_weighted(gTdV)
        from .actuator import TORCH

        return pb.actuator.hamiltonian_min(gTdV, u_max, TORCH)

    def design_cost(self, rho):
        pb = self.problem
        if pb.design_cost is None:
            return rho.new_zeros(())
        return self.ops._t(pb.design_cost(rho, self.ops)).reshape(())
