"""Deterministic closed loops: every regulator trajectory as one batched ODE, in chunks, with
the remaining cost e^{−γt}V̂ as its tail; exit-time trajectories one at a time with a terminal
event at ∂𝕏."""

from __future__ import annotations

import math

import numpy as np

from ..heartbeat import stage
from .trajectories import (DIVERGENCE_WIDTHS, FAR_AT_END, REACHED_RADIUS, REACHED_TAIL, Budget, Trajectories,
                           diverged_states)

__all__ = ["deterministic_regulator", "deterministic_exit"]


def deterministic_regulator(problem, rho, closed_loop, X0, horizon, rtol, tail_value, tail_tol: float = 1e-10,
                            budget: Budget | None = None, method: str = "DOP853", settle_tol: float = 0.0,
                            channels: int = 1) -> Trajectories:
    """All trajectories as one ODE, in chunks of 5 time units. A trajectory that leaves
    :data:`DIVERGENCE_WIDTHS` domain widths is stopped by an event and marked diverged; the
    rest go on.

    With ``channels`` > 1 the closed loop's running cost is (N, channels): the first column
    is the cost, the others more discounted integrands (the design gradient of
    :mod:`codesign.outer.polish`), whose integrals are ``info["channels"]`` (N, channels − 1).

    ``method`` is solve_ivp's: ``DOP853`` (explicit, for tight tolerances) or ``BDF``
    (implicit, for stiff closed loops: its finite-difference Jacobian is block-diagonal, one
    block per trajectory, so it costs n_aug + 1 evaluations of the batch). With
    ``settle_tol`` the run also stops once every cost grew by less than that fraction over
    a chunk, whatever V̂ says of the rest (the self-check's rule: it does not trust V̂).
    """
    run = _RegulatorODE(problem, closed_loop, X0, horizon, rtol, budget, method, int(channels))
    run.integrate(tail_value, tail_tol, settle_tol)
    return run.outcome(tail_value)


