"""The Galerkin solver's polynomial basis and its value function V = M + Σ c_j β(x) x^{e_j}."""

from __future__ import annotations

import itertools
import math
from typing import Optional

import casadi as ca
import numpy as np

from ...domains import Ball, Box
from ...problem import Problem
from ..base import ValueFunction

__all__ = ["GalerkinValue", "monomial_exponents", "value_expression", "value_functions", "count_monomials",
           "is_symmetric"]


def monomial_exponents(n: int, degrees, n_phi: int = 0, phi_degree: int = 0,
                       hyperbolic: Optional[int] = None) -> list[tuple[int, ...]]:
    """Exponents of monomials in (x, φ): x-part of total degree in ``degrees``, φ-part ≤ ``phi_degree``;
    with ``hyperbolic`` = k, only x-parts with Π(1 + eᵢ) ≤ k (enumerated directly, never filtered
    from the total-degree set).

    Sorted by degree, then lexicographically (descending), e.g. x1², x1x2, x2² for n = 2, degree 2.
    """
    out = []
    for d in sorted(set(degrees)):
        xs = _of_degree(n, d) if hyperbolic is None else sorted(_hyperbolic(n, d, hyperbolic), reverse=True)
        for dp in range(phi_degree + 1):
            ps = _of_degree(n_phi, dp) if n_phi else [()]
            out.extend(ex + ep for ex in xs for ep in ps)
    return out


def _of_degree(n: int, d: int) -> list[tuple[int, ...]]:
    """Exponent tuples in n variables of total degree d, descending lexicographically."""
    out = []
    for combo in itertools.combinations_with_replacement(range(n), d):
        e = [0] * n
        for i in combo:
            e[i] += 1
        out.append(tuple(e))
    return sorted(out, reverse=True)


