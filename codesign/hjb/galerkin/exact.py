"""The Galerkin solver's projected equations integrated exactly, for polynomial problems.

Where f, g, σ, L̂, M (and ω's density) are polynomials in the state
(:func:`~codesign.hjb.galerkin.polynomial.problem_polynomials`), every entry of the projected HJB

    r_n(c, ρ) = ⟨χ_n, F(V_c)⟩,   F(V) = ½ tr(σσᵀ ∂²V) + fᵀ∂V − ¼ ∂Vᵀ G ∂V + L̂ − γV,

is an integral of a polynomial. F(V_c) is formed as a coefficient vector over the monomials
of its degree, and ⟨χ_n, x^b⟩ = Σ_t β_t E[x^{e_n + t + b}] is a fixed sparse matrix of closed-form
moments (:mod:`~codesign.hjb.galerkin.moments`), so

    r = Mχ F(V_c),   ∂r/∂c = Mχ Pᵀ,   P_j = 𝓛_u χ_j = ½ σσᵀ:∂²χ_j + (f − ½ G ∂V_c)ᵀ ∂χ_j − γ χ_j,

with no quadrature nodes at all: the cost grows with the number of basis functions and of
monomials, not like order^d. ∂r/∂ρ comes from the ρ-Jacobian of the coefficients, which the
expansion compiles once. The integrals are exact up to float64 round-off.
"""

from __future__ import annotations

from typing import Optional

import casadi as ca
import numpy as np
import scipy.sparse as sp

from ...domains import Ball
from ...problem import Problem
from .basis import value_expression, value_functions
from .system import LastPoint
from .moments import Monomials, PolyAlgebra, evaluate_monomials, moment_matrix, uniform_moments
from .polynomial import PolynomialData

__all__ = ["MomentSystem", "exact_degree", "bubble_exponents"]

#: Seed and number of the fixed samples of ω at which V ≥ 0 is checked (regulators), and how
#: many of them the simultaneous NLP constrains (at d = 8 all 2048 took 76 s against 12 s).
CHECK_SEED, CHECK_POINTS, NLP_CHECK_POINTS = 7, 2048, 512


def bubble_exponents(problem: Problem):
    """The bubble β as (exponents, coefficients) and its kind."""
    nv, n = problem.n_aug, problem.n
    if problem.is_regulator:
        return np.zeros((1, nv), np.int64), np.ones(1), "none"
    dom = problem.domain
    if isinstance(dom, Ball):
        E = np.zeros((n + 1, nv), np.int64)
        E[np.arange(1, n + 1), np.arange(n)] = 2
        return E, np.concatenate([[dom.radius**2], -np.ones(n)]), "ball"
    terms = {(0,) * nv: 1.0}
    for i in range(n):  # Π (x_i − l_i)(u_i − x_i) = Π (−x_i² + (l_i + u_i) x_i − l_i u_i)
        lo, hi = dom.lower[i], dom.upper[i]
        factor = {2: -1.0, 1: lo + hi, 0: -lo * hi}
        new: dict = {}
        for e, c in terms.items():
            for k, a in factor.items():
                if a:
                    ee = list(e)
                    ee[i] += k
                    new[tuple(ee)] = new.get(tuple(ee), 0.0) + c * a
        terms = new
    E = np.array(list(terms), np.int64)
    return E, np.array(list(terms.values())), "box"


def check_points(problem: Problem, order: int) -> tuple[np.ndarray, bool]:
    """Where V ≥ 0 is checked: the nodes of the order-``order`` tensor rule where there are at
    most :data:`CHECK_POINTS` of them (those of the nodal systems), else fixed samples of ω."""
    dom = problem.aug_domain
    if order ** dom.dim * (2 if isinstance(dom, Ball) else 1) <= CHECK_POINTS:
        return dom.quadrature(order)[0], False
    return problem.sample(np.random.default_rng(CHECK_SEED), CHECK_POINTS), True


