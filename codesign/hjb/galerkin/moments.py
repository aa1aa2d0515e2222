"""Exact integrals of polynomials for the Galerkin solver: monomial moments and polynomial algebra.

Polynomials in N variables are coefficient vectors over a :class:`Monomials` universe (all
monomials of total degree ≤ D). Each monomial has an integer code Σ e_i Bⁱ with B = 2D + 1,
so that the code of a product is the sum of the codes (no digit carries) and a product that
leaves the universe is detected, never aliased.

The moments E[x^e] of the uniform law are closed forms: a product of one-dimensional ones on
a box, and R^{|e|} Γ(N/2 + 1) Π Γ((e_i + 1)/2) / (Γ(1/2)^N Γ((|e| + N)/2 + 1)) on a ball about
the origin (zero unless every e_i is even). On a coordinate where the law is symmetric, a
moment with an odd exponent vanishes: :func:`moment_matrix` uses that to build only the
non-zero blocks of E[x^{u + b}].
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import scipy.sparse as sp
from scipy.special import gammaln

from ...domains import Ball, Box

__all__ = ["Monomials", "uniform_moments", "symmetric_coordinates", "moment_matrix", "moment_matrix_nnz",
           "evaluate_monomials", "PolyAlgebra"]


class Monomials:
    """All monomials of total degree ≤ ``degree`` in ``n`` variables, sorted by code."""

    def __init__(self, n: int, degree: int):
        self.n, self.degree = n, degree
        self.base = 2 * degree + 1
        if n * math.log(self.base) >= 62 * math.log(2):
            raise ValueError(f"{n} variables with polynomial degree {degree} exceed the 63-bit monomial codes")
        rows = [np.zeros((1, n), np.int64)]
        for d in range(1, degree + 1):
            combos = np.array(list(itertools.combinations_with_replacement(range(n), d)), np.int64)
            E = np.zeros((len(combos), n), np.int64)
            np.add.at(E, (np.repeat(np.arange(len(combos)), d), combos.ravel()), 1)
            rows.append(E)
        E = np.concatenate(rows)
        self.weights = self.base ** np.arange(n, dtype=np.int64)
        codes = E @ self.weights
        order = np.argsort(codes)
        self.exponents, self.codes = E[order], codes[order]
        self.size = len(codes)

    def code(self, E) -> np.ndarray:
        return np.asarray(E, np.int64) @ self.weights

    def index(self, codes) -> np.ndarray:
        """Positions of monomials given by code; raises if one is not in the universe."""
        codes = np.asarray(codes, np.int64)
        i = np.searchsorted(self.codes, codes)
        i = np.minimum(i, self.size - 1)
        if not np.all(self.codes[i] == codes):
            raise ValueError(f"a polynomial product left the monomials of degree ≤ {self.degree}")
        return i

    @staticmethod
    def count(n: int, degree: int) -> int:
        return math.comb(n + degree, degree)


def symmetric_coordinates(domain) -> np.ndarray:
    """Coordinates in which the uniform law on ``domain`` is symmetric about 0 (odd moments vanish)."""
    if isinstance(domain, Ball):
        return np.full(domain.dim, bool(np.all(np.asarray(domain.center) == 0)))
    return np.isclose(np.asarray(domain.lower), -np.asarray(domain.upper), rtol=0, atol=1e-15)


def uniform_moments(domain, E) -> np.ndarray:
    """E[x^e] for the uniform law on a box or on a ball about the origin, for rows e of E."""
    E = np.atleast_2d(np.asarray(E, np.int64))
    if isinstance(domain, Box):
        lo, hi = np.asarray(domain.lower, float), np.asarray(domain.upper, float)
        k = np.arange(int(E.max(initial=0)) + 2)[:, None]
        table = (hi ** (k + 1) - lo ** (k + 1)) / ((k + 1) * (hi - lo))  # (kmax, n)
        return np.prod(table[E, np.arange(E.shape[1])], axis=1)
    if not np.all(np.asarray(domain.center) == 0):
        raise ValueError("exact moments on a ball need its centre at the origin")
    N = E.shape[1]
    tot = E.sum(1)
    logm = (tot * math.log(domain.radius) + gammaln(N / 2 + 1) + gammaln((E + 1) / 2).sum(1)
            - N * gammaln(0.5) - gammaln((tot + N) / 2 + 1))
    return np.where(np.all(E % 2 == 0, axis=1), np.exp(logm), 0.0)


def _parity_keys(E, sym) -> np.ndarray:
    bits = (np.asarray(E)[:, sym] % 2).astype(np.int64)
    return bits @ (1 << np.arange(bits.shape[1], dtype=np.int64)) if bits.shape[1] else np.zeros(len(E), np.int64)


def moment_matrix_nnz(domain, Erows, Ecols) -> int:
    """The number of entries :func:`moment_matrix` computes (its memory is about 16 bytes each)."""
    sym = symmetric_coordinates(domain)
    kr, kc = _parity_keys(Erows, sym), _parity_keys(Ecols, sym)
    keys_r, cr = np.unique(kr, return_counts=True)
    keys_c, cc = np.unique(kc, return_counts=True)
    counts = dict(zip(keys_c.tolist(), cc.tolist()))
    return int(sum(c * counts.get(k, 0) for k, c in zip(keys_r.tolist(), cr.tolist())))


def moment_matrix(domain, Erows, Ecols, chunk: int = 1_000_000) -> sp.csr_matrix:
    """Sparse matrix of E[x^{u + b}] for rows u of Erows and b of Ecols (blocks of equal parity)."""
    Erows, Ecols = np.asarray(Erows, np.int64), np.asarray(Ecols, np.int64)
    sym = symmetric_coordinates(domain)
    kr, kc = _parity_keys(Erows, sym), _parity_keys(Ecols, sym)
    rows, cols, vals = [], [], []
    order_c = np.argsort(kc, kind="stable")
    kc_sorted = kc[order_c]
    for k in np.unique(kr):
        R = np.flatnonzero(kr == k)
        lo, hi = np.searchsorted(kc_sorted, [k, k + 1])
        C = order_c[lo:hi]
        if not len(C):
            continue
        step = max(1, chunk // max(1, len(C)))
        for s in range(0, len(R), step):
            Rs = R[s:s + step]
            E = (Erows[Rs][:, None, :] + Ecols[C][None, :, :]).reshape(-1, Erows.shape[1])
            m = uniform_moments(domain, E)
            rr, cc = np.repeat(Rs, len(C)), np.tile(C, len(Rs))
            keep = m != 0
            rows.append(rr[keep])
            cols.append(cc[keep])
            vals.append(m[keep])
    if not rows:
        return sp.csr_matrix((len(Erows), len(Ecols)))
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(len(Erows), len(Ecols)))


def evaluate_monomials(X, E) -> np.ndarray:
    """x^e at the rows of X for the rows e of E, shape (len(X), len(E))."""
    X = np.atleast_2d(np.asarray(X, float))
    E = np.asarray(E, np.int64)
    out = np.ones((len(X), len(E)))
    for i in range(E.shape[1]):
        k = E[:, i]
        if np.any(k):
            powers = X[:, i:i + 1] ** np.arange(int(k.max()) + 1)[None, :]
            out *= powers[:, k]
    return out


class PolyAlgebra:
    """Products and derivatives of polynomials stored as dense coefficient vectors over a universe."""

    def __init__(self, universe: Monomials, n_diff: int):
        self.U = universe
        E = universe.exponents
        self.deriv = []
        for i in range(n_diff):  # ∂/∂x_i as a sparse (U × U) map on coefficient vectors (row vectors)
            src = np.flatnonzero(E[:, i] > 0)
            Et = E[src].copy()
            Et[:, i] -= 1
            dst = universe.index(universe.code(Et))
            self.deriv.append(sp.csr_matrix((E[src, i].astype(float), (src, dst)), shape=(universe.size,) * 2))

    def d(self, v, i):
        """∂v/∂x_i for a vector (U,) or a sparse/dense matrix whose rows are polynomials."""
        return v @ self.deriv[i]

    def mul(self, p, q) -> np.ndarray:
        """The product of two polynomials (dense vectors)."""
        ip, iq = np.flatnonzero(p), np.flatnonzero(q)
        if not len(ip) or not len(iq):
            return np.zeros(self.U.size)
        codes = (self.U.codes[ip][:, None] + self.U.codes[iq][None, :]).ravel()
        return np.bincount(self.U.index(codes), (p[ip][:, None] * q[iq][None, :]).ravel(), minlength=self.U.size)

    def mul_rows(self, A: sp.csr_matrix, p) -> sp.csr_matrix:
        """Every row of the sparse matrix A (a polynomial) times the polynomial p."""
        iq = np.flatnonzero(p)
        A = sp.csr_matrix(A)
        cols = np.unique(A.indices)
        if not len(iq) or not len(cols):
            return sp.csr_matrix(A.shape)
        codes = (self.U.codes[cols][:, None] + self.U.codes[iq][None, :]).ravel()
        dst = self.U.index(codes)
        op = sp.csr_matrix((np.tile(p[iq], len(cols)), (np.repeat(cols, len(iq)), dst)), shape=(self.U.size,) * 2)
        return A @ op