def _hyperbolic(n: int, d: int, limit: int):
    """Exponent tuples in n variables of total degree d with Π(1 + eᵢ) ≤ limit."""
    if n == 0:
        if d == 0:
            yield ()
        return
    for k in range(min(d, limit - 1) + 1):
        if n == 1 and k != d:
            continue
        for rest in _hyperbolic(n - 1, d - k, limit // (1 + k)):
            yield (k,) + rest


def value_expression(problem: Problem, exps, c):
    """V = M + Σ c_j β(x) x^{e_j} as SX in (xa, ρ, c), the basis χ = β·x^e and the bubble kind."""
    s = problem.symbolic
    x, dom = s.x, problem.domain
    mono = ca.vertcat(*[_monomial(s.xa, e) for e in exps])
    if problem.is_regulator:
        bubble, kind = ca.SX(1.0), "none"
    elif isinstance(dom, Ball):
        xc = x - ca.DM(dom.center)
        bubble, kind = dom.radius**2 - ca.dot(xc, xc), "ball"
    else:
        bubble = ca.SX(1.0)
        for i in range(problem.n):
            bubble = bubble * (x[i] - dom.lower[i]) * (dom.upper[i] - x[i])
        kind = "box"
    chi = bubble * mono
    V = ca.dot(c, chi) + (s.M if s.M is not None else 0)
    return V, chi, kind


def value_functions(problem: Problem, V, c) -> dict:
    """Compiled V, ∂ₓV and ∂²ₓV of (X, ρ, c), X the augmented state."""
    s = problem.symbolic
    xs = ca.SX.sym("X", problem.n_aug)
    Vx = ca.substitute(V, s.xa, xs) if problem.p else ca.substitute(V, s.x, xs)
    Hx = ca.hessian(Vx, xs)[0]
    return {"V": ca.Function("V", [xs, s.rho, c], [Vx]),
            "dV": ca.Function("dV", [xs, s.rho, c], [ca.gradient(Vx, xs)]),
            "d2V": ca.Function("d2V", [xs, s.rho, c], [Hx])}


def count_monomials(n, degrees) -> int:
    return sum(math.comb(d + n - 1, n - 1) for d in set(degrees))


class GalerkinValue(ValueFunction):
    """V(x) = M(x; ρ) + Σ c_j β(x) x^{e_j}, evaluated through compiled CasADi functions."""

    #: The ``kind`` of its ``to_dict()``: what :func:`codesign.registry.value_function_from_dict` reads.
    KIND = "galerkin"

    def __init__(self, problem: Problem, rho, coefficients, exponents, bubble_kind: str, fns):
        self.problem = problem
        self.rho = np.asarray(rho, float)
        self.coefficients = np.asarray(coefficients, float)
        self.exponents = [tuple(e) for e in exponents]
        self.bubble_kind = bubble_kind
        self._fns = fns

    def _eval(self, name, X):
        pb = self.problem
        X = np.atleast_2d(np.asarray(X, float))
        out = np.asarray(self._fns[name](X.T, self.rho, self.coefficients))
        N = len(X)
        if name == "V":
            return out.reshape(N)
        if name == "dV":
            return out.T.reshape(N, pb.n_aug)
        return out.reshape(pb.n_aug, N, pb.n_aug).transpose(1, 0, 2)

    def value(self, X):
        return self._eval("V", X)

    def gradient(self, X):
        return self._eval("dV", X)

    def hessian(self, X):
        return self._eval("d2V", X)

    def symbolic(self, x):
        """V(x) = M + Σ c_j β(x) x^{e_j} at this design, as an SX of the column x."""
        s = self.problem.symbolic
        c = ca.SX.sym("c", len(self.exponents))
        V, _, _ = value_expression(self.problem, self.exponents, c)
        return ca.substitute(V, ca.vertcat(s.xa, s.rho, c),
                             ca.vertcat(x, ca.DM(self.rho), ca.DM(self.coefficients)))

    def to_dict(self):
        return {"kind": self.KIND, "rho": self.rho.tolist(), "coefficients": self.coefficients.tolist(),
                "exponents": [list(e) for e in self.exponents], "bubble": self.bubble_kind}

    @classmethod
    def from_dict(cls, d: dict, problem: Problem) -> "GalerkinValue":
        """Rebuild from :meth:`to_dict` (the basis is rebuilt from the exponents)."""
        exps = [tuple(e) for e in d["exponents"]]
        c = ca.SX.sym("c", len(exps))
        V, _, kind = value_expression(problem, exps, c)
        if kind != d["bubble"]:
            raise ValueError(f"the saved Galerkin solution has a {d['bubble']!r} bubble, this problem needs {kind!r}")
        return cls(problem, d["rho"], d["coefficients"], exps, kind, value_functions(problem, V, c))


def _monomial(xa, e):
    term = ca.SX(1.0)
    for i, k in enumerate(e):
        if k:
            term = term * xa[i] ** k
    return term


def is_symmetric(problem: Problem) -> bool:
    """f(−x) = −f(x), g(−x) = g(x), σσᵀ, L̂ and M even, on a domain symmetric about 0 (φ unchanged)."""
    dom = problem.domain
    if isinstance(dom, Box):
        if not np.allclose(np.array(dom.lower), -np.array(dom.upper)):
            return False
    elif np.any(np.array(dom.center) != 0):
        return False
    rng = np.random.default_rng(3)
    X = problem.sample(rng, 24)
    Xm = X.copy()
    Xm[:, : problem.n] *= -1
    rho = problem.rho0

    def close(a, b):
        return np.allclose(a, b, rtol=1e-10, atol=1e-12)

    ev = lambda f, Z: problem.evaluate(f, Z, rho)  # noqa: E731
    if not close(ev("drift", Xm), -ev("drift", X)):
        return False
    if not close(ev("input_matrix", Xm), ev("input_matrix", X)) or not close(ev("state_cost", Xm), ev("state_cost", X)):
        return False
    if problem.is_stochastic:
        s1, s2 = ev("diffusion", X), ev("diffusion", Xm)
        if not close(np.einsum("niw,njw->nij", s1, s1), np.einsum("niw,njw->nij", s2, s2)):
            return False
    if problem.terminal_cost is not None and not close(ev("terminal_cost", Xm), ev("terminal_cost", X)):
        return False
    return True
