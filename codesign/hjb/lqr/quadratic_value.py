"""The closed-form value function of the LQR/Riccati solver: V(x, φ) = xᵀP(φ)x + c(φ)."""

from __future__ import annotations

import numpy as np

from ..base import ValueFunction

__all__ = ["QuadraticValue"]


class QuadraticValue(ValueFunction):
    """V(x, φ) = xᵀP(φ)x + c(φ); without uncertain parameters P and c are constant.

    Parameters
    ----------
    n
        Physical state dimension; columns beyond n of X are φ.
    solve_node
        ``solve_node(phi) -> (P, c)``, used for φ that were not precomputed.
    nodes
        Precomputed ``{tuple(phi): (P, c)}``.
    """

    #: The ``kind`` of its ``to_dict()``: what :func:`codesign.registry.value_function_from_dict` reads.
    KIND = "quadratic"

    def __init__(self, n: int, solve_node, nodes: dict):
        self.n = n
        self._solve_node = solve_node
        self._nodes = dict(nodes)

    def _pc(self, X):
        phis = X[:, self.n:]
        if phis.shape[1] == 0:
            P, c = self._nodes[()]
            return np.broadcast_to(P, (len(X),) + P.shape), np.full(len(X), c)
        Ps, cs = [], []
        for phi in phis:
            key = tuple(phi.tolist())
            if key not in self._nodes:
                self._nodes[key] = self._solve_node(phi)
            P, c = self._nodes[key]
            Ps.append(P)
            cs.append(c)
        return np.array(Ps), np.array(cs)

    def symbolic(self, x):
        """xᵀPx + c as an SX of the column x (without uncertain parameters only)."""
        if () not in self._nodes:
            raise NotImplementedError("the Riccati solution of a problem with uncertain parameters holds P(φ) "
                                      "at its nodes only, not as a function of φ")
        import casadi as ca

        P, c = self._nodes[()]
        xs = x[: self.n]
        return ca.bilin(ca.DM(np.asarray(P, float)), xs, xs) + float(c)

    def value(self, X):
        X = np.atleast_2d(X)
        P, c = self._pc(X)
        x = X[:, : self.n]
        return np.einsum("ni,nij,nj->n", x, P, x) + c

    def gradient(self, X):
        X = np.atleast_2d(X)
        P, _ = self._pc(X)
        g = np.zeros_like(X, dtype=float)
        g[:, : self.n] = 2.0 * np.einsum("nij,nj->ni", P, X[:, : self.n])
        return g

    def hessian(self, X):
        X = np.atleast_2d(X)
        P, _ = self._pc(X)
        H = np.zeros((len(X), X.shape[1], X.shape[1]))
        H[:, : self.n, : self.n] = 2.0 * P
        return H

    def to_dict(self):
        return {"kind": self.KIND, "n": self.n,
                "nodes": [{"phi": list(k), "P": P.tolist(), "c": float(c)} for k, (P, c) in self._nodes.items()]}

    @classmethod
    def from_dict(cls, d: dict, solve_node=None) -> "QuadraticValue":
        """Rebuild from :meth:`to_dict`; φ off the saved nodes need ``solve_node``."""
        nodes = {tuple(e["phi"]): (np.array(e["P"], float), float(e["c"])) for e in d["nodes"]}

        def missing(phi):
            if solve_node is None:
                raise ValueError(f"φ = {list(phi)} is not among the saved Riccati nodes")
            return solve_node(phi)

        return cls(int(d["n"]), missing, nodes)
