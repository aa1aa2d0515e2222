"""Array namespaces through which a problem is written once and evaluated everywhere.

A problem's functions (drift, input matrix, diffusion, costs) are written *per point*:
``x`` is one state, a vector of length n, and ``rho`` one design, a vector of length l.
They use ordinary arithmetic, indexing (``x[0]``), ``@`` and the namespace ``be``
passed to them for everything else (``be.sin``, ``be.vector``, ``be.eye``...).

Two namespaces implement it:

* :class:`CasadiOps` builds CasADi ``SX`` expressions. The symbolic form gives exact
  Jacobians (linear-quadratic data, dJ/dρ) and, compiled to a ``casadi.Function``,
  the float64 NumPy evaluation used by the Galerkin and Riccati solvers.
* :class:`TorchOps` evaluates with torch tensors. Batching over points is done by
  ``torch.func.vmap``, so the per-point code runs on batches of shape (N, n), with
  autograd, on CPU or CUDA.

Nothing here holds module-level state: dtype and device belong to the ``TorchOps``
instance.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import casadi as ca

__all__ = ["CasadiOps", "TorchOps"]


class CasadiOps:
    """CasADi ``SX`` namespace: symbolic, per point, float64 when evaluated."""

    name = "casadi"
    pi = math.pi

    sin = staticmethod(ca.sin)
    cos = staticmethod(ca.cos)
    tan = staticmethod(ca.tan)
    exp = staticmethod(ca.exp)
    log = staticmethod(ca.log)
    sqrt = staticmethod(ca.sqrt)
    tanh = staticmethod(ca.tanh)
    sinh = staticmethod(ca.sinh)
    cosh = staticmethod(ca.cosh)
    atan = staticmethod(ca.atan)
    atan2 = staticmethod(ca.atan2)
    fabs = staticmethod(ca.fabs)

    @staticmethod
    def abs(a):
        return ca.fabs(a)

    @staticmethod
    def vector(items: Sequence[Any]):
        """Column vector from scalars, shape (k,)."""
        return ca.vertcat(*items)

    @staticmethod
    def matrix(rows: Sequence[Sequence[Any]]):
        """Matrix from nested lists of scalars, shape (r, c)."""
        return ca.vertcat(*[ca.horzcat(*row) for row in rows])

    @staticmethod
    def concat(parts: Sequence[Any]):
        """Concatenate vectors."""
        return ca.vertcat(*parts)

    @staticmethod
    def eye(k: int):
        return ca.SX.eye(k)

    @staticmethod
    def zeros(*shape: int):
        if len(shape) == 1:
            return ca.SX.zeros(shape[0], 1)
        return ca.SX.zeros(*shape)

    @staticmethod
    def diag(v):
        return ca.diag(v)

    @staticmethod
    def sum(a):
        """Sum of all entries."""
        return ca.sum1(ca.sum2(a))

    @staticmethod
    def dot(a, b):
        return ca.dot(a, b)

    @staticmethod
    def quad(x, Q):
        """Quadratic form xᵀQx."""
        Q = Q if isinstance(Q, (ca.SX, ca.MX)) else ca.DM(Q)
        return ca.bilin(Q, x, x)


class TorchOps:
    """Torch namespace, per point; batching comes from ``torch.func.vmap``.

    Parameters
    ----------
    dtype, device
        Of the constants that the namespace creates (``eye``, ``zeros``, literals in
        ``vector``/``matrix``).
    """

    name = "torch"
    pi = math.pi

    def __init__(self, dtype, device):
        import torch

        self._torch = torch
        self.dtype = dtype
        self.device = device
        for fname in ("sin", "cos", "tan", "exp", "log", "sqrt", "tanh", "sinh",
                      "cosh", "atan", "atan2", "abs"):
            setattr(self, fname, getattr(torch, fname))
        self.fabs = torch.abs

    def _t(self, v):
        return self._torch.as_tensor(v, dtype=self.dtype, device=self.device)

    def vector(self, items):
        return self._torch.stack([self._t(v) for v in items])

    def matrix(self, rows):
        return self._torch.stack([self.vector(row) for row in rows])

    def concat(self, parts):
        return self._torch.cat([self._t(p).reshape(-1) for p in parts])

    def eye(self, k):
        return self._torch.eye(k, dtype=self.dtype, device=self.device)

    def zeros(self, *shape):
        return self._torch.zeros(*shape, dtype=self.dtype, device=self.device)

    def diag(self, v):
        return self._torch.diag(v)

    def sum(self, a):
        return self._torch.sum(a)

    def dot(self, a, b):
        return self._torch.dot(a, b)

    def quad(self, x, Q):
        Q = self._t(Q)
        return x @ (Q @ x)