def exact_degree(problem: Problem, exps, data: PolynomialData) -> int:
    """The total degree of the polynomials the exact system forms (F, the policy evaluation)."""
    Eb, _, _ = bubble_exponents(problem)
    degV = int(max(sum(e) for e in exps)) + int(Eb.sum(1).max())
    degV = max(degV, data.degrees.get("M", 0))
    df, dg, dG, dS, dL = (data.degree(k) for k in ("f", "g", "G", "S", "L"))
    cands = [degV, dL, df + degV - 1, dG + 2 * degV - 2, max(df, dg + 1) + degV - 1, 2 * dg + 2]
    if problem.is_stochastic:
        cands.append(dS + degV - 2)
    return max(cands)


class MomentSystem(LastPoint):
    """The projected equations of one (polynomial problem, basis), integrated exactly."""

    integration = "exact"

    def __init__(self, problem: Problem, exps: list, data: PolynomialData, check_order: int,
                 universe: Optional[Monomials] = None):
        pb = self.problem = problem
        self.exponents, self.data = exps, data
        n, nv, dom = pb.n, pb.n_aug, pb.aug_domain
        self.U = U = universe if universe is not None else Monomials(nv, exact_degree(pb, exps, data))
        self.alg = alg = PolyAlgebra(U, n)
        Eb, cb, self.bubble_kind = bubble_exponents(pb)
        E = np.asarray(exps, np.int64)
        nb = len(exps)
        cols = U.index((U.code(E)[:, None] + U.code(Eb)[None, :]).ravel())
        self.Chi = sp.csr_matrix((np.tile(cb, nb), (np.repeat(np.arange(nb), len(cb)), cols)), shape=(nb, U.size))
        self.Dchi = [sp.csr_matrix(alg.d(self.Chi, i)) for i in range(n)]
        self.stochastic = pb.is_stochastic
        self.D2chi = {(i, k): sp.csr_matrix(alg.d(self.Dchi[i], k)) for i in range(n) for k in range(i, n)} \
            if self.stochastic else {}
        supp = np.unique(self.Chi.indices)
        MU = moment_matrix(dom, U.exponents[supp], U.exponents)          # E[x^{u + b}]
        self.ChiMom = sp.csr_matrix(self.Chi[:, supp] @ MU)              # ⟨χ_n, x^b⟩
        self.moment_entries = int(MU.nnz)
        if pb.weighting is None:
            self.omega = uniform_moments(dom, U.exponents)
        else:
            Eh, sl = data.items["h"]
            h = data.at(pb.rho0)[0][sl]
            self.omega = (moment_matrix(dom, U.exponents, Eh) @ h) / (uniform_moments(dom, Eh) @ h)
        self.dI_dc = self.Chi @ self.omega
        self._idx = {k: U.index(U.code(Ek)) for k, (Ek, _) in data.items.items()}
        X, sampled = check_points(pb, check_order)
        self.nodes = X.T
        self.n_nodes = 0
        self._Phi = Phi = evaluate_monomials(X, U.exponents[supp]) @ self.Chi[:, supp].T   # (N, nb)
        if sampled:  # the NLP's V ≥ 0 rows: fewer (a dense block of the KKT matrix); the check keeps all
            X, Phi = X[:NLP_CHECK_POINTS], Phi[:NLP_CHECK_POINTS]
        c = ca.SX.sym("c", nb)
        V, _, _ = value_expression(pb, exps, c)
        self.value_fns = value_functions(pb, V, c)
        cm, rm = ca.MX.sym("c", nb), ca.MX.sym("rho", pb.l)
        Vn = ca.mtimes(ca.DM(Phi), cm)
        if pb.symbolic.M is not None:
            s = pb.symbolic
            Mf = ca.Function("M", [s.xa, s.rho], [s.M]).map(len(X))
            Vn = Vn + Mf(ca.DM(X.T), rm).T
        self.values = ca.Function("galerkin_V_check", [cm, rm], [Vn.T])  # (for the NLP)
        self._residual_cb = _ResidualCallback(self)
        cx, rx = ca.MX.sym("c", nb), ca.MX.sym("rho", pb.l)
        a = data.coefficient_function(rx)[0]
        I = ca.dot(ca.DM(self.dI_dc), cx)
        if "M" in data.items:
            EM, sl = data.items["M"]
            I = I + ca.dot(ca.DM(self.omega[self._idx["M"]]), a[sl.start:sl.stop])
        self.residual = ca.Function("galerkin_r", [cx, rx], [self._residual_cb(ca.vertcat(cx, rx)), I])
        self.info = {"integration": "exact", "monomials": U.size, "moment_entries": self.moment_entries}

    def check_values(self, c, rho) -> np.ndarray:
        """V at all the check points (regulators: M = 0)."""
        V = self._Phi @ np.asarray(c, float)
        return V + self.problem.M(self.nodes.T, rho) if self.problem.symbolic.M is not None else V

    # ------------------------------------------------------------------ data at ρ
    def _data(self, rho):
        a, da = self.data.at(rho)
        Us = self.U.size
        vec, dvec = {}, {}
        for k, (E, sl) in self.data.items.items():
            if not len(E):  # identically zero: absent (a dense vector per empty entry of g, G, σσᵀ cost GBs)
                continue
            v = np.zeros(Us)
            v[self._idx[k]] = a[sl]
            dv = np.zeros((da.shape[1], Us))
            dv[:, self._idx[k]] = da[sl].T
            vec[k], dvec[k] = v, dv
        return vec, dvec

    @staticmethod
    def _sym(d, name, i, k):
        key = f"{name}{min(i, k)}_{max(i, k)}"
        return d.get(key)

    def _closed_loop(self, vec, dV):
        """w_i = Σ_k G_ik ∂_kV (so that f − ½w is the closed-loop drift)."""
        n = self.problem.n
        out = []
        for i in range(n):
            w = np.zeros(self.U.size)
            for k in range(n):
                G = self._sym(vec, "G", i, k)
                if G is not None and np.any(G):
                    w += self.alg.mul(G, dV[k])
            out.append(w)
        return out

    def _second(self, vec, h):
        """½ σσᵀ : ∂²h for a polynomial h (dense)."""
        n, alg = self.problem.n, self.alg
        out = np.zeros(self.U.size)
        for i in range(n):
            hi = alg.d(h, i)
            for k in range(i, n):
                S = self._sym(vec, "S", i, k)
                if S is not None and np.any(S):
                    out += (0.5 if i == k else 1.0) * alg.mul(S, alg.d(hi, k))
        return out

    def _generator_jacobian(self, vec, drift) -> np.ndarray:
        """⟨χ_n, 𝓛 χ_j⟩ with 𝓛χ = ½ σσᵀ:∂²χ + driftᵀ∂χ − γχ, term by term (so that only one
        term's rows, a sparse nb × U matrix, exist at a time)."""
        n, alg, M = self.problem.n, self.alg, self.ChiMom
        J = -self.problem.discount * (M @ self.Chi.T).toarray()
        for i in range(n):
            if np.any(drift[i]):
                J += (M @ alg.mul_rows(self.Dchi[i], drift[i]).T).toarray()
        for (i, k), D2 in self.D2chi.items():
            S = self._sym(vec, "S", i, k)
            if S is not None and np.any(S):
                J += (0.5 if i == k else 1.0) * (M @ alg.mul_rows(D2, S).T).toarray()
        return J

    def _apply(self, vec, drift, h):
        """𝓛 h = ½ σσᵀ:∂²h + driftᵀ∂h − γh for a dense polynomial h."""
        out = -self.problem.discount * h
        for i in range(self.problem.n):
            out = out + self.alg.mul(drift[i], self.alg.d(h, i))
        return out + (self._second(vec, h) if self.stochastic else 0)

    # ------------------------------------------------------------------ the equations
    def _evaluate(self, c, rho):
        """r, ∂r/∂c, ∂r/∂ρ, I, ∂I/∂c, ∂I/∂ρ in float64 (:class:`LastPoint` keeps the last)."""
        pb, alg, n = self.problem, self.alg, self.problem.n
        vec, dvec = self._data(rho)
        zero = np.zeros(self.U.size)
        V = np.asarray(self.Chi.T @ np.asarray(c, float)).ravel() + vec.get("M", zero)
        dV = [alg.d(V, i) for i in range(n)]
        w = self._closed_loop(vec, dV)
        f = [vec.get(f"f{i}", zero) for i in range(n)]
        F = vec.get("L", zero) - pb.discount * V + sum(alg.mul(dV[i], f[i] - 0.25 * w[i]) for i in range(n))
        if self.stochastic:
            F = F + self._second(vec, V)
        fcl = [f[i] - 0.5 * w[i] for i in range(n)]
        r = self.ChiMom @ F
        Jc = self._generator_jacobian(vec, fcl)
        l = pb.l
        Fr = np.zeros((l, self.U.size))
        for j in range(l):
            dj = {k: v[j] for k, v in dvec.items()}
            wj = self._closed_loop(dj, dV)
            Fj = dj.get("L", zero) + sum(alg.mul(dV[i], dj.get(f"f{i}", zero) - 0.25 * wj[i]) for i in range(n))
            if self.stochastic:
                Fj = Fj + self._second(dj, V)
            if "M" in dj:
                Fj = Fj + self._apply(vec, fcl, dj["M"])
            Fr[j] = Fj
        dr = np.asarray(self.ChiMom @ Fr.T)
        dI_dr = np.array([self.omega @ dvec["M"][j] for j in range(l)]) if "M" in dvec else np.zeros(l)
        return r, Jc, dr, float(self.omega @ V), self.dI_dc, dI_dr

    def policy_evaluation(self, rho, K):
        """The projected generalised HJB of u = −Kx, linear in c: (r at c = 0, ∂r/∂c)."""
        pb, alg, n = self.problem, self.alg, self.problem.n
        vec, _ = self._data(rho)
        zero = np.zeros(self.U.size)
        lin = []
        for a in range(pb.m):  # u_a = −Σ_i K_ai x_i
            u = np.zeros(self.U.size)
            for i in range(n):
                e = np.zeros((1, pb.n_aug), np.int64)
                e[0, i] = 1
                u[self.U.index(self.U.code(e))] -= K[a, i]
            lin.append(u)
        drift = [vec.get(f"f{i}", zero) + sum(alg.mul(vec[f"g{i}_{a}"], lin[a]) for a in range(pb.m)
                                              if f"g{i}_{a}" in vec) for i in range(n)]
        R = pb.control_weight
        b = vec.get("L", zero) + sum(R[a, a2] * alg.mul(lin[a], lin[a2]) for a in range(pb.m) for a2 in range(pb.m) if R[a, a2])
        if "M" in vec:
            b = b + self._apply(vec, drift, vec["M"])
        return self.ChiMom @ b, self._generator_jacobian(vec, drift)