class _RegulatorODE:
    """The batched ODE of :func:`deterministic_regulator`: its state Y (N, n_aug + channels),
    the trajectories still running, and the frames kept for the figures."""

    def __init__(self, problem, closed_loop, X0, horizon, rtol, budget, method, channels):
        self.problem, self.closed_loop, self.horizon, self.rtol = problem, closed_loop, horizon, rtol
        self.budget, self.method, self.c = budget, method, channels
        self.N, self.na = X0.shape
        self.width = self.na + channels
        self.bound = DIVERGENCE_WIDTHS * problem.domain.extent()
        self.Y = np.hstack([X0, np.zeros((self.N, channels))])
        self.active = np.arange(self.N)
        self.diverged = np.zeros(self.N, bool)
        self.t0, self.nfev = 0.0, 0
        self.ts, self.paths = [0.0], [X0.copy()]

    def _rhs(self, rows):
        M, na, width, c, gamma = len(rows), self.na, self.width, self.c, self.problem.discount

        def rhs(t, y):
            if self.budget is not None:
                self.budget.check(f" at t = {t:.4g}")
            stage(f"simulate: {M} trajectories at t = {t:.4g} of {self.horizon:g}")
            X = y.reshape(M, width)[:, :na]
            dx, L = self.closed_loop(X, t, rows)[:2]
            return np.hstack([dx, (math.exp(-gamma * t) * L).reshape(M, c)]).ravel()

        def escape(t, y):  # crosses zero when some trajectory leaves the bound
            return self.bound - np.max(np.abs(y.reshape(M, width)[:, : self.problem.n]))

        escape.terminal = True
        return rhs, escape

    def _chunk(self, t1):
        """Integrate the running trajectories from t0 to t1 (or an escape event); keep frames."""
        import scipy.sparse as sp
        from scipy.integrate import solve_ivp

        active, width = self.active, self.width
        # one trajectory's Jacobian block: nothing depends on the cost columns, so their columns
        # are empty (n_aug finite-difference groups, not n_aug + channels)
        block = np.zeros((width, width))
        block[:, : self.na] = 1.0
        rhs, escape = self._rhs(active)
        implicit = {"jac_sparsity": sp.block_diag([block] * len(active), format="csc")} \
            if self.method in ("BDF", "Radau") else {}
        sol = solve_ivp(rhs, (self.t0, t1), self.Y[active].ravel(), method=self.method, rtol=self.rtol,
                        atol=self.rtol * 1e-2, t_eval=np.linspace(self.t0, t1, 26)[1:], events=escape, **implicit)
        self.nfev += sol.nfev
        t_end = float(sol.t_events[0][0]) if sol.status == 1 else float(sol.t[-1]) if len(sol.t) else self.t0
        y_end = sol.y_events[0][0] if sol.status == 1 else (sol.y[:, -1] if len(sol.t) else self.Y[active].ravel())
        self.Y[active] = y_end.reshape(len(active), width)
        for k, tk in enumerate(sol.t):
            frame = self.paths[-1].copy()
            frame[active] = sol.y[:, k].reshape(len(active), width)[:, : self.na]
            self.ts.append(float(tk))
            self.paths.append(frame)
        return sol.status, t_end

    def integrate(self, tail_value, tail_tol, settle_tol):
        na, gamma, n = self.na, self.problem.discount, self.problem.n
        chunk = 20.0 if self.method in ("BDF", "Radau") else 5.0  # implicit: fewer restarts
        while len(self.active) and self.t0 < self.horizon:
            before = self.Y[:, na].copy()
            status, t_end = self._chunk(min(self.t0 + chunk, self.horizon))
            Y, active = self.Y, self.active
            if status == -1 or not np.all(np.isfinite(Y[active])):  # the integrator failed
                self.diverged[active[~np.all(np.isfinite(Y[active]), 1)]] = True
                break
            out = np.max(np.abs(Y[active, :n]), axis=1) >= self.bound * (1 - 1e-9)
            self.diverged[active[out]] = True
            self.active = active = active[~out]
            self.t0 = t_end
            if status == 1:
                continue  # go on with the others from the event time
            X = Y[active, :na]
            if len(active) and np.all(np.linalg.norm(X[:, :n], axis=1) < 1e-8):
                break
            if len(active) and tail_value is not None:  # the rest of every cost is below tail_tol of it
                tail = math.exp(-gamma * self.t0) * np.abs(tail_value(X))
                if np.all(tail <= tail_tol * (1 + np.abs(Y[active, na]))):
                    break
            if settle_tol and len(active) and np.all(Y[active, na] - before[active] <= settle_tol * (1 + Y[active, na])):
                break  # every cost has settled: it grew by less than settle_tol over the last chunk

    def outcome(self, tail_value) -> Trajectories:
        problem, na, N = self.problem, self.na, self.N
        X = self.Y[:, :na]
        cost = self.Y[:, na].copy()
        r = np.linalg.norm(X[:, : problem.n], axis=1)
        diverged = self.diverged | ~np.isfinite(cost) | ~np.isfinite(r)
        tail = np.zeros(N)
        if tail_value is not None:
            ok = ~diverged
            tail[ok] = math.exp(-problem.discount * self.t0) * tail_value(X[ok])
        # reached: within REACHED_RADIUS of the domain's extent of the origin, or its remaining
        # cost is below REACHED_TAIL of the cost so far (a converged regulator meets both by t = 200)
        reached = (r < REACHED_RADIUS * problem.domain.extent()) | (np.abs(tail) <= REACHED_TAIL * (1 + np.abs(cost)))
        cost = cost + tail
        cost[diverged] = np.inf
        reached &= ~diverged
        far = (r >= FAR_AT_END * problem.domain.extent()) & ~diverged
        info = {"t_final": self.t0, "rhs_evaluations": int(self.nfev), "tail_max": float(np.max(np.abs(tail))),
                "fraction_far_at_end": float(np.mean(far | diverged)) if N else 0.0,
                "integrator": f"{self.method} rtol {self.rtol:g}", "divergence_bound": self.bound,
                "reached_means": f"|x| < {REACHED_RADIUS:g} × the domain's extent, or remaining cost < "
                                 f"{REACHED_TAIL:g} × the cost so far"}
        if self.c > 1:
            info["channels"] = self.Y[:, na + 1:].copy()
        return Trajectories(cost=cost, diverged=diverged, reached=reached, exited=None, times=np.array(self.ts),
                            paths=np.stack(self.paths, 0), info=info)


def deterministic_exit(problem, rho, closed_loop, X0, horizon, rtol, budget: Budget | None = None) -> Trajectories:
    """One trajectory at a time with a terminal event at ∂𝕏, where M is paid."""
    from scipy.integrate import solve_ivp

    na = problem.n_aug
    gamma = problem.discount
    dist = problem.domain.distance_inside
    costs, exited, paths, ts_all = [], [], [], np.linspace(0, horizon, 101)
    for i, x0 in enumerate(X0):
        def rhs(t, y, i=i):
            if budget is not None:
                budget.check(f" at trajectory {i + 1} of {len(X0)}")
            dx, L = closed_loop(y[None, :na], t, np.array([i]))[:2]
            return np.concatenate([dx[0], [math.exp(-gamma * t) * L[0]]])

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
            c = ye[na] + math.exp(-gamma * te) * problem.M(ye[None, :na], rho)[0]
        costs.append(c)
        exited.append(hit)
        tt = np.clip(ts_all, 0, sol.t[-1])
        paths.append(sol.sol(tt)[:na].T)
    paths = np.stack(paths, 1)
    cost = np.array(costs)
    return Trajectories(cost=cost, diverged=~np.isfinite(cost) | diverged_states(problem, paths[-1]), reached=None,
                        exited=np.array(exited), times=ts_all, paths=paths,
                        info={"integrator": f"DOP853 rtol {rtol:g}, terminal event at ∂𝕏"})
