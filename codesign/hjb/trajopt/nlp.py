"""The trajopt solver's NLP: direct collocation (Hermite–Simpson, regulators, with the LQR
terminal cost) or shooting (exit-time and stochastic problems, a smoothed exit and
Euler–Maruyama scenarios), with its LQR warm start. Functions of a
:class:`~codesign.hjb.trajopt.solver.TrajoptSolver`'s settings and a problem.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ...domains import Ball
from ...problem import Problem
from ..lqr.riccati import discounted_care, lqr_of_linearisation, riccati_constraints

__all__ = ["build", "guess", "lqr_closure", "controls", "control_bound"]


def dynamics(solver, problem: Problem):
    s = problem.symbolic
    n, na, m, p = problem.n, problem.n_aug, problem.m, problem.p
    R = ca.DM(problem.control_weight)
    xs, us = ca.SX.sym("x", na), ca.SX.sym("u", m)
    args = [xs[:n], xs[n:], s.rho] if p else [xs, s.rho]
    f = s.drift_function(*args)
    g = s.input_matrix_function(*args)
    if problem.is_bounded:  # the NLP's control variable w = u / a(ρ), simply bounded
        from ...problem.actuator import CASADI

        act, a = problem.actuator, s.u_max
        F = ca.Function("F", [xs, us, s.rho], [f + g @ act.from_variable(us, a, CASADI)])
        ell = ca.Function("ell", [xs, us, s.rho], [s.state_cost_function(*args) + act.cost_of_variable(us, a, CASADI)])
    else:
        F = ca.Function("F", [xs, us, s.rho], [f + g @ us])
        ell = ca.Function("ell", [xs, us, s.rho], [s.state_cost_function(*args) + ca.bilin(R, us, us)])
    sig = ca.Function("sigma", [xs, s.rho], [s.diffusion_function(*args)]) if problem.is_stochastic else None
    M = ca.Function("M", [xs, s.rho], [s.terminal_cost_function(*args)]) if not problem.is_regulator else None
    return F, ell, sig, M


def build(solver, problem: Problem, rho):
    """Variables, constraints and the ω-weighted cost for a symbolic ρ (SX or MX)."""
    if problem.is_regulator:
        return build_collocation(solver, problem, rho)
    return build_shooting(solver, problem, rho)


def build_collocation(solver, problem: Problem, rho):
    """Regulators: Hermite–Simpson trajectories and the LQR terminal cost (SX)."""
    s = problem.symbolic
    n, na, m, p = problem.n, problem.n_aug, problem.m, problem.p
    gamma = problem.discount
    F, ell, _, _ = dynamics(solver, problem)
    X0, w0 = solver.initial_states(problem)
    phis, pw, _ = solver.scenarios(problem)
    t = solver.grid(problem)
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
        lbw += [-control_bound(problem)] * (m * (2 * K + 1))
        ubw += [control_bound(problem)] * (m * (2 * K + 1))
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


def build_shooting(solver, problem: Problem, rho):
    """Exit-time problems: controls only, Euler–Maruyama/RK4 steps, smoothed survival (MX over a map)."""
    n, na, m = problem.n, problem.n_aug, problem.m
    gamma = problem.discount
    F, ell, sig, Mf = dynamics(solver, problem)
    X0, w0 = solver.initial_states(problem)
    phis, pw, dW = solver.scenarios(problem)
    t = solver.grid(problem)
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
    eps = solver.smoothing * width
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
    closure = lqr_closure(problem)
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
    lbw += [-control_bound(problem)] * (m * K * N)
    ubw += [control_bound(problem)] * (m * K * N)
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


def control_bound(problem: Problem) -> float:
    """The simple bound of the NLP's control variables (unbounded unless the inputs are bounded)."""
    return problem.actuator.variable_bound() if problem.is_bounded else np.inf


def controls(problem: Problem, rho, W) -> np.ndarray:
    """The controls u (…, m) of the NLP's control variables W (…, m)."""
    if not problem.is_bounded:
        return W
    act = problem.actuator
    W = np.clip(W, -act.variable_bound(), act.variable_bound())  # IPOPT relaxes bounds by ~1e-8
    return act.from_variable(W, problem.control_limit_at(rho))


def lqr_closure(problem: Problem) -> bool:
    """Whether paths alive at T are closed with the LQR value (γ > 0 and a stabilising CARE solution)."""
    if problem.discount <= 0:
        return False
    try:
        P = lqr_of_linearisation(problem, problem.rho0)
    except (np.linalg.LinAlgError, ValueError):
        return False
    return bool(np.all(np.isfinite(P)) and np.min(np.linalg.eigvalsh(0.5 * (P + P.T))) > 1e-9)


def lqr_gains(solver, problem: Problem, rho, b) -> tuple[dict, dict]:
    """The LQR gain and the Cholesky factor of P of the linearisation at each distinct φ."""
    n, gamma = problem.n, problem.discount
    gains, Ls = {}, {}
    for ph in b["distinct"]:
        d = problem.linear_quadratic_data(rho, list(ph))
        try:
            P = discounted_care(d, problem.control_weight, gamma, regularisation=1e-12)
            P = 0.5 * (P + P.T)
        except (np.linalg.LinAlgError, ValueError):
            P = np.eye(n)
        gains[ph] = np.linalg.solve(problem.control_weight, d.B.T @ P)
        Ls[ph] = np.linalg.cholesky(P + 1e-12 * np.eye(n))[np.tril_indices(n)]
    return gains, Ls


def guess(solver, problem: Problem, rho, b) -> np.ndarray:
    """Start: the LQR feedback of the linearisation at ρ along its own (noise-free) closed loop."""
    n = problem.n
    t = b["t"]
    gains, Ls = lqr_gains(solver, problem, rho, b)
    ph0 = b["distinct"][0]
    Fn = b["F"]
    with_L = b["kind"] == "collocation" or b.get("closure")
    guess = [Ls[ph] for ph in b["distinct"]] if with_L else []
    var = None
    if problem.is_bounded:
        a = problem.control_limit_at(np.asarray(rho, float))
        var = lambda u: problem.actuator.to_variable(u, a)  # noqa: E731
    for x0 in b["X0"]:
        traj, mids, us, ums = rollout(Fn, rho, np.concatenate([x0, ph0]), gains[ph0], t, n, var)
        if b["kind"] == "shooting":
            guess.append(us[:-1].T.ravel(order="F"))
            continue
        guess += [us.T.ravel(order="F"), ums.T.ravel(order="F")]
        for ph in b["phis"]:
            traj, mids, _, _ = rollout(Fn, rho, np.concatenate([x0, ph]), gains[ph0], t, n, var)
            guess += [traj[1:].T.ravel(order="F"), mids.T.ravel(order="F")]
    return np.concatenate([np.asarray(v, float).ravel() for v in guess])


def rollout(F, rho, xa0, Kgain, t, n, to_variable=None):
    """RK4 along the LQR feedback (within the bounds, as the NLP's variables, with ``to_variable``)."""
    var = to_variable or (lambda u: u)  # noqa: E731

    def fu(x):
        u = var(-Kgain @ x[:n])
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
        UM.append(var(-Kgain @ xm[:n]))
        X.append(xn)
    U.append(var(-Kgain @ X[-1][:n]))
    return np.array(X), np.array(M), np.array(U), np.array(UM)


def _with_phi(xp, x, n, na):
    """[xp; x_φ] (CasADi's x[n:] of an n-vector is 1×0, not 0×1: avoid it)."""
    return xp if na == n else ca.vertcat(xp, x[n:na])
