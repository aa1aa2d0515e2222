"""Stochastic closed loops: Euler–Maruyama paths with interpolated and Brownian-bridge exits,
the Itô martingale of each path, and its design gradient by the envelope theorem."""

from __future__ import annotations

import math

import numpy as np

from ..control_variates import MonomialFeatures
from ..heartbeat import stage
from .trajectories import Budget, Trajectories, diverged_states

__all__ = ["euler_maruyama"]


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