class _ResidualCallback(ca.Callback):
    """r(c, ρ) of a :class:`MomentSystem` for the simultaneous NLP: input [c; ρ], output r,
    with its Jacobian [∂r/∂c, ∂r/∂ρ] from the same evaluation (a second Callback)."""

    def __init__(self, system: MomentSystem):
        ca.Callback.__init__(self)
        self.system = system
        self.nb, self.l = len(system.exponents), system.problem.l
        self.construct("galerkin_exact_r", {})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.nb + self.l, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self.nb, 1)

    def eval(self, arg):
        z = np.asarray(arg[0]).ravel()
        return [ca.DM(self.system.evaluate(z[: self.nb], z[self.nb:])[0])]

    def has_jacobian(self):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jacobian = _ResidualJacobian(self, name, opts)  # kept referenced: CasADi does not own it, and a freed one crashes it
        return self._jacobian


class _ResidualJacobian(ca.Callback):
    def __init__(self, parent: _ResidualCallback, name, opts):
        ca.Callback.__init__(self)
        self.parent = parent
        self.construct(name, opts)

    def get_n_in(self):
        return 2

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        p = self.parent
        return ca.Sparsity.dense(p.nb + p.l, 1) if i == 0 else ca.Sparsity.dense(p.nb, 1)

    def get_sparsity_out(self, i):
        p = self.parent
        return ca.Sparsity.dense(p.nb, p.nb + p.l)

    def eval(self, arg):
        p = self.parent
        z = np.asarray(arg[0]).ravel()
        _, Jc, dr = p.system.evaluate(z[: p.nb], z[p.nb:])[:3]
        return [ca.DM(np.hstack([Jc, dr]))]
