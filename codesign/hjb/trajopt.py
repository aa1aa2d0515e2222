"""The open-loop baseline: direct trajectory optimisation from sampled initial states.

This is the classic simultaneous co-design formulation that the paper argues against
(its §I): instead of the value function, V(ρ, x0) is replaced by the optimal cost of an
open-loop trajectory from each initial state x0 of a fixed set drawn from ω,

    V_ol(ρ, x0) = min_u  Σ_s w_s [ ∫₀ᵀ e^{−γt} (L̂(x_s) + uᵀRu) dt + e^{−γT} (x_s(T)ᵀ P x_s(T) + c) ],

over a horizon T with the LQR terminal cost of the linearisation at the origin
(P(ρ, φ) the stabilising solution of the discounted Riccati equation, c = tr(σσᵀP)/γ).
The scenarios s share one control u(t) per initial state: the uncertain parameters φ at
Gauss nodes (weights w_s) and, for stochastic problems, fixed Brownian increments
(sample average, Euler–Maruyama on the same grid). An open-loop control cannot react
to the noise or to φ, which is exactly the weakness the paper points out; for
deterministic problems without φ, V_ol converges to V as T grows and the grid is refined.

Discretisation: Hermite–Simpson collocation (separated form, midpoint states and
controls) on a time grid graded towards t = 0, where the trajectories move fastest.
The Riccati equation enters the NLP as equality constraints on P = LLᵀ (diag L ≥ 0), so
P and its dependence on ρ are exact in both strategies.

* nested: one NLP in the trajectories with ρ as a parameter; d∫V_ol/dρ is the envelope
  gradient, the NLP's parameter multiplier λ_ρ (IPOPT with exact Hessians, tight tol);
* simultaneous: one NLP in ρ and every trajectory together.

Exit-time problems (boundary cost M on ∂𝕏, every stochastic problem here) use single
shooting instead: Euler–Maruyama (stochastic) or RK4 (deterministic) steps with the
controls u_k as the only unknowns, and the exit replaced by a smoothed survival weight
s_{k+1} = s_k · sigmoid(dist(x_{k+1}, ∂𝕏)/ε), ε = ``smoothing`` × the domain's half-width:

    cost = Σ_k s_k h_k e^{−γt_k} ℓ(x_k, u_k) + Σ_k (s_k − s_{k+1}) e^{−γt_{k+1}} M(π(x_{k+1})) + s_K e^{−γT} V_T(x_K),

with π the projection onto ∂𝕏, and V_T, for paths still inside at T, the LQR value
xᵀPx + c of the linearisation (γ > 0; P by Riccati constraints as above) or M(π(x_T)). The exact
indicator is not differentiable; the smoothing is part of this baseline's error, as
are the step and the finite scenario set. This is the sample-average open-loop method
the paper criticises: one control sequence per initial state for all noise paths.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Optional

import casadi as ca
import numpy as np

from ..domains import Ball, gauss_legendre_box
from ..errors import SolverNotApplicableError
from ..problem import Problem
from .base import HJBSolution, HJBSolver, SimultaneousNLP, ValueFunction
from .riccati import riccati_constraints

__all__ = ["TrajoptSolver", "OpenLoopValue"]


class OpenLoopValue(ValueFunction):
    """Optimal open-loop costs at the initial states, with the controls that achieve them.

    It is not a function of x: ``value`` answers only at the initial states, and there
    is no gradient (no feedback law). :mod:`codesign.simulate` replays the controls.
    """

    def __init__(self, rho, nodes, weights, values, times, controls, piecewise_constant=False):
        self.rho = np.asarray(rho, float)
        self.nodes = np.asarray(nodes, float)
        self.weights = np.asarray(weights, float)
        self.values = np.asarray(values, float)
        self.times = np.asarray(times, float)
        self.controls = np.asarray(controls, float)  # (N, K + 1, m) at the grid points
        #: True: u is held on each step (shooting); False: linear between grid points (collocation)
        self.piecewise_constant = bool(piecewise_constant)

    def value(self, X):
        X = np.atleast_2d(np.asarray(X, float))
        out = np.empty(len(X))
        for k, x in enumerate(X):
            hit = np.flatnonzero(np.all(np.abs(self.nodes - x) <= 1e-12 * (1 + np.abs(x)), axis=1))
            if not len(hit):
                raise ValueError("an open-loop solution is known only at its initial states (see .nodes)")
            out[k] = self.values[hit[0]]
        return out

    def gradient(self, X):
        raise NotImplementedError("an open-loop solution has no value-function gradient (no feedback law)")

    def hessian(self, X):
        raise NotImplementedError("an open-loop solution has no value-function Hessian")

    def to_dict(self):
        return {"kind": "trajopt", "rho": self.rho.tolist(), "nodes": self.nodes.tolist(),
                "weights": self.weights.tolist(), "values": self.values.tolist(), "times": self.times.tolist(),
                "controls": self.controls.tolist(), "piecewise_constant": self.piecewise_constant}

    @classmethod
    def from_dict(cls, d):
        return cls(d["rho"], d["nodes"], d["weights"], d["values"], d["times"], d["controls"],
                   d.get("piecewise_constant", False))


@dataclass(frozen=True)
class TrajoptSolver(HJBSolver):
    """Open-loop direct collocation over initial states from ω (the baseline).

    Parameters
    ----------
    horizon
        T (0: 10 for regulators, where the LQR terminal cost accounts for the rest of
        the infinite horizon; 3 for exit-time problems).
    intervals
        Collocation intervals, or shooting steps, K on [0, T] (0: 50 for regulators,
        150 for exit-time problems).
    grading
        The grid t_k = T (e^{βk/K} − 1)/(e^β − 1) with β = grading (0: uniform).
    nodes_per_dim
        Initial states: the tensor Gauss rule of ω with this many nodes per dimension
        when the problem is deterministic and n ≤ 3.
    n_states
        Otherwise, this many samples of ω (equal weights); 0: 64, or 16 for stochastic
        problems (each state carries ``n_scenarios`` paths).
    phi_order
        Gauss nodes per uncertain parameter φ (scenarios sharing the control).
    n_scenarios
        Stochastic problems: Brownian paths per initial state (sample average).
    smoothing
        Exit-time problems: the half-width ε of the survival step, relative to the
        domain's half-width (radius of a ball).
    seed
        Seeds the initial-state samples and the Brownian increments.
    tol, max_iter
        IPOPT settings of the inner NLP.
    """

    horizon: float = 0.0
    intervals: int = 0
    grading: float = 3.0
    nodes_per_dim: int = 8
    n_states: int = 0
    phi_order: int = 3
    n_scenarios: int = 8
    smoothing: float = 0.01
    seed: int = 0
    tol: float = 1e-10
    max_iter: int = 3000

    name = "trajopt"

    # ------------------------------------------------------------------ checks
    def check_applicable(self, problem: Problem) -> None:
        bad = SolverNotApplicableError
        if int(self.n_states) < 0:
            raise bad(f"trajopt: n_states must be ≥ 1 (0: automatic), got {self.n_states!r}")
        for name in ("nodes_per_dim", "phi_order", "n_scenarios", "max_iter"):
            if int(getattr(self, name)) < 1:
                raise bad(f"trajopt: {name} must be ≥ 1, got {getattr(self, name)!r}")
        if int(self.intervals) < 0 or (self.intervals and int(self.intervals) < 1):
            raise bad(f"trajopt: intervals must be ≥ 1 (0: automatic), got {self.intervals!r}")
        if not (self.horizon >= 0 and self.grading >= 0 and self.tol > 0 and self.smoothing > 0):
            raise bad("trajopt: horizon must be ≥ 0 (0: automatic), tol and smoothing positive, grading ≥ 0")
        n_x0 = self.nodes_per_dim ** problem.n if self._uses_rule(problem) else self._N(problem)
        size = n_x0 * self._n_scenarios(problem) * self._K(problem) * 2 * (problem.n_aug + problem.m)
        if size > 3e6:
            raise bad(f"trajopt: {n_x0} initial states × {self._n_scenarios(problem)} scenarios × "
                      f"{self.intervals} intervals make about {size:.2g} NLP variables (limit 3e6); "
                      "lower nodes_per_dim, n_states, n_scenarios or intervals")

    def _uses_rule(self, problem):
        return not problem.is_stochastic and problem.n <= 3

    def _N(self, problem) -> int:
        return int(self.n_states) or (16 if problem.is_stochastic else 64)

    def _T(self, problem) -> float:
        return float(self.horizon) or (10.0 if problem.is_regulator else 3.0)

    def _K(self, problem) -> int:
        return int(self.intervals) or (50 if problem.is_regulator else 150)

    def _n_scenarios(self, problem):
        return self.phi_order ** problem.p * (self.n_scenarios if problem.is_stochastic else 1)

    # ------------------------------------------------------------------ data
    def initial_states(self, problem: Problem):
        """Initial states (N, n) and their probability weights (N,)."""
        if self._uses_rule(problem):
            X, w = problem.domain.quadrature(self.nodes_per_dim)
        else:
            X = problem.domain.sample(np.random.default_rng(self.seed), self._N(problem))
            w = np.full(len(X), 1.0 / len(X))
        if problem.p:  # the density h of ω may depend on x only; φ is handled by scenarios
            h = problem.weight_density(np.hstack([X, np.zeros((len(X), problem.p))]))
        else:
            h = problem.weight_density(X)
        w = w * h
        return X, w / w.sum()

    def grid(self, problem: Problem) -> np.ndarray:
        K, T, b = self._K(problem), self._T(problem), self.grading
        if not problem.is_regulator:
            b = 0.0  # shooting: uniform steps (Euler–Maruyama increments of equal variance)
        s = np.arange(K + 1) / K
        return T * s if b == 0 else T * np.expm1(b * s) / math.expm1(b)

    def _scenarios(self, problem: Problem):
        """φ values (S, p), weights (S,) and Brownian increments (S, K, w) or None."""
        if problem.p:
            lo = [u.low for u in problem.uncertain]
            hi = [u.high for u in problem.uncertain]
            phis, pw = gauss_legendre_box(lo, hi, self.phi_order)
        else:
            phis, pw = np.zeros((1, 0)), np.ones(1)
        if not problem.is_stochastic:
            return phis, pw, None
        S = self.n_scenarios
        t = self.grid(problem)
        wdim = problem.symbolic.sigma.shape[1]
        rng = np.random.default_rng(self.seed + 1)
        dW = rng.standard_normal((S, len(t) - 1, wdim)) * np.sqrt(np.diff(t))[None, :, None]
        phis = np.repeat(phis, S, axis=0)
        pw = np.repeat(pw, S) / S
        dW = np.tile(dW, (len(phis) // S, 1, 1))
        return phis, pw, dW

    # ------------------------------------------------------------------ the NLP
    def _dynamics(self, problem: Problem):
        s = problem.symbolic
        n, na, m, p = problem.n, problem.n_aug, problem.m, problem.p
        R = ca.DM(problem.control_weight)
        xs, us = ca.SX.sym("x", na), ca.SX.sym("u", m)
        args = [xs[:n], xs[n:], s.rho] if p else [xs, s.rho]
        f = s.functions["drift"](*args)
        g = s.functions["input_matrix"](*args)
        F = ca.Function("F", [xs, us, s.rho], [f + g @ us])
        ell = ca.Function("ell", [xs, us, s.rho], [s.functions["state_cost"](*args) + ca.bilin(R, us, us)])
        sig = ca.Function("sigma", [xs, s.rho], [s.functions["diffusion"](*args)]) if problem.is_stochastic else None
        M = ca.Function("M", [xs, s.rho], [s.functions["terminal_cost"](*args)]) if not problem.is_regulator else None
        return F, ell, sig, M

    def _build(self, problem: Problem, rho):
        """Variables, constraints and the ω-weighted cost for a symbolic ρ (SX or MX)."""
        if problem.is_regulator:
            return self._build_collocation(problem, rho)
        return self._build_shooting(problem, rho)

    def _build_collocation(self, problem: Problem, rho):
        """Regulators: Hermite–Simpson trajectories and the LQR terminal cost (SX)."""
        s = problem.symbolic
        n, na, m, p = problem.n, problem.n_aug, problem.m, problem.p
        gamma = problem.discount
        F, ell, _, _ = self._dynamics(problem)
        X0, w0 = self.initial_states(problem)
        phis, pw, _ = self._scenarios(problem)
        t = self.grid(problem)
        h = np.diff(t)
        K = len(h)

        # Riccati: one P = LLᵀ per distinct φ node
        A, B, Q, q0, Sig = s.lq_expressions
        R_inv = ca.DM(np.linalg.inv(problem.control_weight))
        distinct = {tuple(ph): None for ph in phis}
        w_all, g_all, P_of = [], [], {}
        lbw, ubw = [], []
        for j, ph in enumerate(distinct):
            sub = (lambda e: ca.substitute(ca.substitute(e, s.rho, rho), s.phi, ca.DM(ph))) if p else \
                (lambda e: ca.substitute(e, s.rho, rho))
            Aj, Bj, Qj = (sub(e) for e in (A, B, Q))
            lv, P, ric, lower = riccati_constraints(Aj, Bj, Qj, R_inv, gamma, f"L{j}")
            g_all.append(ric)
            w_all.append(lv)
            lbw += lower.tolist()
            ubw += [np.inf] * len(lower)
            P_of[ph] = P

        node_costs = []
        for i, x0 in enumerate(X0):
            U = ca.SX.sym(f"U{i}", m, K + 1)
            Um = ca.SX.sym(f"Um{i}", m, K)  # Hermite–Simpson midpoint controls
            w_all += [ca.vec(U), ca.vec(Um)]
            lbw += [-np.inf] * (m * (2 * K + 1))
            ubw += [np.inf] * (m * (2 * K + 1))
            cost_i = 0
            for sc, (ph, ws) in enumerate(zip(phis, pw)):
                Xv = ca.SX.sym(f"X{i}_{sc}", na, K)
                Xm = ca.SX.sym(f"Xm{i}_{sc}", na, K)
                w_all += [ca.vec(Xv), ca.vec(Xm)]
                lbw += [-np.inf] * (2 * na * K)
                ubw += [np.inf] * (2 * na * K)
                Xall = ca.horzcat(ca.DM(np.concatenate([x0, ph])), Xv)
                cost = 0
                for k in range(K):
                    xk, xk1, xm = Xall[:, k], Xall[:, k + 1], Xm[:, k]
                    uk, uk1, um = U[:, k], U[:, k + 1], Um[:, k]
                    Fk, Fk1, Fm = F(xk, uk, rho), F(xk1, uk1, rho), F(xm, um, rho)
                    g_all.append(xm - 0.5 * (xk + xk1) - h[k] / 8 * (Fk - Fk1))
                    g_all.append(xk1 - xk - h[k] / 6 * (Fk + 4 * Fm + Fk1))
                    tm = 0.5 * (t[k] + t[k + 1])
                    cost += h[k] / 6 * (math.exp(-gamma * t[k]) * ell(xk, uk, rho)
                                        + 4 * math.exp(-gamma * tm) * ell(xm, um, rho)
                                        + math.exp(-gamma * t[k + 1]) * ell(xk1, uk1, rho))
                xT = Xall[:n, K]
                cost += math.exp(-gamma * t[K]) * ca.bilin(P_of[tuple(ph)], xT, xT)
                cost_i += float(ws) * cost
            node_costs.append(cost_i)
        costs = ca.vertcat(*node_costs)
        return {"kind": "collocation", "w": ca.vertcat(*w_all), "g": ca.vertcat(*g_all), "costs": costs,
                "integral": ca.dot(ca.DM(w0), costs), "lbw": np.array(lbw), "ubw": np.array(ubw), "X0": X0,
                "w0": w0, "t": t, "F": F, "distinct": list(distinct), "phis": phis, "ipopt": {}}

    def _build_shooting(self, problem: Problem, rho):
        """Exit-time problems: controls only, Euler–Maruyama/RK4 steps, smoothed survival (MX over a map)."""
        n, na, m = problem.n, problem.n_aug, problem.m
        gamma = problem.discount
        F, ell, sig, Mf = self._dynamics(problem)
        X0, w0 = self.initial_states(problem)
        phis, pw, dW = self._scenarios(problem)
        t = self.grid(problem)
        h = np.diff(t)
        K = len(h)
        dom = problem.domain
        wdim = 0 if dW is None else dW.shape[2]

        xa0 = ca.SX.sym("xa0", na)
        Uv = ca.SX.sym("U", m, K)
        Wv = ca.SX.sym("dW", max(wdim, 1), K)
        rs = ca.SX.sym("rho", problem.l)
        if isinstance(dom, Ball):
            c = ca.DM(dom.center)
            width = dom.radius

            def dist(x):
                return dom.radius - ca.norm_2(x[:n] - c)

            def proj(x):
                d = x[:n] - c
                return _with_phi(c + dom.radius * d / ca.norm_2(d), x, n, na)
        else:
            lo, hi = np.asarray(dom.lower), np.asarray(dom.upper)
            width = float(np.min(0.5 * (hi - lo)))

            def dist(x):
                return ca.mmin(ca.vertcat(x[:n] - ca.DM(lo), ca.DM(hi) - x[:n]))

            def proj(x):
                return _with_phi(ca.fmin(ca.fmax(x[:n], ca.DM(lo)), ca.DM(hi)), x, n, na)
        eps = self.smoothing * width
        x, surv, cost = xa0, 1.0, 0
        for k in range(K):
            u = Uv[:, k]
            if dW is not None:
                cost += surv * h[k] * math.exp(-gamma * t[k]) * ell(x, u, rs)
                xn = x + h[k] * F(x, u, rs) + sig(x, rs) @ Wv[:wdim, k]
            else:  # RK4 on (x, running cost) with the control held on the step
                def rate(xx, tt):
                    return F(xx, u, rs), math.exp(-gamma * tt) * ell(xx, u, rs)
                hk, tk = h[k], t[k]
                k1, c1 = rate(x, tk)
                k2, c2 = rate(x + 0.5 * hk * k1, tk + 0.5 * hk)
                k3, c3 = rate(x + 0.5 * hk * k2, tk + 0.5 * hk)
                k4, c4 = rate(x + hk * k3, tk + hk)
                xn = x + hk / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
                cost += surv * hk / 6 * (c1 + 2 * c2 + 2 * c3 + c4)
            z = ca.fmin(ca.fmax((dist(xn) + eps) / (2 * eps), 0), 1)
            sn = surv * z * z * (3 - 2 * z)  # C¹ smooth step: 1 inside by ≥ ε, 0 outside by ≥ ε
            cost += (surv - sn) * math.exp(-gamma * t[k + 1]) * Mf(proj(xn), rs)
            x, surv = xn, sn
        # paths still inside at T: the LQR value xᵀPx + c of the linearisation (γ > 0), else M on ∂𝕏
        Pv = ca.SX.sym("P", n * n)
        cv = ca.SX.sym("c")
        closure = self._lqr_closure(problem)
        if closure:
            x_T = x[:n]
            end = ca.bilin(ca.reshape(Pv, n, n), x_T, x_T) + cv
        else:
            end = Mf(proj(x), rs)
        cost += surv * math.exp(-gamma * t[K]) * end
        path = ca.Function("path", [xa0, ca.vec(Uv), ca.vec(Wv), rs, Pv, cv], [cost])

        N, S = len(X0), len(phis)
        distinct = [tuple(ph) for ph in {tuple(ph): None for ph in phis}]
        w_all, g_all, lbw, ubw, Pc = [], [], [], [], {}
        if closure:
            s = problem.symbolic
            lq = ca.Function("lq", ([s.phi] if problem.p else []) + [s.rho], list(s.lq_expressions))
            R_inv = ca.DM(np.linalg.inv(problem.control_weight))
            for j, ph in enumerate(distinct):
                A, B, Q, q0, Sig = lq(*(([ca.DM(ph)] if problem.p else []) + [rho]))
                lv, P, ric, lower = riccati_constraints(A, B, Q, R_inv, gamma, f"L{j}", sym=ca.MX)
                g_all.append(ric)
                w_all.append(lv)
                lbw += lower.tolist()
                ubw += [np.inf] * len(lower)
                Pc[ph] = (ca.vec(P), (q0 + ca.sum1(ca.sum2(Sig * P))) / gamma)
        else:
            Pc = {ph: (ca.MX.zeros(n * n), ca.MX(0)) for ph in distinct}
        mapped = path.map(N * S)
        Umx = ca.MX.sym("U", m * K, N)
        w_all.append(ca.vec(Umx))
        lbw += [-np.inf] * (m * K * N)
        ubw += [np.inf] * (m * K * N)
        X0rep = np.concatenate([np.hstack([X0, np.repeat(ph[None, :], N, 0)]) for ph in phis]).T  # (na, S·N)
        Wrep = np.zeros((max(wdim, 1) * K, S * N))
        if dW is not None:
            for sc in range(S):
                Wrep[:, sc * N:(sc + 1) * N] = dW[sc].T.ravel(order="F")[:, None]
        Prep = ca.horzcat(*[ca.repmat(Pc[tuple(ph)][0], 1, N) for ph in phis])
        crep = ca.horzcat(*[ca.repmat(Pc[tuple(ph)][1], 1, N) for ph in phis])
        out = mapped(ca.DM(X0rep), ca.repmat(Umx, 1, S), ca.DM(Wrep), rho, Prep, crep)
        costs = ca.mtimes(ca.reshape(out, N, S), ca.DM(pw))
        return {"kind": "shooting", "w": ca.vertcat(*w_all), "g": ca.vertcat(*g_all) if g_all else ca.MX(0, 1),
                "costs": costs, "integral": ca.dot(ca.DM(w0), costs), "lbw": np.array(lbw), "ubw": np.array(ubw),
                "X0": X0, "w0": w0, "t": t, "F": F, "distinct": distinct, "phis": phis, "closure": closure,
                "ipopt": {"hessian_approximation": "limited-memory"}}

    @staticmethod
    def _lqr_closure(problem: Problem) -> bool:
        """Whether paths alive at T are closed with the LQR value (γ > 0 and a stabilising CARE solution)."""
        import scipy.linalg as sla

        if problem.discount <= 0:
            return False
        d = problem.linear_quadratic_data(problem.rho0, [0.5 * (u.low + u.high) for u in problem.uncertain])
        try:
            P = sla.solve_continuous_are(d.A - 0.5 * problem.discount * np.eye(problem.n), d.B,
                                         d.Q + 1e-12 * np.eye(problem.n), problem.control_weight)
        except (np.linalg.LinAlgError, ValueError):
            return False
        return bool(np.all(np.isfinite(P)) and np.min(np.linalg.eigvalsh(0.5 * (P + P.T))) > 1e-9)

    def _gains(self, problem: Problem, rho, b) -> dict:
        import scipy.linalg as sla

        n, gamma = problem.n, problem.discount
        gains, Ls = {}, {}
        for ph in b["distinct"]:
            d = problem.linear_quadratic_data(rho, list(ph))
            try:
                P = sla.solve_continuous_are(d.A - 0.5 * gamma * np.eye(n), d.B, d.Q + 1e-12 * np.eye(n),
                                             problem.control_weight)
                P = 0.5 * (P + P.T)
            except (np.linalg.LinAlgError, ValueError):
                P = np.eye(n)
            gains[ph] = np.linalg.solve(problem.control_weight, d.B.T @ P)
            Ls[ph] = np.linalg.cholesky(P + 1e-12 * np.eye(n))[np.tril_indices(n)]
        return gains, Ls

    def _guess(self, problem: Problem, rho, b) -> np.ndarray:
        """Start: the LQR feedback of the linearisation at ρ along its own (noise-free) closed loop."""
        n = problem.n
        t = b["t"]
        gains, Ls = self._gains(problem, rho, b)
        ph0 = b["distinct"][0]
        Fn = b["F"]
        with_L = b["kind"] == "collocation" or b.get("closure")
        guess = [Ls[ph] for ph in b["distinct"]] if with_L else []
        for x0 in b["X0"]:
            traj, mids, us, ums = self._rollout(Fn, rho, np.concatenate([x0, ph0]), gains[ph0], t, n)
            if b["kind"] == "shooting":
                guess.append(us[:-1].T.ravel(order="F"))
                continue
            guess += [us.T.ravel(order="F"), ums.T.ravel(order="F")]
            for ph in b["phis"]:
                traj, mids, _, _ = self._rollout(Fn, rho, np.concatenate([x0, ph]), gains[ph0], t, n)
                guess += [traj[1:].T.ravel(order="F"), mids.T.ravel(order="F")]
        return np.concatenate([np.asarray(v, float).ravel() for v in guess])

    @staticmethod
    def _rollout(F, rho, xa0, Kgain, t, n):
        def fu(x):
            u = -Kgain @ x[:n]
            return np.asarray(F(x, u, rho)).ravel(), u

        X = [xa0]
        M, U, UM = [], [], []
        for k in range(len(t) - 1):
            h = t[k + 1] - t[k]
            x = X[-1]
            k1, u1 = fu(x)
            k2, _ = fu(x + 0.5 * h * k1)
            k3, _ = fu(x + 0.5 * h * k2)
            k4, _ = fu(x + h * k3)
            xn = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            if not np.all(np.isfinite(xn)) or np.max(np.abs(xn)) > 1e6:
                xn = np.clip(np.nan_to_num(xn), -1e3, 1e3)
            xm = x + 0.5 * h * k1
            M.append(xm)
            U.append(u1)
            UM.append(-Kgain @ xm[:n])
            X.append(xn)
        U.append(-Kgain @ X[-1][:n])
        return np.array(X), np.array(M), np.array(U), np.array(UM)

    def _ipopt(self, b) -> dict:
        opts = {"ipopt.tol": self.tol if b["kind"] == "collocation" else max(self.tol, 1e-8),
                "ipopt.max_iter": self.max_iter, "ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"}
        opts.update({f"ipopt.{k}": v for k, v in b["ipopt"].items()})
        return opts

    def _nlp(self, problem: Problem):
        key = (id(problem), self)
        cache = _NESTED_CACHE.get(key)
        if cache is not None and cache[0] is problem:
            return cache[1]
        rho = (ca.SX if problem.is_regulator else ca.MX).sym("rho", problem.l)
        b = self._build(problem, rho)
        nlp = ca.nlpsol("trajopt", "ipopt", {"x": b["w"], "p": rho, "f": b["integral"], "g": b["g"]},
                        self._ipopt(b))
        costs = ca.Function("costs", [b["w"], rho], [b["costs"]])
        out = (nlp, costs, b)
        _NESTED_CACHE.clear()
        _NESTED_CACHE[key] = (problem, out)
        return out

    # ------------------------------------------------------------------ interface
    def solve(self, problem: Problem, rho, warm_start: Optional[HJBSolution] = None) -> HJBSolution:
        """Solve all open-loop problems at ρ; the envelope gradient comes from λ_ρ."""
        self.check_applicable(problem)
        rho = problem.check_rho(rho)
        t0 = time.perf_counter()
        nlp, costs, b = self._nlp(problem)
        x0 = getattr(getattr(warm_start, "value_function", None), "primal", None)
        if x0 is None:
            x0 = self._guess(problem, rho, b)
        ng = b["g"].shape[0]
        sol = nlp(x0=x0, p=rho, lbx=b["lbw"], ubx=b["ubw"], lbg=np.zeros(ng), ubg=np.zeros(ng))
        stats = nlp.stats()
        w = np.asarray(sol["x"]).ravel()
        integral = float(sol["f"])
        grad = -np.asarray(sol["lam_p"]).ravel()
        return self._solution(problem, rho, b, w, costs(w, rho), integral, grad, stats, time.perf_counter() - t0)

    def _solution(self, problem, rho, b, w, node_costs, integral, grad, stats, wall):
        ok = bool(stats.get("success", False)) and np.isfinite(integral)
        status = "solved" if ok else str(stats.get("return_status", "failed"))
        K = len(b["t"]) - 1
        m = problem.m
        N = len(b["X0"])
        if b["kind"] == "shooting":  # piecewise-constant controls: repeat the last one at T
            nL = len(b["distinct"]) * (problem.n * (problem.n + 1) // 2) if b.get("closure") else 0
            U = w[nL:].reshape(N, K, m)
            U = np.concatenate([U, U[:, -1:]], axis=1)
            scheme = "Euler–Maruyama steps" if problem.is_stochastic else "RK4 steps"
        else:
            nL = len(b["distinct"]) * (problem.n * (problem.n + 1) // 2)
            per_node = m * (2 * K + 1) + len(b["phis"]) * 2 * problem.n_aug * K
            U = np.stack([w[nL + i * per_node: nL + i * per_node + m * (K + 1)].reshape(K + 1, m)
                          for i in range(N)])
            scheme = "Hermite–Simpson intervals"
        nodes = b["X0"] if not problem.p else np.hstack([b["X0"], np.zeros((N, problem.p))])
        vf = OpenLoopValue(rho, nodes, b["w0"], np.asarray(node_costs).ravel(), b["t"], U,
                           piecewise_constant=b["kind"] == "shooting")
        vf.primal = w  # the NLP solution, to warm-start the next solve
        T = float(b["t"][-1])
        msg = (f"{N} open-loop trajectories × {len(b['phis'])} scenario(s), {K} {scheme} on [0, {T:g}]; "
               f"IPOPT: {stats.get('return_status')}")
        info = {"n_initial_states": N, "n_scenarios": len(b["phis"]), "intervals": K, "horizon": T,
                "ipopt_iterations": int(stats.get("iter_count", 0)), "wall_time_s": wall}
        return HJBSolution(problem, np.asarray(rho, float), integral if ok else float("nan"),
                           grad if ok else np.full(problem.l, np.nan), vf, float("nan"), ok, status, msg,
                           False, self.name, nit=int(stats.get("iter_count", 0)), info=info)

    def simultaneous_formulation(self, problem: Problem, rho0) -> SimultaneousNLP:
        """ρ and every trajectory as NLP variables (the classic simultaneous co-design)."""
        self.check_applicable(problem)
        rho0 = problem.check_rho(rho0)
        rho = problem.symbolic.rho if problem.is_regulator else ca.MX.sym("rho", problem.l)
        b = self._build(problem, rho)
        costs = ca.Function("costs", [b["w"], rho], [b["costs"]])
        integral = ca.Function("I", [b["w"], rho], [b["integral"]])
        start = self.solve(problem, rho0)
        z0 = start.value_function.primal if start.success else self._guess(problem, rho0, b)

        def finish(rho_star, z):
            # the gradient at the optimum: the envelope of the inner problem at fixed ρ*
            sol = self.solve(problem, rho_star, warm_start=_Warm(z))
            if not sol.success:
                return sol
            return self._solution(problem, rho_star, b, z, costs(z, rho_star), float(integral(z, rho_star)),
                                  sol.grad_integral_V, {"success": True, "return_status": "Solve_Succeeded",
                                                        "iter_count": sol.nit}, 0.0)

        return SimultaneousNLP(rho=rho, z=b["w"], constraints=b["g"], integral_V=b["integral"], z0=z0,
                               finish=finish, z_lower=b["lbw"], z_upper=b["ubw"], ipopt_options=b["ipopt"])


def _with_phi(xp, x, n, na):
    """[xp; x_φ] (CasADi's x[n:] of an n-vector is 1×0, not 0×1: avoid it)."""
    return xp if na == n else ca.vertcat(xp, x[n:na])


_NESTED_CACHE: dict = {}


class _Warm:
    """A stand-in warm start holding only a primal vector."""

    def __init__(self, w):
        self.value_function = type("_Primal", (), {"primal": np.asarray(w, float)})()
