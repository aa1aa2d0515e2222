"""The Galerkin solver's projected equations on the nodes of a rule, in NumPy (deterministic problems).

The same equations as :mod:`~codesign.hjb.galerkin.system`, r_n = Σ_k w_k χ_n(x_k) F(V_c)(x_k),
but with the basis and its first derivatives tabulated at the nodes once (N × nb and n × N × nb
arrays) and the problem's f, G = g R⁻¹ gᵀ, L̂, M and their ρ-derivatives evaluated at the nodes
once per design by compiled CasADi functions. The c-Jacobian is one (nb × N)(N × nb) product:

    ∂r/∂c = Ψ_w [Σ_i (f − ½ G ∂V_c)_i ∘ ∂_iχ − γχ],   Ψ_w = (w ∘ χ)ᵀ.

Its memory is about 8 bytes × N × nb × (n + 3), against the CasADi nodal build's ~600 bytes ×
N × nb × (n + 1): it is what makes the Sobol' rule usable for non-polynomial problems beyond
d = 5. Stochastic problems keep the CasADi nodal build (the Hessian term).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ...problem import Problem
from .basis import value_expression, value_functions
from .exact import NLP_CHECK_POINTS, _ResidualCallback, bubble_exponents
from .moments import evaluate_monomials
from .system import LastPoint, half_net_estimate

__all__ = ["NumericNodalSystem", "BYTES_PER_NODE_BASIS"]

#: Memory per node × basis function × (n + 3) of the tabulated basis (float64).
BYTES_PER_NODE_BASIS = 8


class NumericNodalSystem(LastPoint):
    """Projected equations of a deterministic problem on a rule, evaluated with NumPy."""

    def __init__(self, problem: Problem, exps: list, rule, info: dict):
        pb = self.problem = problem
        n, nb = pb.n, len(exps)
        self.exponents = exps
        X, w, wI = rule
        self.nodes, self.weights, self.omega_weights = X.T, w, wI
        self.n_nodes = len(w)
        self.integration = info["integration"]
        self.info = dict(info)
        Eb, cb, self.bubble_kind = bubble_exponents(pb)
        E = np.asarray(exps, np.int64)
        mono = evaluate_monomials(X, E)                                    # (N, nb)
        beta = evaluate_monomials(X, Eb) @ cb                               # (N,)
        self.Phi = beta[:, None] * mono
        dbeta = [evaluate_monomials(X, _lower(Eb, i)) @ (cb * Eb[:, i]) for i in range(n)]
        self.dPhi = np.stack([dbeta[i][:, None] * mono + beta[:, None] * (evaluate_monomials(X, _lower(E, i)) * E[:, i])
                              for i in range(n)])                           # (n, N, nb)
        self.Psi_w = (self.Phi * w[:, None]).T                              # (nb, N)
        s = pb.symbolic
        G = s.g_phys @ ca.DM(np.linalg.inv(pb.control_weight)) @ s.g_phys.T
        M = s.M if s.M is not None else ca.SX(0)
        outs = [s.f_phys, ca.vec(G), s.L, M, ca.vec(s.g_phys)]
        jac = [ca.jacobian(ca.vec(o), s.rho) for o in outs[:4]]
        if pb.is_bounded:  # ∂g/∂ρ, a(ρ) and ∂a/∂ρ for the saturated Hamiltonian
            jac += [ca.jacobian(ca.vec(s.g_phys), s.rho), s.u_max, ca.jacobian(s.u_max, s.rho)]
        self._data_fn = ca.Function("nodal_data", [s.xa, s.rho], outs + jac).map(self.n_nodes)
        gradM = ca.gradient(M, s.x) if s.M is not None else ca.SX.zeros(n, 1)
        self._M_fn = ca.Function("nodal_M", [s.xa, s.rho], [gradM, ca.jacobian(gradM, s.rho)]).map(self.n_nodes)
        c = ca.SX.sym("c", nb)
        V, _, _ = value_expression(pb, exps, c)
        self.value_fns = value_functions(pb, V, c)
        cm, rm = ca.MX.sym("c", nb), ca.MX.sym("rho", pb.l)
        sub = slice(0, min(self.n_nodes, NLP_CHECK_POINTS)) if self.integration == "sobol" else slice(None)
        Vn = ca.mtimes(ca.DM(self.Phi[sub]), cm)
        if s.M is not None:
            Mf = ca.Function("M", [s.xa, s.rho], [s.M]).map(len(X[sub]))
            Vn = Vn + Mf(ca.DM(X[sub].T), rm).T
        self.values = ca.Function("galerkin_V_nodes", [cm, rm], [Vn.T])
        self._residual_cb = _ResidualCallback(self)
        cx, rx = ca.MX.sym("c", nb), ca.MX.sym("rho", pb.l)
        self._IM = ca.Function("IM", [s.xa, s.rho], [M]).map(self.n_nodes)
        I = ca.dot(ca.DM(self.Phi.T @ wI), cx) + (ca.mtimes(self._IM(ca.DM(X.T), rx), ca.DM(wI)) if s.M is not None else 0)
        self.residual = ca.Function("galerkin_r", [cx, rx], [self._residual_cb(ca.vertcat(cx, rx)), I])

    # ------------------------------------------------------------------ data at ρ
    def _data(self, rho):
        """The problem's functions at the nodes at ρ, kept for the last ρ: a solve evaluates the
        equations at one design many times (each Newton step, the checks, the gradient), and
        the CasADi outputs' conversion to NumPy is most of the cost of one evaluation."""
        key = np.asarray(rho, float).tobytes()
        if getattr(self, "_data_key", None) != key:
            self._data_value, self._data_key = self._tabulate(rho), key
        return self._data_value

    def _tabulate(self, rho):
        pb, n, l, N = self.problem, self.problem.n, self.problem.l, self.n_nodes
        out = [np.asarray(v) for v in self._data_fn(self.nodes, np.asarray(rho, float))]
        f, G, L, M, g = out[:5]
        d = {"f": f.T, "G": G.T.reshape(N, n, n), "L": L.ravel(), "M": M.ravel(), "g": g.T.reshape(N, pb.m, n)}
        jf, jG, jL, jM = out[5:9]
        d["df"] = jf.reshape(n, N, l).transpose(2, 1, 0)                    # (l, N, n)
        d["dG"] = jG.reshape(n * n, N, l).transpose(2, 1, 0).reshape(l, N, n, n)
        d["dL"] = jL.reshape(N, l).T
        d["dM"] = jM.reshape(N, l).T
        if pb.is_bounded:
            jg, a, ja = out[9:]
            d["dg"] = jg.reshape(n, pb.m, N, l).transpose(3, 2, 1, 0)         # (l, N, m, n)
            d["a"] = a.T.reshape(N, pb.m)
            d["da"] = ja.reshape(pb.m, N, l).transpose(2, 1, 0)                # (l, N, m)
        gM, jgM = (np.asarray(v) for v in self._M_fn(self.nodes, np.asarray(rho, float)))
        d["gradM"] = gM.T                                                   # (N, n)
        d["dgradM"] = jgM.reshape(n, N, l).transpose(2, 1, 0)               # (l, N, n)
        return d

    def _jacobian(self, drift) -> np.ndarray:
        """Ψ_w [Σ_i drift_i ∘ ∂_iχ − γχ] (nb × nb)."""
        A = np.multiply(self.Phi, -self.problem.discount)
        for i in range(self.problem.n):
            A += drift[:, i:i + 1] * self.dPhi[i]
        return self.Psi_w @ A

    # ------------------------------------------------------------------ the equations
    def _at_nodes(self, c, d):
        """V, ∂ₓV, −½G∂ₓV (the closed loop's g u) and the HJB residual F at the nodes."""
        V = self.Phi @ c + d["M"]
        dV = np.einsum("inj,j->ni", self.dPhi, c) + d["gradM"]               # (N, n)
        if self.problem.is_bounded:  # the actuator's min_u W(u) + uᵀgᵀ∂V and its control
            act = self.problem.actuator
            sg = np.einsum("nmi,ni->nm", d["g"], dV)
            gu = np.einsum("nmi,nm->ni", d["g"], act.law(sg, d["a"]))
            F = np.sum(d["f"] * dV, 1) + act.hamiltonian_min(sg, d["a"]) + d["L"] - self.problem.discount * V
            return V, dV, gu, F
        w = np.einsum("nik,nk->ni", d["G"], dV)
        F = np.sum(d["f"] * dV, 1) - 0.25 * np.sum(dV * w, 1) + d["L"] - self.problem.discount * V
        return V, dV, -0.5 * w, F

    def _control_drho(self, d, dV):
        """∂_ρ of the control terms at fixed ∂ₓV, (l, N): −¼∂Vᵀ∂G∂V, or for bounded inputs
        uᵀ∂gᵀ∂V + Σ_i ∂_{a_i}min · ∂a_i/∂ρ."""
        if not self.problem.is_bounded:
            return -0.25 * np.einsum("ni,lnik,nk->ln", dV, d["dG"], dV)
        act = self.problem.actuator
        sg = np.einsum("nmi,ni->nm", d["g"], dV)
        u = act.law(sg, d["a"])
        return (np.einsum("nm,lnmi,ni->ln", u, d["dg"], dV)
                + np.einsum("nm,lnm->ln", act.hamiltonian_min_da(sg, d["a"]), d["da"]))

    def _evaluate(self, c, rho):
        """r, ∂r/∂c, ∂r/∂ρ, I, ∂I/∂c, ∂I/∂ρ in float64 (:class:`LastPoint` keeps the last)."""
        d = self._data(rho)
        gam = self.problem.discount
        V, dV, gu, F = self._at_nodes(c, d)
        fcl = d["f"] + gu
        r = self.Psi_w @ F
        Jc = self._jacobian(fcl)
        Fr = (np.einsum("lni,ni->ln", d["df"], dV) + self._control_drho(d, dV)
              + d["dL"] + np.einsum("ni,lni->ln", fcl, d["dgradM"]) - gam * d["dM"])
        dr = self.Psi_w @ Fr.T
        wI = self.omega_weights
        return r, Jc, dr, float(wI @ V), self.Phi.T @ wI, d["dM"] @ wI

    def policy_evaluation(self, rho, K):
        """The projected generalised HJB of u = −Kx: (r at c = 0, ∂r/∂c)."""
        pb, d = self.problem, self._data(rho)
        x = self.nodes.T[:, : pb.n]
        u = -x @ np.asarray(K).T                                            # (N, m)
        if pb.is_bounded:  # the linear law within the bounds
            u = pb.actuator.saturate(u, d["a"])
            W = pb.actuator.cost(u, d["a"]) if pb.actuator.kind == "tanh" else \
                np.einsum("na,ab,nb->n", u, pb.control_weight, u)
        else:
            W = np.einsum("na,ab,nb->n", u, pb.control_weight, u)
        drift = d["f"] + np.einsum("nmi,nm->ni", d["g"], u)
        b = d["L"] + W + np.sum(drift * d["gradM"], 1) - pb.discount * d["M"]
        return self.Psi_w @ b, self._jacobian(drift)

    def check_values(self, c, rho) -> np.ndarray:
        return self.Phi @ np.asarray(c, float) + self._data(rho)["M"]

    def error_estimate(self, c, rho) -> dict:
        """:func:`~codesign.hjb.galerkin.system.half_net_estimate` at the solution c."""
        c = np.asarray(c, float)
        V, _, _, F = self._at_nodes(c, self._data(rho))
        return half_net_estimate(self.Phi.T, self.weights, self.omega_weights, F, V, self.evaluate(c, rho)[1])


def _lower(E, i):
    """Exponents with e_i lowered by one (clipped at 0; those rows carry a zero factor)."""
    out = np.array(E, np.int64, copy=True)
    out[:, i] = np.maximum(out[:, i] - 1, 0)
    return out
