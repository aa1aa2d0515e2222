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

Exit-time problems (boundary cost M on ∂𝕏) are refused: an open-loop trajectory has
no stopping time, so it cannot represent the switch to M where the state leaves 𝕏.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Optional

import casadi as ca
import numpy as np

from ..domains import gauss_legendre_box
from ..errors import SolverNotApplicableError
from ..problem import Problem
from .base import HJBSolution, HJBSolver, SimultaneousNLP, ValueFunction

__all__ = ["TrajoptSolver", "OpenLoopValue"]


class OpenLoopValue(ValueFunction):
    """Optimal open-loop costs at the initial states, with the controls that achieve them.

    It is not a function of x: ``value`` answers only at the initial states, and there
    is no gradient (no feedback law). :mod:`codesign.simulate` replays the controls.
    """

    def __init__(self, rho, nodes, weights, values, times, controls, scenario_costs=None):
        self.rho = np.asarray(rho, float)
        self.nodes = np.asarray(nodes, float)
        self.weights = np.asarray(weights, float)
        self.values = np.asarray(values, float)
        self.times = np.asarray(times, float)
        self.controls = np.asarray(controls, float)  # (N, K + 1, m) at the grid points
        self.scenario_costs = scenario_costs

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
                "controls": self.controls.tolist()}

    @classmethod
    def from_dict(cls, d):
        return cls(d["rho"], d["nodes"], d["weights"], d["values"], d["times"], d["controls"])


