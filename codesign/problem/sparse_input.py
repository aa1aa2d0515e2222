"""The input matrix g by its structural nonzeros, for the batched torch form of a large problem.

A problem's g(x; ρ) is an n × m matrix at every point. The torch form evaluates the user's
point function under ``vmap``, which builds it densely: N·n·m values per batch, 10⁹ for the
stochastic LQR at d = 1000 with 1000 samples (4 GB in float32), and two N·n·m products per
residual. CasADi knows g's sparsity. Where g has few structural nonzeros (g = ρI has n of
n²), :class:`SparseInput` holds only their values at the N points, evaluated by a compiled
CasADi function of the nonzeros, and applies g and gᵀ by gathering and scatter-adding.

:func:`apply` and :func:`apply_transpose` take either form, so the residual, the feedback and
the closed loop are written once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["SparseInput", "apply", "apply_transpose", "transpose_times", "SPARSE_INPUT_FROM", "SPARSE_INPUT_FILL"]

#: The sparse form is used where g has at least this many entries (n·m) ...
SPARSE_INPUT_FROM = 4096
#: ... and at most this fraction of them are structural nonzeros.
SPARSE_INPUT_FILL = 0.125


@dataclass(frozen=True)
class SparseInput:
    """g at N points by its structural nonzeros: g[:, rows[j], cols[j]] = values[:, j], the
    other entries zero. ``values`` (N, k); ``rows``, ``cols`` (k,) index tensors; g is n × m."""

    values: Any
    rows: Any
    cols: Any
    n: int
    m: int

    @property
    def shape(self) -> tuple:
        return (self.values.shape[0], self.n, self.m)

    def dense(self):
        """The (N, n, m) tensor (for checks and small batches)."""
        out = self.values.new_zeros(self.shape)
        out[:, self.rows, self.cols] = self.values
        return out


def apply(g, u):
    """g u, (N, n), from g (N, n, m) or :class:`SparseInput` and u (N, m)."""
    if isinstance(g, SparseInput):
        out = u.new_zeros(u.shape[0], g.n)
        return out.index_add_(1, g.rows, g.values * u[:, g.cols])
    import torch

    return torch.einsum("nim,nm->ni", g, u)


def apply_transpose(g, v):
    """gᵀ v, (N, m), from g (N, n, m) or :class:`SparseInput` and v (N, n)."""
    if isinstance(g, SparseInput):
        out = v.new_zeros(v.shape[0], g.m)
        return out.index_add_(1, g.cols, g.values * v[:, g.rows])
    import torch

    return torch.einsum("nim,ni->nm", g, v)


def transpose_times(values: np.ndarray, rows, cols, m: int, v: np.ndarray) -> np.ndarray:
    """gᵀ v (N, m) in NumPy from g's nonzeros ``values`` (N, k) at (``rows``, ``cols``) and v (N, n)."""
    import scipy.sparse as sp

    k = len(rows)
    scatter = sp.csr_matrix((np.ones(k), (np.asarray(cols), np.arange(k))), shape=(m, k))  # column j → input cols[j]
    return np.asarray(scatter @ (values * v[:, rows]).T).T


def times(values: np.ndarray, rows, cols, n: int, u: np.ndarray) -> np.ndarray:
    """g u (N, n) in NumPy from g's nonzeros ``values`` (N, k) at (``rows``, ``cols``) and u (N, m)."""
    import scipy.sparse as sp

    k = len(rows)
    gather = sp.csr_matrix((np.ones(k), (np.asarray(rows), np.arange(k))), shape=(n, k))  # entry j → state rows[j]
    return np.asarray(gather @ (values * u[:, cols]).T).T


def sparse_pattern(g_phys) -> tuple[np.ndarray, np.ndarray] | None:
    """(rows, cols) of the structural nonzeros of g (a CasADi SX with its constant zeros
    removed, ``casadi.sparsify``) where the sparse form pays, else None."""
    n, m = g_phys.shape
    k = g_phys.nnz()
    if n * m < SPARSE_INPUT_FROM or k > SPARSE_INPUT_FILL * n * m:
        return None
    rows, cols = g_phys.sparsity().get_triplet()
    return np.asarray(rows, np.int64), np.asarray(cols, np.int64)
