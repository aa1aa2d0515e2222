"""Closed-loop verification: run a solver's feedback law and measure the cost it realises.

Every solver predicts J(ρ) = w_p J_p(ρ) + w_c ∫ωV(ρ, x) dx. :func:`simulate` runs the
feedback u = −½ R⁻¹ gᵀ ∂ₓV̂ (or, for the open-loop ``trajopt`` baseline, replays its
controls) from initial states drawn from ω and reports the realised

    J_sim = w_p J_p(ρ) + w_c E_ω[ ∫₀^τ e^{−γt} (L̂ + uᵀRu) dt + e^{−γτ} M(X_τ) ],

with a 95% confidence interval, beside the predicted J.

* Deterministic problems: initial states are the nodes of a tensor Gauss rule of ω (up
  to n_aug = 4; samples beyond), integrated as one batched ODE with the cost as extra
  states (scipy's DOP853, rtol 1e-10). Regulators run until every state is below 1e-8,
  or the remaining cost e^{−γt}V̂(x_t) of every trajectory is below 1e-10 of its cost so
  far (or t = ``horizon``); that tail is added and, with the integrator's tolerance,
  bounds the error: the "confidence interval" of a quadrature is this bound.
  Exit-time problems are integrated one trajectory at a time with a terminal event.
* Stochastic problems: Euler–Maruyama with step ``dt`` (default 1e-3) on ``samples``
  paths, initial states sampled from ω. A path exits at the first crossing of ∂𝕏,
  found by interpolation within the step, or, when both ends of a step are inside, by
  the Brownian-bridge crossing probability exp(−2 d₀d₁ / (σ_n² dt)) of the locally flat
  boundary (d the distances to ∂𝕏, σ_n² = nᵀσσᵀn): this removes the O(√dt) bias of
  monitoring the exit only at the grid times. Regulators run to T with e^{−γT} ≤ 1e-8.
  The interval is the normal 95% interval of the Monte Carlo mean.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from .domains import Ball, Box
from .errors import UsageError
from .hjb.base import ValueFunction
from .problem import Problem

__all__ = ["SimulationResult", "simulate", "load_run", "feedback"]

_Z95 = 1.959963984540054


@dataclass
class SimulationResult:
    """What :func:`simulate` measured (all JSON-serialisable)."""

    J_sim: float
    J_sim_ci95: tuple
    J_predicted: Optional[float]
    integral_sim: float
    design_cost: float
    n_trajectories: int
    method: str
    fraction_reached_origin: Optional[float]
    fraction_exited: Optional[float]
    fraction_diverged: float
    worst_case: dict
    relative_difference: Optional[float]
    wall_time_s: float
    details: dict = field(default_factory=dict)
    #: Trajectories for plotting (not written to JSON): times (T,), states (N_plot, T, n_aug).
    sample_paths: tuple = field(default=(), repr=False)

    def to_dict(self) -> dict:
        d = asdict(self)
        d.pop("sample_paths")
        d["J_sim_ci95"] = [float(v) for v in self.J_sim_ci95]
        return d

    def summary(self) -> str:
        lo, hi = self.J_sim_ci95
        lines = [f"J_sim = {self.J_sim:.6g}  (95% interval [{lo:.6g}, {hi:.6g}]), {self.n_trajectories} "
                 f"trajectories; {self.method}"]
        if self.J_predicted is not None:
            lines.append(f"J_predicted = {self.J_predicted:.6g}  (relative difference {self.relative_difference:+.3%})")
        if self.fraction_reached_origin is not None:
            lines.append(f"reached the origin: {self.fraction_reached_origin:.1%}")
        if self.fraction_exited is not None:
            lines.append(f"exited 𝕏: {self.fraction_exited:.1%}")
        if self.fraction_diverged:
            lines.append(f"diverged: {self.fraction_diverged:.1%}")
        w = self.worst_case
        lines.append(f"worst case: cost {w['cost']:.6g} from x0 = {np.round(w['x0'], 4).tolist()}")
        return "\n".join(lines)


# ---------------------------------------------------------------------- the control laws
def feedback(problem: Problem, rho, value_function: ValueFunction):
    """u(X) = −½ R⁻¹ gᵀ ∂ₓV̂ on a batch (N, n_aug) → (N, m)."""
    rho = np.asarray(rho, float)
    R_inv = np.linalg.inv(problem.control_weight)

    def u(X):
        dV = value_function.gradient(X)
        g = problem.evaluate("input_matrix", X, rho)
        return -0.5 * np.einsum("nim,ni->nm", g, dV) @ R_inv.T

    return u


def _lqr_gain(problem, rho, phi):
    import scipy.linalg as sla

    d = problem.linear_quadratic_data(rho, list(phi))
    P = sla.solve_continuous_are(d.A - 0.5 * problem.discount * np.eye(problem.n), d.B,
                                 d.Q + 1e-12 * np.eye(problem.n), problem.control_weight)
    return np.linalg.solve(problem.control_weight, d.B.T @ P)


def _open_loop(problem: Problem, rho, ol):
    """Replay the trajopt controls (linear interpolation on its grid), then the LQR of the
    linearisation after T, as the terminal cost assumes. Rows of X must be its nodes, in order."""
    t_grid, U = ol.times, ol.controls  # (K+1,), (N, K+1, m)
    gains = {}

    def u(X, t, idx):
        if t <= t_grid[-1]:
            k = min(np.searchsorted(t_grid, t, side="right") - 1, len(t_grid) - 2)
            if ol.piecewise_constant:  # held on each shooting step
                return U[idx, k]
            a = (t - t_grid[k]) / (t_grid[k + 1] - t_grid[k])
            return (1 - a) * U[idx, k] + a * U[idx, k + 1]
        out = np.empty((len(X), problem.m))
        for i, x in enumerate(X):
            key = tuple(x[problem.n:])
            if key not in gains:
                gains[key] = _lqr_gain(problem, rho, key)
            out[i] = -gains[key] @ x[: problem.n]
        return out

    return u


# ---------------------------------------------------------------------- initial states
def _rule(problem: Problem, max_nodes: int = 400):
    """Tensor Gauss nodes of ω on 𝕏 × Φ with probability weights, or None beyond n_aug = 4."""
    from .domains import gauss_legendre_box

    na = problem.n_aug
    if na > 4:
        return None
    order = max(2, int(math.floor(max_nodes ** (1.0 / na))))
    dom = problem.domain
    if isinstance(dom, Box) or problem.p == 0:
        if problem.p:
            lo = list(dom.lower) + [u.low for u in problem.uncertain]
            hi = list(dom.upper) + [u.high for u in problem.uncertain]
            X, w = gauss_legendre_box(lo, hi, order)
        else:
            X, w = dom.quadrature(order)
    else:  # a ball times Φ
        Xb, wb = dom.quadrature(max(2, order))
        Pq, wp = gauss_legendre_box([u.low for u in problem.uncertain], [u.high for u in problem.uncertain], order)
        X = np.hstack([np.repeat(Xb, len(Pq), axis=0), np.tile(Pq, (len(Xb), 1))])
        w = np.outer(wb, wp).ravel()
    w = w * problem.weight_density(X)
    return X, w / w.sum()


# ---------------------------------------------------------------------- deterministic
def _deterministic_regulator(problem, rho, u_of, X0, horizon, rtol, tail_value):
    """All trajectories as one ODE, in chunks of 5 time units. A trajectory that leaves
    100 domain widths is stopped by an event and marked diverged; the rest go on."""
    from scipy.integrate import solve_ivp

    N, na = X0.shape
    gamma = problem.discount
    Rm = np.asarray(problem.control_weight, float)
    dom = problem.domain
    scale = float(np.max(np.abs(np.concatenate([dom.lower, dom.upper])))) if isinstance(dom, Box) else \
        float(np.max(np.abs(dom.center)) + dom.radius)
    bound = 100.0 * scale

    def rhs_for(rows):
        M = len(rows)

        def rhs(t, y):
            Y = y.reshape(M, na + 1)
            X = Y[:, :na]
            U = u_of(X, t, rows)
            f = problem.evaluate("drift", X, rho)
            g = problem.evaluate("input_matrix", X, rho)
            dx = f + np.einsum("nim,nm->ni", g, U)
            L = problem.evaluate("state_cost", X, rho) + np.einsum("nm,mk,nk->n", U, Rm, U)
            return np.hstack([dx, (math.exp(-gamma * t) * L)[:, None]]).ravel()

        def escape(t, y):  # crosses zero when some trajectory leaves the bound
            return bound - np.max(np.abs(y.reshape(M, na + 1)[:, : problem.n]))

        escape.terminal = True
        return rhs, escape

    Y = np.hstack([X0, np.zeros((N, 1))])
    active = np.arange(N)
    diverged = np.zeros(N, bool)
    t0, chunk = 0.0, 5.0
    ts, paths = [0.0], [X0.copy()]
    nfev = 0
    while len(active) and t0 < horizon:
        t1 = min(t0 + chunk, horizon)
        rhs, escape = rhs_for(active)
        sol = solve_ivp(rhs, (t0, t1), Y[active].ravel(), method="DOP853", rtol=rtol, atol=rtol * 1e-2,
                        t_eval=np.linspace(t0, t1, 26)[1:], events=escape)
        nfev += sol.nfev
        t_end = float(sol.t_events[0][0]) if sol.status == 1 else float(sol.t[-1]) if len(sol.t) else t0
        y_end = sol.y_events[0][0] if sol.status == 1 else (sol.y[:, -1] if len(sol.t) else Y[active].ravel())
        Y[active] = y_end.reshape(len(active), na + 1)
        for k, tk in enumerate(sol.t):
            frame = paths[-1].copy()
            frame[active] = sol.y[:, k].reshape(len(active), na + 1)[:, :na]
            ts.append(float(tk))
            paths.append(frame)
        if sol.status == -1 or not np.all(np.isfinite(Y[active])):  # the integrator failed
            diverged[active[~np.all(np.isfinite(Y[active]), 1)]] = True
            break
        r = np.max(np.abs(Y[active, : problem.n]), axis=1)
        out = r >= bound * (1 - 1e-9)
        diverged[active[out]] = True
        active = active[~out]
        t0 = t_end
        if sol.status == 1:
            continue  # go on with the others from the event time
        X = Y[active, :na]
        if len(active) and np.all(np.linalg.norm(X[:, : problem.n], axis=1) < 1e-8):
            break
        if len(active) and tail_value is not None:  # the rest of every cost is below 1e-10 of it
            tail = math.exp(-gamma * t0) * np.abs(tail_value(X))
            if np.all(tail <= 1e-10 * (1 + np.abs(Y[active, na]))):
                break
    X = Y[:, :na]
    cost = Y[:, na].copy()
    r = np.linalg.norm(X[:, : problem.n], axis=1)
    diverged |= ~np.isfinite(cost) | ~np.isfinite(r)
    tail = np.zeros(N)
    if tail_value is not None:
        ok = ~diverged
        tail[ok] = math.exp(-gamma * t0) * tail_value(X[ok])
    reached = (r < 1e-6) | (np.abs(tail) <= 1e-10 * (1 + np.abs(cost)))  # at the origin, or its cost is spent
    cost = cost + tail
    cost[diverged] = np.inf
    reached &= ~diverged
    info = {"t_final": t0, "rhs_evaluations": int(nfev), "tail_max": float(np.max(np.abs(tail))),
            "integrator": f"DOP853 rtol {rtol:g}", "divergence_bound": bound}
    return cost, reached, diverged, np.array(ts), np.stack(paths, 0), info


def _deterministic_exit(problem, rho, u_of, X0, horizon, rtol):
    """One trajectory at a time with a terminal event at ∂𝕏."""
    from scipy.integrate import solve_ivp

    na = problem.n_aug
    gamma = problem.discount
    Rm = np.asarray(problem.control_weight, float)
    dist = functools.partial(_distance_inside, problem.domain)
    costs, exited, paths, ts_all = [], [], [], np.linspace(0, horizon, 101)
    for i, x0 in enumerate(X0):
        def rhs(t, y, i=i):
            X = y[None, :na]
            U = u_of(X, t, np.array([i]))
            f = problem.evaluate("drift", X, rho)[0]
            g = problem.evaluate("input_matrix", X, rho)[0]
            L = problem.evaluate("state_cost", X, rho)[0] + U[0] @ Rm @ U[0]
            return np.concatenate([f + g @ U[0], [math.exp(-gamma * t) * L]])

        def event(t, y):
            return dist(y[None, : problem.n])[0]

        event.terminal, event.direction = True, -1
        sol = solve_ivp(rhs, (0, horizon), np.concatenate([x0, [0.0]]), method="DOP853", rtol=rtol,
                        atol=rtol * 1e-2, events=event, dense_output=True)
        y = sol.y[:, -1]
        c = y[na]
        hit = len(sol.t_events[0]) > 0
        if hit:
            te = sol.t_events[0][0]
            ye = sol.y_events[0][0]
            c = ye[na] + math.exp(-gamma * te) * problem.evaluate("terminal_cost", ye[None, :na], rho)[0]
        costs.append(c)
        exited.append(hit)
        tt = np.clip(ts_all, 0, sol.t[-1])
        paths.append(sol.sol(tt)[:na].T)
    return np.array(costs), np.array(exited), ts_all, np.stack(paths, 1)


# ---------------------------------------------------------------------- stochastic
def _distance_inside(domain, X):
    """Signed distance to ∂𝕏, positive inside, (N,)."""
    if isinstance(domain, Ball):
        return domain.radius - np.linalg.norm(X - np.asarray(domain.center), axis=1)
    lo, hi = np.asarray(domain.lower), np.asarray(domain.upper)
    return np.min(np.minimum(X - lo, hi - X), axis=1)


def _outward_normal(domain, X):
    if isinstance(domain, Ball):
        d = X - np.asarray(domain.center)
        return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
    lo, hi = np.asarray(domain.lower), np.asarray(domain.upper)
    gaps = np.concatenate([X - lo, hi - X], axis=1)
    k = np.argmin(gaps, axis=1)
    nrm = np.zeros_like(X)
    n = X.shape[1]
    idx = np.arange(len(X))
    nrm[idx, k % n] = np.where(k < n, -1.0, 1.0)
    return nrm


def _crossing_fraction(domain, x0, x1):
    """s in (0, 1] with x0 + s(x1 − x0) on ∂𝕏 (x0 inside, x1 outside)."""
    if isinstance(domain, Ball):
        c = np.asarray(domain.center)
        a0, dx = x0 - c, x1 - x0
        A = np.sum(dx * dx, 1)
        B = 2 * np.sum(a0 * dx, 1)
        C = np.sum(a0 * a0, 1) - domain.radius**2
        return np.clip((-B + np.sqrt(np.maximum(B * B - 4 * A * C, 0))) / np.maximum(2 * A, 1e-300), 0, 1)
    lo, hi = np.asarray(domain.lower), np.asarray(domain.upper)
    dx = x1 - x0
    with np.errstate(divide="ignore", invalid="ignore"):
        s_hi = np.where(dx > 0, (hi - x0) / dx, np.inf)
        s_lo = np.where(dx < 0, (lo - x0) / dx, np.inf)
    return np.clip(np.min(np.minimum(s_hi, s_lo), 1), 0, 1)


def _stochastic(problem, rho, u_of, X0, w0, dt, horizon, rng, tail_value, n_plot=20):
    N, na = X0.shape
    n = problem.n
    gamma = problem.discount
    Rm = np.asarray(problem.control_weight, float)
    exit_problem = not problem.is_regulator
    X = X0.copy()
    alive = np.ones(N, bool)
    cost = np.zeros(N)
    exited = np.zeros(N, bool)
    steps = int(math.ceil(horizon / dt))
    keep = min(n_plot, N)
    stride = max(1, round(0.005 / dt))
    ts, paths = [0.0], [X0[:keep].copy()]
    t = 0.0
    for k in range(steps):
        idx = np.flatnonzero(alive)
        if not len(idx):
            break
        x = X[idx]
        U = u_of(x, t, idx)
        f = problem.evaluate("drift", x, rho)
        g = problem.evaluate("input_matrix", x, rho)
        sig = problem.evaluate("diffusion", x, rho)
        L = problem.evaluate("state_cost", x, rho) + np.einsum("nm,mk,nk->n", U, Rm, U)
        dW = rng.standard_normal((len(idx), sig.shape[2])) * math.sqrt(dt)
        xn = x + dt * (f + np.einsum("nim,nm->ni", g, U)) + np.einsum("niw,nw->ni", sig, dW)
        disc = math.exp(-gamma * t)
        if exit_problem:
            d0 = _distance_inside(problem.domain, x[:, :n])
            d1 = _distance_inside(problem.domain, xn[:, :n])
            out = d1 <= 0
            s = np.ones(len(idx))
            xe = xn.copy()
            if out.any():
                s[out] = _crossing_fraction(problem.domain, x[out, :n], xn[out, :n])
                xe[out, :n] = x[out, :n] + s[out, None] * (xn[out, :n] - x[out, :n])
            inside = ~out
            if inside.any():  # Brownian-bridge crossing between two inside points
                nrm = _outward_normal(problem.domain, x[inside, :n])
                sn2 = np.einsum("ni,niw,njw,nj->n", nrm, sig[inside, :n], sig[inside, :n], nrm)
                p = np.exp(-2 * d0[inside] * d1[inside] / np.maximum(sn2 * dt, 1e-300))
                bridge = rng.random(inside.sum()) < p
                ii = np.flatnonzero(inside)[bridge]
                if len(ii):
                    out[ii] = True
                    s[ii] = 0.5
                    mid = 0.5 * (x[ii, :n] + xn[ii, :n])
                    xe[ii, :n] = _project_to_boundary(problem.domain, mid)
            cost[idx] += disc * L * dt * np.where(out, s, 1.0)
            if out.any():
                te = t + s[out] * dt
                cost[idx[out]] += np.exp(-gamma * te) * problem.evaluate("terminal_cost", xe[out], rho)
                alive[idx[out]] = False
                exited[idx[out]] = True
                xn[out] = xe[out]
        else:
            cost[idx] += disc * L * dt
        X[idx] = xn
        t += dt
        bad = ~np.all(np.isfinite(X), 1) | (np.linalg.norm(X[:, :n], axis=1) > 1e6)
        alive &= ~bad
        if (k + 1) % stride == 0 and len(ts) < 2000:
            ts.append(t)
            paths.append(X[:keep].copy())
    diverged = ~np.all(np.isfinite(X), 1) | (np.linalg.norm(X[:, :n], axis=1) > 1e6)
    tail = np.zeros(N)
    still = alive & ~diverged
    if tail_value is not None and still.any():
        tail[still] = math.exp(-gamma * t) * tail_value(X[still])
    cost = cost + tail
    cost[diverged] = np.inf
    info = {"dt": dt, "t_final": t, "steps": k + 1, "tail_max": float(np.max(np.abs(tail))) if N else 0.0,
            "still_inside_at_horizon": int(still.sum()) if exit_problem else None}
    reached = np.linalg.norm(X[:, :n], axis=1) < 1e-2 if not exit_problem else None
    return cost, exited, reached, diverged, np.array(ts), np.stack(paths, 0), info


def _project_to_boundary(domain, X):
    if isinstance(domain, Ball):
        c = np.asarray(domain.center)
        d = X - c
        return c + domain.radius * d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
    lo, hi = np.asarray(domain.lower), np.asarray(domain.upper)
    gaps = np.concatenate([X - lo, hi - X], axis=1)
    k = np.argmin(gaps, axis=1)
    n = X.shape[1]
    Y = X.copy()
    i = np.arange(len(X))
    Y[i, k % n] = np.where(k < n, lo[k % n], hi[k % n])
    return Y


# ---------------------------------------------------------------------- the driver
def simulate(problem: Problem, rho, value_function: ValueFunction, *, J_predicted: Optional[float] = None,
             samples: int = 2000, seed: int = 0, dt: float = 1e-3, horizon: Optional[float] = None,
             rtol: float = 1e-10) -> SimulationResult:
    """Run the solution's control law in closed loop (open loop for ``trajopt``) and measure J.

    Parameters
    ----------
    problem, rho
        The problem and the design.
    value_function
        A solver's V̂ (its gradient gives the feedback), or an
        :class:`~codesign.hjb.trajopt.OpenLoopValue` whose controls are replayed.
    J_predicted
        The solver's J, reported beside J_sim.
    samples
        Monte Carlo paths (stochastic problems, and deterministic ones with n_aug > 4).
    seed
        Seeds the initial-state samples and the noise.
    dt
        Euler–Maruyama step.
    horizon
        Final time; default 200 (deterministic), −ln(1e-8)/γ (stochastic regulators) or
        50 (exit-time problems, where the paths leave 𝕏 long before).
    rtol
        Relative tolerance of the ODE integrator.
    """
    from .hjb.trajopt import OpenLoopValue

    t_start = time.perf_counter()
    rho = problem.check_rho(rho)
    if samples < 2:
        raise UsageError(f"--samples must be at least 2, got {samples}")
    if not dt > 0:
        raise UsageError(f"--dt must be positive, got {dt}")
    rng = np.random.default_rng(seed)
    open_loop = isinstance(value_function, OpenLoopValue)
    if horizon is None:
        if problem.is_stochastic and problem.is_regulator:
            horizon = -math.log(1e-8) / problem.discount
        elif problem.is_stochastic or not problem.is_regulator:
            horizon = 50.0
        else:
            horizon = 200.0
    if open_loop:
        X0, w0 = value_function.nodes, value_function.weights
        base = _open_loop(problem, rho, value_function)
        if problem.is_stochastic:  # repeat every node over fresh noise paths
            reps = max(1, samples // len(X0))
            X0 = np.repeat(X0, reps, axis=0)
            w0 = np.repeat(w0, reps) / reps
            U_rep = np.repeat(value_function.controls, reps, axis=0)
            ol = OpenLoopValue(rho, X0, w0, np.repeat(value_function.values, reps), value_function.times, U_rep,
                               value_function.piecewise_constant)
            base = _open_loop(problem, rho, ol)
        law = base
        tail_value = None
        kind = "open-loop replay of the trajopt controls (then the LQR of the linearisation after T)"
    else:
        fb = feedback(problem, rho, value_function)

        def law(X, t, idx):
            return fb(X)

        tail_value = value_function.value
        kind = "closed-loop feedback u = −½R⁻¹gᵀ∂ₓV̂"
        rule = None if problem.is_stochastic else _rule(problem)
        if rule is not None:
            X0, w0 = rule
        else:
            X0 = problem.sample(rng, samples)
            h = problem.weight_density(X0)
            w0 = h / h.sum()

    reached = exited = None
    if problem.is_stochastic:
        cost, ex, re, diverged, ts, paths, info = _stochastic(problem, rho, law, X0, w0, dt, horizon, rng,
                                                              tail_value)
        exited, reached = (ex, None) if not problem.is_regulator else (None, re)
        method = (f"{kind}; Euler–Maruyama, dt = {dt:g}, {len(X0)} paths"
                  + (", Brownian-bridge exit correction" if not problem.is_regulator else f", T = {horizon:.3g}"))
    elif problem.is_regulator:
        cost, reached, diverged, ts, paths, info = _deterministic_regulator(problem, rho, law, X0, horizon, rtol,
                                                                            tail_value)
        method = f"{kind}; {len(X0)} {'trajopt nodes' if open_loop else 'Gauss nodes of ω'}, {info['integrator']}"
    else:
        cost, exited, ts, paths = _deterministic_exit(problem, rho, law, X0, horizon, rtol)
        diverged = ~np.isfinite(cost)
        info = {"integrator": f"DOP853 rtol {rtol:g}, terminal event at ∂𝕏"}
        method = f"{kind}; {len(X0)} initial states, {info['integrator']}"

    Jp = problem.evaluate_design_cost(rho)
    finite = np.isfinite(cost)
    integral = float(np.sum(w0 * cost)) if finite.all() else float("inf")
    J_sim = problem.w_p * Jp + problem.w_c * integral
    if problem.is_stochastic or (not open_loop and _rule(problem) is None):
        # Monte Carlo: weighted mean with w0 ∝ h, its standard error by the ratio estimator
        if finite.all():
            Nn = len(cost)
            z = Nn * w0 * cost
            se = problem.w_c * float(np.std(z, ddof=1) / math.sqrt(Nn))
        else:
            se = float("inf")
        ci = (J_sim - _Z95 * se, J_sim + _Z95 * se)
        info["standard_error"] = se
    else:
        bound = problem.w_c * (info.get("tail_max", 0.0) + 10 * rtol * max(abs(integral), 1.0))
        ci = (J_sim - bound, J_sim + bound)
        info["error_bound"] = bound
    worst = int(np.argmax(np.where(finite, cost, np.inf)))
    rel = None
    if J_predicted is not None and np.isfinite(J_predicted) and J_predicted != 0:
        rel = float((J_sim - J_predicted) / abs(J_predicted))
    return SimulationResult(
        J_sim=float(J_sim), J_sim_ci95=tuple(float(v) for v in ci), J_predicted=J_predicted,
        integral_sim=integral, design_cost=Jp, n_trajectories=int(len(X0)), method=method,
        fraction_reached_origin=None if reached is None else float(np.mean(reached)),
        fraction_exited=None if exited is None else float(np.mean(exited)),
        fraction_diverged=float(np.mean(diverged)),
        worst_case={"x0": X0[worst].tolist(), "cost": float(cost[worst])},
        relative_difference=rel, wall_time_s=time.perf_counter() - t_start, details=info,
        sample_paths=(ts, paths[:, np.unique(np.linspace(0, paths.shape[1] - 1, 24).round().astype(int))]),
    )


# ---------------------------------------------------------------------- result folders
def load_run(result_dir):
    """Rebuild (problem, record, value function) from a ``codesign solve`` result folder."""
    from .io import read_json
    from .loading import load_problem

    folder = Path(result_dir)
    if not (folder / "result.json").is_file():
        raise UsageError(f"{folder} has no result.json: give the --out folder of a codesign solve run")
    record = read_json(folder / "result.json")
    if not (folder / "solution.json").is_file():
        raise UsageError(f"{folder} has no solution.json (the run did not produce a solution: status "
                         f"{record.get('status')!r}); nothing to simulate")
    solution = read_json(folder / "solution.json")
    spec = record.get("problem_spec") or record["problem"]
    params = {k: str(v) for k, v in (record.get("params") or {}).items()}
    problem, _ = load_problem(spec, params)
    vf = value_function_from_dict(solution["value_function"], problem, folder, record)
    return problem, record, vf


def value_function_from_dict(d: dict, problem: Problem, folder=None, record=None) -> ValueFunction:
    """The inverse of ``ValueFunction.to_dict`` for every solver."""
    kind = d.get("kind")
    if kind == "pinn":
        from .hjb.pinn import PINNValue

        return PINNValue.load(Path(folder) / d.get("weights_file", "model.pt"), problem)
    if kind == "galerkin":
        from .hjb.galerkin import GalerkinValue

        return GalerkinValue.from_dict(d, problem)
    if kind == "quadratic":
        from .hjb.riccati import QuadraticValue
        from .registry import make_solver

        rho = np.asarray(record["rho"], float) if record else None
        solve_node = None
        if record is not None:
            opts = {k: str(v) for k, v in (record.get("options") or {}).items()}
            solver, _ = make_solver("lqr", opts)
            solve_node = functools.partial(solver._P_c, problem, rho)
        return QuadraticValue.from_dict(d, solve_node)
    if kind == "trajopt":
        from .hjb.trajopt import OpenLoopValue

        return OpenLoopValue.from_dict(d)
    raise UsageError(f"unknown value-function kind {kind!r} in solution.json")


def plot_simulation(problem: Problem, rho, value_function, result: SimulationResult, path=None):
    """Sample trajectories in the (x1, x2) plane over the closed-loop vector field.

    Saves to ``path`` when given; returns the matplotlib Figure.
    """
    from matplotlib.figure import Figure

    from .hjb.trajopt import OpenLoopValue
    from .plots import _save

    ts, paths = result.sample_paths
    fig = Figure(figsize=(5.6, 4.8))
    ax = fig.subplots()
    n = problem.n
    if n >= 2:
        dom = problem.domain
        lo = np.asarray(dom.lower) if isinstance(dom, Box) else np.asarray(dom.center) - dom.radius
        hi = np.asarray(dom.upper) if isinstance(dom, Box) else np.asarray(dom.center) + dom.radius
        if not isinstance(value_function, OpenLoopValue):
            g1, g2 = np.meshgrid(np.linspace(lo[0], hi[0], 17), np.linspace(lo[1], hi[1], 17))
            X = np.zeros((g1.size, problem.n_aug))
            X[:, 0], X[:, 1] = g1.ravel(), g2.ravel()
            if problem.p:
                X[:, n:] = [0.5 * (u.low + u.high) for u in problem.uncertain]
            U = feedback(problem, rho, value_function)(X)
            F = problem.evaluate("drift", X, rho) + np.einsum("nim,nm->ni", problem.evaluate("input_matrix", X, rho), U)
            ax.quiver(g1, g2, F[:, 0].reshape(g1.shape), F[:, 1].reshape(g1.shape), color="0.6", angles="xy",
                      label="closed-loop field f + g u (other states 0)")
        for k in range(paths.shape[1]):
            ax.plot(paths[:, k, 0], paths[:, k, 1], lw=1, color="C0", alpha=0.8,
                    label="trajectories" if k == 0 else None)
            ax.plot(paths[0, k, 0], paths[0, k, 1], "o", ms=3, color="C1", label="x0" if k == 0 else None)
        if isinstance(dom, Ball):  # the section x3 = … = 0 of the ball
            th = np.linspace(0, 2 * np.pi, 200)
            ax.plot(dom.center[0] + dom.radius * np.cos(th), dom.center[1] + dom.radius * np.sin(th), "k--", lw=0.8)
        ax.set_xlabel(f"{'x1'} (state units)")
        ax.set_ylabel(f"{'x2'} (state units)")
        pad = 0.15 * (hi - lo)
        ax.set_xlim(lo[0] - pad[0], hi[0] + pad[0])
        ax.set_ylim(lo[1] - pad[1], hi[1] + pad[1])
    else:
        for k in range(paths.shape[1]):
            ax.plot(ts, paths[:, k, 0], lw=1, color="C0", label="trajectories" if k == 0 else None)
        ax.set_xlabel("t (time units)")
        ax.set_ylabel("x1 (state units)")
    lo_ci, hi_ci = result.J_sim_ci95
    title = f"{problem.name}, ρ = {np.round(rho, 4).tolist()}: J_sim = {result.J_sim:.4g} [{lo_ci:.4g}, {hi_ci:.4g}]"
    if result.J_predicted is not None:
        title += f"\nJ predicted = {result.J_predicted:.4g}"
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper right")
    if path is not None:
        _save(fig, Path(path))
    return fig
