"""Polynomial structure of a problem: its CasADi expressions expanded into monomials of x.

A problem whose drift, input matrix, diffusion, costs and ω density are polynomials in the
(augmented) state, with coefficients that are any functions of ρ, has a projected HJB whose
entries are integrals of polynomials. :func:`expand` finds out whether that is so by walking
the instructions of the compiled CasADi expressions: inputs x_i are monomials, ρ and
constants are coefficients, and +, −, ·, squares and non-negative integer powers of
polynomials stay polynomials; a division by, or a function (sin, exp, ...) of, an expression
that depends on x does not, and the walk reports which operation broke it. Nothing is
sampled or fitted: the coefficients are the CasADi expressions of ρ that the operations
produce, compiled once with their ρ-Jacobian (:class:`PolynomialData`).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ...problem import Problem

__all__ = ["NotPolynomial", "PolynomialData", "expand", "problem_polynomials"]

#: Digits of the exponent codes used while expanding (exponents below 64).
_BASE = 64
#: Refuse to expand an expression into more monomials than this.
MAX_TERMS = 400_000

_OP = {name: getattr(ca, "OP_" + name) for name in (
    "INPUT", "OUTPUT", "CONST", "ASSIGN", "ADD", "SUB", "MUL", "DIV", "NEG", "SQ", "TWICE", "INV",
    "POW", "CONSTPOW")}
_OP_NAMES = {getattr(ca, k): k[3:].lower() for k in dir(ca) if k.startswith("OP_")}


class NotPolynomial(Exception):
    """An expression is not a polynomial in the state (the message says which operation)."""


def _is_zero(c) -> bool:
    return (c == 0) if isinstance(c, float) else bool(c.is_zero())


def _coef_const(c):
    """A coefficient as a float where it is a numeric constant."""
    if isinstance(c, float):
        return c
    return float(c) if c.is_constant() else c


class _Poly(dict):
    """{exponent code: coefficient}; a coefficient is a float or an SX scalar of ρ."""

    def is_constant(self):
        return all(k == 0 for k in self)

    def constant(self):
        return self.get(0, 0.0)


def _decode(code: int, n: int) -> tuple[int, ...]:
    out = []
    for _ in range(n):
        code, e = divmod(code, _BASE)
        out.append(e)
    return tuple(out)


def _add(p, q, sign=1.0):
    out = _Poly(p)
    for k, c in q.items():
        v = out.get(k)
        c = c if sign == 1.0 else -c
        out[k] = c if v is None else _coef_const(v + c)
    return _Poly({k: v for k, v in out.items() if not _is_zero(v)})


def _scale(p, s):
    if _is_zero(s):
        return _Poly()
    return _Poly({k: _coef_const(c * s) for k, c in p.items()})


def _mul(p, q):
    if p.is_constant():
        return _scale(q, p.constant())
    if q.is_constant():
        return _scale(p, q.constant())
    if len(p) * len(q) > MAX_TERMS:
        raise NotPolynomial(f"a product of polynomials with {len(p)} and {len(q)} terms (over {MAX_TERMS})")
    out: dict = {}
    for ka, ca_ in p.items():
        for kb, cb in q.items():
            k = ka + kb
            v = out.get(k)
            t = ca_ * cb
            out[k] = t if v is None else v + t
    return _Poly({k: v for k, v in ((k, _coef_const(v)) for k, v in out.items()) if not _is_zero(v)})


def _power(p, k: int):
    out = _Poly({0: 1.0})
    base = p
    while k:
        if k & 1:
            out = _mul(out, base)
        k >>= 1
        if k:
            base = _mul(base, base)
    return out


def expand(exprs, xa, rho) -> list[_Poly]:
    """Expand SX scalars of (xa, ρ) into polynomials in xa; raise :class:`NotPolynomial`."""
    n = xa.shape[0]
    exprs = [ca.SX(e) for e in exprs]
    F = ca.Function("poly_expand", [xa, rho], [ca.vertcat(*exprs)])
    w: dict[int, _Poly] = {}
    out: list = [_Poly() for _ in exprs]
    consts: dict[int, float] = {}
    rho_sym = [rho[i] for i in range(rho.shape[0])]
    rows = F.sparsity_out(0).row()  # output nonzero -> expression (structural zeros have none)
    for k in range(F.n_instructions()):
        op = F.instruction_id(k)
        ins = F.instruction_input(k)
        o = F.instruction_output(k)
        if op == _OP["INPUT"]:
            i_in, el = ins
            w[o[0]] = _Poly({_BASE ** el: 1.0}) if i_in == 0 else _Poly({0: rho_sym[el]})
            continue
        if op == _OP["OUTPUT"]:
            out[rows[o[1]]] = w[ins[0]]
            continue
        if op == _OP["CONST"]:
            v = float(F.instruction_constant(k))
            consts[o[0]] = v
            w[o[0]] = _Poly({0: v}) if v != 0 else _Poly()
            continue
        args = [w[i] for i in ins]
        consts.pop(o[0], None)
        w[o[0]] = _apply(op, args, ins, consts, n)
    return out


def _apply(op, args, ins, consts, n):
    if op == _OP["ASSIGN"]:
        return args[0]
    if op == _OP["ADD"]:
        return _add(args[0], args[1])
    if op == _OP["SUB"]:
        return _add(args[0], args[1], -1.0)
    if op == _OP["NEG"]:
        return _scale(args[0], -1.0)
    if op == _OP["TWICE"]:
        return _scale(args[0], 2.0)
    if op == _OP["MUL"]:
        return _mul(args[0], args[1])
    if op == _OP["SQ"]:
        return _mul(args[0], args[0])
    if op in (_OP["DIV"], _OP["INV"]):
        den = args[-1]
        if not den.is_constant():
            raise NotPolynomial("a division by an expression of the state")
        inv = _coef_const(1.0 / ca.SX(den.constant()))
        return _scale(args[0], inv) if op == _OP["DIV"] else _Poly({0: inv})
    if op in (_OP["POW"], _OP["CONSTPOW"]):
        base, ex = args
        if base.is_constant() and ex.is_constant():
            return _Poly({0: _coef_const(ca.power(ca.SX(base.constant()), ca.SX(ex.constant())))})
        if not ex.is_constant():
            raise NotPolynomial("a power whose exponent depends on the state")
        e = ex.constant()
        if isinstance(e, float) and e >= 0 and e == int(e) and e <= 64:
            return _power(base, int(e))
        raise NotPolynomial(f"a power {e} of an expression of the state (not a non-negative integer)")
    # any other operation: fine on coefficients, not on the state
    if all(a.is_constant() for a in args):
        vals = [ca.SX(a.constant()) for a in args]
        r = ca.SX.unary(op, vals[0]) if len(vals) == 1 else ca.SX.binary(op, vals[0], vals[1])
        return _Poly({0: _coef_const(r)}) if not (r.is_constant() and float(r) == 0) else _Poly()
    raise NotPolynomial(f"{_OP_NAMES.get(op, op)} of an expression of the state")


@dataclass
class PolynomialData:
    """The problem's functions as polynomials in the augmented state with ρ-dependent coefficients.

    ``items`` maps a name (``f0``…, ``g0_0``…, ``G0_0``…, ``S0_0``…, ``L``, ``M``, ``h``) to
    (exponents (K, n_aug) int array, slice into the coefficient vector). ``coefficients(ρ)``
    gives all coefficients and their ρ-Jacobian.
    """

    n_vars: int
    items: dict
    coefficient_function: ca.Function
    degrees: dict

    def at(self, rho) -> tuple[np.ndarray, np.ndarray]:
        a, da = self.coefficient_function(np.asarray(rho, float))
        return np.asarray(a).ravel(), np.asarray(da).reshape(-1, len(np.atleast_1d(rho)))

    def degree(self, prefix: str) -> int:
        return max((d for k, d in self.degrees.items() if k.rstrip("0123456789_") == prefix), default=0)


def problem_polynomials(problem: Problem) -> PolynomialData:
    """Expand f, g, G = g R⁻¹ gᵀ, σσᵀ, L̂, M and ω's density h; :class:`NotPolynomial` if any is not."""
    s = problem.symbolic
    n, m = problem.n, problem.m
    names, exprs = [], []

    def add(name, e):
        names.append(name)
        exprs.append(e)

    for i in range(n):
        add(f"f{i}", s.f_phys[i])
        for a in range(m):
            add(f"g{i}_{a}", s.g_phys[i, a])
    G = s.g_phys @ ca.DM(np.linalg.inv(problem.control_weight)) @ s.g_phys.T
    Sig = s.sigma_phys @ s.sigma_phys.T if s.sigma_phys is not None else None
    for i in range(n):
        for k in range(i, n):
            add(f"G{i}_{k}", G[i, k])
            if Sig is not None:
                add(f"S{i}_{k}", Sig[i, k])
    add("L", s.L)
    if s.M is not None:
        add("M", s.M)
    if problem.weighting is not None:
        from ...backend import CasadiOps
        add("h", ca.SX(problem.weighting(s.xa, CasadiOps())))
    polys = expand(exprs, s.xa, s.rho)
    nv = problem.n_aug
    items, coefs, degrees, start = {}, [], {}, 0
    for name, p in zip(names, polys):
        keys = sorted(p)
        E = np.array([_decode(k, nv) for k in keys], dtype=np.int64).reshape(len(keys), nv)
        items[name] = (E, slice(start, start + len(keys)))
        degrees[name] = int(E.sum(1).max()) if len(keys) else 0
        coefs.extend(ca.SX(p[k]) for k in keys)
        start += len(keys)
    a = ca.vertcat(*coefs) if coefs else ca.SX.zeros(0, 1)
    fn = ca.Function("poly_coefficients", [s.rho], [a, ca.jacobian(a, s.rho)])
    return PolynomialData(nv, items, fn, degrees)
