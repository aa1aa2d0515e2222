"""The integrators behind :func:`codesign.simulation.simulate`: batched DOP853 for deterministic
regulators, one trajectory at a time with an exit event for deterministic exit-time problems,
and Euler–Maruyama with interpolated and Brownian-bridge exits for stochastic problems.

Each takes the closed loop ``closed_loop(X, t, rows) ->`` :class:`Flow` (f + g u, L̂ + uᵀRu and,
for a feedback law, the ∂ₓV̂ it came from) for the batch X of the trajectories ``rows`` and
returns the discounted cost of every trajectory with what happened to it;
:mod:`codesign.simulation` turns that into J_sim.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import NamedTuple, Optional

import numpy as np

from .control_variates import MonomialFeatures
from .errors import CodesignError
from .heartbeat import stage

__all__ = ["deterministic_regulator", "deterministic_exit", "euler_maruyama", "REACHED_RADIUS", "REACHED_TAIL",
           "Budget", "SimulationBudgetError", "Flow", "Trajectories", "saturation_fractions", "diverged_states"]

#: A regulator's trajectory has reached the origin within this fraction of the domain's extent ...
#: The default final time of a deterministic regulator's closed loop (simulate, the polish):
#: a converged regulator has met the reached tests well before it.
REGULATOR_HORIZON = 200.0
REACHED_RADIUS = 1e-4
#: ... or once its remaining cost e^{−γt}V̂(x_t) is below this fraction of its cost so far.
REACHED_TAIL = 1e-6
#: A trajectory still this fraction of the domain's extent from the origin when the run ends
#: (at its horizon, or once every cost has settled) does not come back: with a bounded input,
#: its state lies outside what the actuator can bring to the origin.
FAR_AT_END = 0.05
#: A trajectory has diverged where a state is not finite or |x_i| reaches this many times the
#: domain's extent: the one definition for every integrator.
DIVERGENCE_WIDTHS = 100.0


def diverged_states(problem, X) -> np.ndarray:
    """(N,) bool: the states X (N, n_aug) that count as diverged (:data:`DIVERGENCE_WIDTHS`)."""
    with np.errstate(invalid="ignore"):
        far = np.max(np.abs(X[:, : problem.n]), axis=1, initial=0.0) >= DIVERGENCE_WIDTHS * problem.domain.extent()
    return ~np.all(np.isfinite(X), axis=1) | far


@dataclass(frozen=True)
class Trajectories:
    """What every integrator returns: each trajectory's discounted cost and what became of it.

    Attributes
    ----------
    cost
        (N,) the discounted cost, with the remaining cost e^{−γt}V̂(x_t) of a trajectory still
        running at the end (regulators) or the boundary cost of its exit; inf where diverged.
    diverged
        (N,) bool, by :func:`diverged_states`.
    reached
        (N,) bool for a deterministic regulator: within ``REACHED_RADIUS`` of the domain's
        extent of the origin, or its remaining cost below ``REACHED_TAIL`` of its cost so far.
        None elsewhere (a noisy path never settles at the origin; an exit-time path leaves).
    exited
        (N,) bool for an exit-time problem: the trajectory left 𝕏. None for a regulator.
    times, paths
        (T,) and (T, N_plot, n_aug): a few trajectories for the figures.
    info
        The integrator's details (``t_final``, ``tail_max``, ...).
    martingale
        Stochastic problems under a feedback: each path's Σ e^{−γt}∂ₓV̂ᵀσΔW (a zero-mean
        control variate of its cost); None otherwise.
    """

    cost: np.ndarray
    diverged: np.ndarray
    reached: Optional[np.ndarray]
    exited: Optional[np.ndarray]
    times: np.ndarray
    paths: np.ndarray
    info: dict = field(default_factory=dict)
    martingale: Optional[np.ndarray] = None


class Flow(NamedTuple):
    """A closed loop evaluated at a batch of N states."""

    drift: np.ndarray  #: f + g u (N, n_aug)
    cost: np.ndarray  #: L̂ + uᵀRu (N,)
    value_gradient: Optional[np.ndarray] = None  #: ∂ₓV̂ (N, n) of a feedback law (None: open loop)
    control: Optional[np.ndarray] = None  #: the feedback's u (N, m), where the law is a feedback


class SimulationBudgetError(CodesignError):
    """A simulation ran out of its wall-clock or step budget."""


class Budget:
    """A wall-clock limit for one simulation, checked at every right-hand side or step."""

    def __init__(self, max_seconds: float | None):
        self.max_seconds = max_seconds
        self.t0 = time.perf_counter()

    def check(self, where: str = "") -> None:
        if self.max_seconds is not None and time.perf_counter() - self.t0 > self.max_seconds:
            raise SimulationBudgetError(
                f"the simulation ran out of its budget of {self.max_seconds:g} s{where}; raise the budget "
                "(max_seconds), or lower the samples or the horizon")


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


def euler_maruyama(problem, rho, closed_loop, X0, w0, dt, horizon, rng, tail_value, n_plot=20,
                   budget: Budget | None = None, design_gradient: bool = False) -> Trajectories:
    """Euler–Maruyama paths from X0 to ``horizon`` (or their exit), as :class:`Trajectories`.

    Its ``martingale`` (N,) is Σ_k e^{−γt_k} ∂ₓV̂(X_k)ᵀσ(X_k)ΔW_k over each path's steps inside 𝕏 where
    the law is a feedback (:attr:`Flow.value_gradient`; zeros for open loop): every term has
    mean zero (X_k is known before ΔW_k is drawn), and by Itô's formula cost − V̂(x₀) −
    martingale is, for a V̂ that solves its own HJB, e^{−γτ}(M − V̂)(X_τ) plus the step's
    error, so it serves as a control variate of the cost's Monte Carlo noise.

    With ``design_gradient`` (a feedback law whose σ does not depend on ρ) ``info`` also holds
    ``design_gradient`` (N, l): each path's Σ_k e^{−γt_k} ∂_ρH(X_k) Δt + e^{−γτ} ∂_ρM(X_τ) with
    ∂_ρH = ∂_ρ[L̂ + ∂ₓV̂ᵀ(f + g u)] at u and ∂ₓV̂ held fixed: by the envelope theorem and
    Feynman–Kac its mean is ∂_ρV(x₀) where V̂ solves its HJB (the HJB differentiated in ρ is
    linear in ∂_ρV with the closed loop's generator). Paths still inside at the horizon add
    nothing for the time after it. ∂_ρH is summed at every step: summing every few steps, each
    term standing for its stride, is biased, as a path that exits inside a stride would have
    its last term counted for steps it never took.
    ``info["design_gradient_features"]`` (N, 2p) then holds the control variates of
    :mod:`codesign.control_variates`: each path's φ_j(x₀) − E_ωφ_j and its martingale
    Σ_k e^{−γt_k}∇φ_j(X_k)ᵀσΔW_k, all of mean zero."""
    run = _Paths(problem, rho, X0, dt, rng, design_gradient)
    steps = int(math.ceil(horizon / dt))
    keep = min(n_plot, len(X0))
    stride = max(1, round(0.005 / dt))
    ts, paths = [0.0], [X0[:keep].copy()]
    k = 0
    for k in range(steps):
        if budget is not None:
            budget.check(f" at step {k} of {steps} (t = {run.t:.4g})")
        if not run.step(closed_loop, k, steps):
            break
        if (k + 1) % stride == 0 and len(ts) < 2000:
            ts.append(run.t)
            paths.append(run.X[:keep].copy())
    return run.outcome(tail_value, X0, k + 1, np.array(ts), np.stack(paths, 0))


class _Paths:
    """The state of :func:`euler_maruyama`'s paths: positions, costs, which still run, and the
    sums kept beside the cost (the martingale, the design gradient and its control variates)."""

    def __init__(self, problem, rho, X0, dt, rng, design_gradient):
        N = len(X0)
        self.problem, self.rho, self.dt, self.rng = problem, rho, dt, rng
        self.sigma_at, self.sigma_const = _diffusion(problem, rho)
        self.exit_problem = not problem.is_regulator
        self.X = X0.copy()
        self.dist = problem.domain.distance_inside(X0[:, :problem.n]) if self.exit_problem else None
        self.alive = np.ones(N, bool)
        self.cost, self.mart = np.zeros(N), np.zeros(N)
        self.grad = np.zeros((N, problem.l)) if design_gradient else None
        self.feats = MonomialFeatures.for_problem(problem, N) if design_gradient else None
        self.Zf = np.zeros((N, self.feats.count)) if self.feats is not None else None
        self.exited = np.zeros(N, bool)
        self.t = 0.0

    def _noise(self, x):
        dt, rng = self.dt, self.rng
        if self.sigma_const is not None:  # additive noise: one product for the batch
            dW = rng.standard_normal((len(x), self.sigma_const.shape[1])) * math.sqrt(dt)
            return dW @ self.sigma_const.T, None
        sig = self.sigma_at(x)
        dW = rng.standard_normal((len(x), sig.shape[2])) * math.sqrt(dt)
        return np.matmul(sig, dW[:, :, None])[:, :, 0], sig

    def step(self, closed_loop, k, steps) -> bool:
        """One step of every running path; False where none runs."""
        problem, n, dt, t = self.problem, self.problem.n, self.dt, self.t
        idx = np.flatnonzero(self.alive)
        if k % 64 == 0:
            stage(f"simulate: Euler–Maruyama step {k} of {steps}, {len(idx)} of {len(self.X)} paths still running")
        if not len(idx):
            return False
        x = self.X[idx]
        flow = closed_loop(x, t, idx)
        L, dV = flow.cost, flow.value_gradient
        noise, sig = self._noise(x)
        xn = x + dt * flow.drift + noise
        disc = math.exp(-problem.discount * t)
        if dV is not None:
            self.mart[idx] += disc * np.einsum("ni,ni->n", dV[:, :n], noise[:, :n])
        if self.Zf is not None:
            self.Zf[idx] += disc * np.einsum("npi,ni->np", self.feats.gradients(x), noise)
        if self.exit_problem:
            frac = self._exits(idx, x, xn, sig, L, disc)
        else:
            self.cost[idx] += disc * L * dt
            frac = np.ones(len(idx))
        if self.grad is not None:
            self.grad[idx] += (disc * dt * frac)[:, None] * problem.hamiltonian_drho(x, self.rho, dV[:, :n], flow.control)
        self.X[idx] = xn
        self.t = t + dt
        self.alive &= ~diverged_states(problem, self.X)
        return True

    def _exits(self, idx, x, xn, sig, L, disc):
        """The step's cost and exits of an exit-time problem (xn is moved to the exit point in
        place): the fraction of the step each path spent inside."""
        problem, n, dt, t, gamma = self.problem, self.problem.n, self.dt, self.t, self.problem.discount
        d0 = self.dist[idx]
        d1 = problem.domain.distance_inside(xn[:, :n])
        self.dist[idx] = d1
        out = d1 <= 0
        s = np.ones(len(idx))
        xe = xn.copy()
        if out.any():
            s[out] = problem.domain.crossing_fraction(x[out, :n], xn[out, :n])
            xe[out, :n] = x[out, :n] + s[out, None] * (xn[out, :n] - x[out, :n])
        inside = ~out
        if inside.any():  # Brownian-bridge crossing between two inside points
            nrm = problem.domain.outward_normal(x[inside, :n])
            if self.sigma_const is not None:  # σᵀν: the normal's noise
                sn = nrm @ self.sigma_const[:n]
            else:
                sn = np.matmul(nrm[:, None, :], sig[inside, :n])[:, 0]
            sn2 = (sn * sn).sum(1)
            p = np.exp(-2 * d0[inside] * d1[inside] / np.maximum(sn2 * dt, 1e-300))
            bridge = self.rng.random(inside.sum()) < p
            ii = np.flatnonzero(inside)[bridge]
            if len(ii):
                out[ii] = True
                s[ii] = 0.5
                mid = 0.5 * (x[ii, :n] + xn[ii, :n])
                xe[ii, :n] = problem.domain.project_to_boundary(mid)
        frac = np.where(out, s, 1.0)
        self.cost[idx] += disc * L * dt * frac
        if out.any():
            te = t + s[out] * dt
            self.cost[idx[out]] += np.exp(-gamma * te) * problem.M(xe[out], self.rho)
            if self.grad is not None:
                self.grad[idx[out]] += np.exp(-gamma * te)[:, None] * problem.dM_drho(xe[out], self.rho).reshape(
                    -1, problem.l)
            self.alive[idx[out]] = False
            self.exited[idx[out]] = True
            xn[out] = xe[out]
        return frac

    def outcome(self, tail_value, X0, steps, ts, paths) -> Trajectories:
        problem, N, X, t = self.problem, len(self.X), self.X, self.t
        diverged = diverged_states(problem, X)
        tail = np.zeros(N)
        still = self.alive & ~diverged
        if tail_value is not None and still.any():
            tail[still] = math.exp(-problem.discount * t) * tail_value(X[still])
        cost = self.cost + tail
        cost[diverged] = np.inf
        info = {"dt": self.dt, "t_final": t, "steps": steps, "tail_max": float(np.max(np.abs(tail))) if N else 0.0,
                "still_inside_at_horizon": int(still.sum()) if self.exit_problem else None}
        if self.grad is not None:
            self.grad[diverged] = np.nan
            info["design_gradient"] = self.grad
            if self.feats is not None:  # the control variates of the design gradient (codesign.control_variates)
                info["design_gradient_features"] = np.hstack([self.feats.values(X0) - self.feats.mean, self.Zf])
                info["design_gradient_feature_variance"] = np.concatenate([self.feats.mean_variance,
                                                                           np.zeros(self.feats.count)])
        return Trajectories(cost=cost, diverged=diverged, reached=None,
                            exited=self.exited if self.exit_problem else None, times=ts, paths=paths, info=info,
                            martingale=self.mart)


def _diffusion(problem, rho):
    """(X ↦ σ(X; ρ) (N, n_aug, w), and σ (n_aug, w) where it does not depend on the state, else
    None). σ(X) comes from the problem's torch form in float64, one batched call per step (the
    CasADi form's conversion of its (n·N × w) output to NumPy cost 1.5 ms a step at 256 paths,
    d = 10); additive noise, whose CasADi expression does not depend on x, is evaluated once."""
    import casadi as ca
    import torch

    tp = problem.torch(dtype=torch.float64)
    r = torch.as_tensor(np.asarray(rho, float), dtype=torch.float64)

    def sigma(X):
        with torch.no_grad():
            return tp.diffusion(torch.as_tensor(np.ascontiguousarray(X, float)), r).numpy()

    s = problem.symbolic
    constant = None if ca.depends_on(s.sigma, s.xa) else sigma(np.zeros((1, problem.n_aug)))[0]
    return sigma, constant


def saturation_fractions(problem, rho, law, ts, paths) -> dict:
    """How much each bounded input is at its limit along the recorded frames of the paths
    (all trajectories of a deterministic run, the first 20 paths of a stochastic one):
    ``fraction_of_time`` per input, of the time each path is still moving (away from the
    origin by 1e-3 of the domain's extent for regulators, before its exit otherwise), and
    ``fraction_of_trajectories`` that reach the limit at some frame. Also the largest |u_i|/a_i."""
    ts, paths = np.asarray(ts, float), np.asarray(paths, float)
    T, N = paths.shape[:2]
    if T < 2 or N == 0:
        return {}
    dt = np.diff(ts)
    moving = np.any(paths[1:] != paths[:-1], axis=2)
    if problem.is_regulator:
        moving &= np.linalg.norm(paths[:-1, :, : problem.n], axis=2) > 1e-3 * problem.domain.extent()
    k_idx, j_idx = np.nonzero(moving)
    a = problem.control_limit_at(rho)
    m = problem.m
    if not len(k_idx):
        return {"fraction_of_time": [0.0] * m, "fraction_of_trajectories": [0.0] * m, "max_ratio": [0.0] * m}
    U = np.empty((len(k_idx), m))
    for k in np.unique(k_idx):  # one call of the law per frame, on the paths still moving
        sel = k_idx == k
        U[sel] = law(paths[k, j_idx[sel]], float(ts[k]), j_idx[sel]).control
    sat = problem.actuator.saturated(U, a)
    w = dt[k_idx]
    ever = np.zeros((N, m), bool)
    np.logical_or.at(ever, j_idx, sat)
    return {"fraction_of_time": [float(v) for v in (w @ sat) / max(w.sum(), 1e-300)],
            "fraction_of_trajectories": [float(v) for v in ever.mean(0)],
            "max_ratio": [float(v) for v in np.max(np.abs(U) / a, axis=0)],
            "measured_on": f"{T} recorded frames of {N} paths, where they still move"}