@dataclass(frozen=True)
class TrajoptSolver(HJBSolver):
    """Open-loop direct collocation over initial states from ω (the baseline).

    Parameters
    ----------
    horizon
        T. The LQR terminal cost accounts for the rest of the infinite horizon.
    intervals
        Collocation intervals K on [0, T].
    grading
        The grid t_k = T (e^{βk/K} − 1)/(e^β − 1) with β = grading (0: uniform).
    nodes_per_dim
        Initial states: the tensor Gauss rule of ω with this many nodes per dimension
        when the problem is deterministic and n ≤ 3.
    n_states
        Otherwise, this many samples of ω (equal weights).
    phi_order
        Gauss nodes per uncertain parameter φ (scenarios sharing the control).
    n_scenarios
        Stochastic problems: Brownian paths per initial state (sample average).
    seed
        Seeds the initial-state samples and the Brownian increments.
    tol, max_iter
        IPOPT settings of the inner NLP.
    """

    horizon: float = 10.0
    intervals: int = 50
    grading: float = 3.0
    nodes_per_dim: int = 8
    n_states: int = 64
    phi_order: int = 3
    n_scenarios: int = 16
    seed: int = 0
    tol: float = 1e-10
    max_iter: int = 3000

    name = "trajopt"

    # ------------------------------------------------------------------ checks
    def check_applicable(self, problem: Problem) -> None:
        bad = SolverNotApplicableError
        if not problem.is_regulator:
            raise bad("trajopt cannot represent an exit-time problem (boundary cost M on ∂𝕏): an open-loop "
                      "trajectory has no stopping time; use the lqr, galerkin or pinn solver")
        if problem.is_stochastic and problem.discount <= 0:
            raise bad("trajopt on a stochastic regulator needs a discount γ > 0 (else the expected cost is "
                      "infinite)")
        for name in ("intervals", "nodes_per_dim", "n_states", "phi_order", "n_scenarios", "max_iter"):
            if int(getattr(self, name)) < 1:
                raise bad(f"trajopt: {name} must be ≥ 1, got {getattr(self, name)!r}")
        if not (self.horizon > 0 and self.grading >= 0 and self.tol > 0):
            raise bad("trajopt: horizon and tol must be positive and grading ≥ 0")
        n_x0 = self.nodes_per_dim ** problem.n if self._uses_rule(problem) else self.n_states
        size = n_x0 * self._n_scenarios(problem) * self.intervals * 2 * (problem.n_aug + problem.m)
        if size > 3e6:
            raise bad(f"trajopt: {n_x0} initial states × {self._n_scenarios(problem)} scenarios × "
                      f"{self.intervals} intervals make about {size:.2g} NLP variables (limit 3e6); "
                      "lower nodes_per_dim, n_states, n_scenarios or intervals")

    def _uses_rule(self, problem):
        return not problem.is_stochastic and problem.n <= 3

    def _n_scenarios(self, problem):
        return self.phi_order ** problem.p * (self.n_scenarios if problem.is_stochastic else 1)

    # ------------------------------------------------------------------ data
    def initial_states(self, problem: Problem):
        """Initial states (N, n) and their probability weights (N,)."""
        if self._uses_rule(problem):
            dom = problem.domain
            if hasattr(dom, "lower"):
                X, w = dom.quadrature(self.nodes_per_dim)
            else:
                X, w = dom.quadrature(self.nodes_per_dim)
        else:
            X = problem.domain.sample(np.random.default_rng(self.seed), self.n_states)
            w = np.full(len(X), 1.0 / len(X))
        if problem.p:  # the density h of ω may depend on x only; φ is handled by scenarios
            h = problem.weight_density(np.hstack([X, np.zeros((len(X), problem.p))]))
        else:
            h = problem.weight_density(X)
        w = w * h
        return X, w / w.sum()

    def grid(self) -> np.ndarray:
        K, T, b = self.intervals, self.horizon, self.grading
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
        t = self.grid()
        wdim = problem.symbolic.sigma.shape[1]
        rng = np.random.default_rng(self.seed + 1)
        dW = rng.standard_normal((S, len(t) - 1, wdim)) * np.sqrt(np.diff(t))[None, :, None]
        phis = np.repeat(phis, S, axis=0)
        pw = np.repeat(pw, S) / S
        dW = np.tile(dW, (len(phis) // S, 1, 1))
        return phis, pw, dW

    # ------------------------------------------------------------------ the NLP
    def _build(self, problem: Problem, rho):
        """Trajectory variables, constraints and the ω-weighted cost for a symbolic ρ."""
        s = problem.symbolic
        n, na, m, p = problem.n, problem.n_aug, problem.m, problem.p
        gamma = problem.discount
        R = ca.DM(problem.control_weight)
        xs, us = ca.SX.sym("x", na), ca.SX.sym("u", m)
        args = [xs[:n], xs[n:], s.rho] if p else [xs, s.rho]
        f = s.functions["drift"](*args)
        g = s.functions["input_matrix"](*args)
        F = ca.Function("F", [xs, us, s.rho], [f + g @ us])
        ell = ca.Function("ell", [xs, us, s.rho], [s.functions["state_cost"](*args) + ca.bilin(R, us, us)])
        sig = ca.Function("sigma", [xs, s.rho], [s.functions["diffusion"](*args)]) if problem.is_stochastic else None

        X0, w0 = self.initial_states(problem)
        phis, pw, dW = self._scenarios(problem)
        t = self.grid()
        h = np.diff(t)
        K = len(h)

        # Riccati: one P = LLᵀ per distinct φ node
        A, B, Q, q0, Sig = s.lq_expressions
        il, iu = np.tril_indices(n), np.triu_indices(n)
        R_inv = ca.DM(np.linalg.inv(problem.control_weight))
        distinct = {tuple(ph): None for ph in phis}
        w_all, g_all, P_of, c_of = [], [], {}, {}
        lbw, ubw = [], []
        for j, ph in enumerate(distinct):
            sub = (lambda e: ca.substitute(ca.substitute(e, s.rho, rho), s.phi, ca.DM(ph))) if p else \
                (lambda e: ca.substitute(e, s.rho, rho))
            Aj, Bj, Qj, Sj = (sub(e) for e in (A, B, Q, Sig))
            lv = ca.SX.sym(f"L{j}", len(il[0]))
            L = ca.SX.zeros(n, n)
            for k, (a, b) in enumerate(zip(*il)):
                L[a, b] = lv[k]
            P = L @ L.T
            Ag = Aj - 0.5 * gamma * ca.DM.eye(n)
            Ric = Ag.T @ P + P @ Ag - P @ Bj @ R_inv @ Bj.T @ P + Qj
            g_all.append(ca.vertcat(*[Ric[a, b] for a, b in zip(*iu)]))
            w_all.append(lv)
            lbw += np.where(il[0] == il[1], 0.0, -np.inf).tolist()
            ubw += [np.inf] * len(il[0])
            P_of[ph] = P
            c_of[ph] = ca.sum1(ca.sum2(Sj * P)) / gamma if problem.is_stochastic else 0.0

        node_costs = []
        for i, x0 in enumerate(X0):
            U = ca.SX.sym(f"U{i}", m, K + 1)
            w_all.append(ca.vec(U))
            if dW is None:  # Hermite–Simpson midpoint controls
                Um = ca.SX.sym(f"Um{i}", m, K)
                w_all.append(ca.vec(Um))
            nu = m * (2 * K + 1 if dW is None else K + 1)
            lbw += [-np.inf] * nu
            ubw += [np.inf] * nu
            cost_i = 0
            for sc, (ph, ws) in enumerate(zip(phis, pw)):
                xa0 = ca.DM(np.concatenate([x0, ph]))
                if dW is None:
                    Xv = ca.SX.sym(f"X{i}_{sc}", na, K)
                    Xm = ca.SX.sym(f"Xm{i}_{sc}", na, K)
                    w_all += [ca.vec(Xv), ca.vec(Xm)]
                    lbw += [-np.inf] * (2 * na * K)
                    ubw += [np.inf] * (2 * na * K)
                    Xall = ca.horzcat(xa0, Xv)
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
                else:  # Euler–Maruyama on the grid with fixed increments, controls held on each step
                    xk = xa0
                    cost = 0
                    for k in range(K):
                        uk = U[:, k]
                        cost += h[k] * math.exp(-gamma * t[k]) * ell(xk, uk, rho)
                        xk = xk + h[k] * F(xk, uk, rho) + sig(xk, rho) @ ca.DM(dW[sc, k])
                    xT = xk[:n]
                cost += math.exp(-gamma * t[K]) * (ca.bilin(P_of[tuple(ph)], xT, xT) + c_of[tuple(ph)])
                cost_i += float(ws) * cost
            node_costs.append(cost_i)
        costs = ca.vertcat(*node_costs)
        integral = ca.dot(ca.DM(w0), costs)
        return {"w": ca.vertcat(*w_all), "g": ca.vertcat(*g_all), "costs": costs, "integral": integral,
                "lbw": np.array(lbw), "ubw": np.array(ubw), "X0": X0, "w0": w0, "t": t, "F": F,
                "distinct": list(distinct), "phis": phis, "dW": dW}

    def _guess(self, problem: Problem, rho, b) -> np.ndarray:
        """Start: the closed loop of the LQR feedback of the linearisation at ρ (RK4 on the grid)."""
        import scipy.linalg as sla

        n = problem.n
        gamma = problem.discount
        t = b["t"]
        guess = []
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
            guess.append(Ls[ph])
        Fn = b["F"]
        for x0 in b["X0"]:
            ph0 = b["distinct"][0]
            traj, mids, us, ums = self._rollout(Fn, rho, np.concatenate([x0, ph0]), gains[ph0], t, n)
            guess.append(us.T.ravel(order="F"))
            if b["dW"] is None:
                guess.append(ums.T.ravel(order="F"))
            for ph in b["phis"]:
                if b["dW"] is None:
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

    def _nlp(self, problem: Problem):
        key = (id(problem), self)
        cache = _NESTED_CACHE.get(key)
        if cache is not None and cache[0] is problem:
            return cache[1]
        rho = ca.SX.sym("rho", problem.l)
        b = self._build(problem, rho)
        opts = {"ipopt.tol": self.tol, "ipopt.max_iter": self.max_iter, "ipopt.print_level": 0,
                "print_time": False, "ipopt.sb": "yes"}
        nlp = ca.nlpsol("trajopt", "ipopt", {"x": b["w"], "p": rho, "f": b["integral"], "g": b["g"]}, opts)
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
        nL = len(b["distinct"]) * (problem.n * (problem.n + 1) // 2)
        per_node = m * (K + 1) if b["dW"] is not None else m * (2 * K + 1) + len(b["phis"]) * 2 * problem.n_aug * K
        U = np.stack([w[nL + i * per_node: nL + i * per_node + m * (K + 1)].reshape(K + 1, m)
                      for i in range(N)])
        nodes = b["X0"] if not problem.p else np.hstack([b["X0"], np.zeros((N, problem.p))])
        vf = OpenLoopValue(rho, nodes, b["w0"], np.asarray(node_costs).ravel(), b["t"], U)
        vf.primal = w  # the NLP solution, to warm-start the next solve
        msg = (f"{N} open-loop trajectories × {len(b['phis'])} scenario(s), {K} Hermite–Simpson intervals on "
               f"[0, {self.horizon:g}]" if b["dW"] is None else
               f"{N} open-loop trajectories × {len(b['phis'])} scenario(s), {K} Euler–Maruyama steps on "
               f"[0, {self.horizon:g}]")
        msg += f"; IPOPT: {stats.get('return_status')}"
        info = {"n_initial_states": N, "n_scenarios": len(b["phis"]), "intervals": K, "horizon": self.horizon,
                "ipopt_iterations": int(stats.get("iter_count", 0)), "wall_time_s": wall}
        return HJBSolution(problem, np.asarray(rho, float), integral if ok else float("nan"),
                           grad if ok else np.full(problem.l, np.nan), vf, float("nan"), ok, status, msg,
                           False, self.name, nit=int(stats.get("iter_count", 0)), info=info)

    def simultaneous_formulation(self, problem: Problem, rho0) -> SimultaneousNLP:
        """ρ and every trajectory as NLP variables (the classic simultaneous co-design)."""
        self.check_applicable(problem)
        rho0 = problem.check_rho(rho0)
        rho = problem.symbolic.rho
        b = self._build(problem, rho)
        costs = ca.Function("costs", [b["w"], rho], [b["costs"]])
        start = self.solve(problem, rho0)
        z0 = start.value_function.primal if start.success else self._guess(problem, rho0, b)

        def finish(rho_star, z):
            I = float(ca.Function("I", [b["w"], rho], [b["integral"]])(z, rho_star))
            # the gradient at the optimum: the envelope of the inner problem at fixed ρ*
            sol = self.solve(problem, rho_star, warm_start=_Warm(z))
            if not sol.success:
                return sol
            return self._solution(problem, rho_star, b, z, costs(z, rho_star), I, sol.grad_integral_V,
                                  {"success": True, "return_status": "Solve_Succeeded",
                                   "iter_count": sol.nit}, 0.0)

        return SimultaneousNLP(rho=rho, z=b["w"], constraints=b["g"], integral_V=b["integral"], z0=z0,
                               finish=finish, z_lower=b["lbw"], z_upper=b["ubw"])


_NESTED_CACHE: dict = {}


class _Warm:
    """A stand-in warm start holding only a primal vector."""

    def __init__(self, w):
        self.value_function = type("_Primal", (), {"primal": np.asarray(w, float)})()
