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

import math
import time
from typing import NamedTuple, Optional

import numpy as np

from .cpus import torch_on_one_thread
from .errors import UsageError
from .sizes import check_paths
from .hjb.base import TorchValueFunction, ValueFunction
from .problem.sparse_input import SparseInput, apply
from .hjb.lqr.riccati import discounted_care, lqr_gain
from .openloop_check import REPLAY_AMPLIFICATION_LIMIT, replay_amplification
from .integrators import (REGULATOR_HORIZON, Budget, Flow, Trajectories, deterministic_exit,
                          deterministic_regulator, euler_maruyama, saturation_fractions)
from .problem import Problem
from .simulation_result import Z95, SimulationResult

__all__ = ["SimulationResult", "simulate", "feedback", "initial_state_rule", "closed_loop", "feedback_closed_loop",
           "torch_closed_loop"]



# ---------------------------------------------------------------------- the control laws
def feedback(problem: Problem, rho, value_function: ValueFunction):
    """u(X) = −½ R⁻¹ gᵀ ∂ₓV̂ on a batch (N, n_aug) → (N, m) (:meth:`Problem.feedback`)."""
    rho = np.asarray(rho, float)

    def u(X):
        return problem.feedback(X, rho, value_function.gradient(X))

    return u


def closed_loop(problem: Problem, rho, u_of):
    """The :class:`~codesign.integrators.Flow` (f + g u, L̂ + uᵀRu) at a batch under the control
    law ``u_of(X, t, rows) -> (N, m)``, in NumPy."""
    def dynamics(X, t, rows):
        return _flow(problem, rho, X, u_of(X, t, rows))

    return dynamics


def feedback_closed_loop(problem: Problem, rho, value_function: ValueFunction):
    """:func:`closed_loop` of the feedback u = −½R⁻¹gᵀ∂ₓV̂ of any value function, ∂ₓV̂ in its Flow;
    a value function with its own ``control(X)`` (an exported controller) gives u itself."""
    rho = np.asarray(rho, float)
    control = getattr(value_function, "control", None)
    if control is not None:
        return closed_loop(problem, rho, lambda X, t, rows: control(X))

    def dynamics(X, t, rows):
        dV = value_function.gradient(X)
        U = problem.feedback(X, rho, dV)
        return _flow(problem, rho, X, U)._replace(value_gradient=dV, control=U)

    return dynamics


def _flow(problem, rho, X, U) -> Flow:
    dx = problem.f(X, rho) + problem.input_times(X, rho, U)
    return Flow(dx, problem.L(X, rho) + problem.control_cost(U, rho), control=U)


def torch_closed_loop(problem: Problem, rho, value_function: TorchValueFunction):
    """:func:`closed_loop` of the feedback of a torch value function, one batched torch call per
    evaluation: f, g and L̂ from the problem's torch form, ∂ₓV̂ from its ``torch_gradient`` (float64)."""
    import torch

    tp = problem.torch(dtype=torch.float64)
    r = torch.as_tensor(np.asarray(rho, float), dtype=torch.float64)
    n, p = problem.n, problem.p
    a = tp.control_limit(r)

    def dynamics(X, t, rows):
        Xt = torch.as_tensor(np.asarray(X, float))
        dV = value_function.torch_gradient(r, Xt)[:, :n]
        with torch.no_grad():
            f, g, L = tp.batch_data(Xt, r, sparse_input=True)
            u = tp.feedback(g, dV, a)
            dx = f + (apply(g, u) if isinstance(g, SparseInput) else torch.bmm(g, u.unsqueeze(2)).squeeze(2))
            cost = L + tp.control_cost(u, a)
        dx = dx.numpy()
        return Flow(np.hstack([dx, np.zeros((len(dx), p))]) if p else dx, cost.numpy(), dV.detach().numpy(),
                    u.numpy())

    return dynamics


def _lqr_gain(problem, rho, phi):
    d = problem.linear_quadratic_data(rho, list(phi))
    P = discounted_care(d, problem.control_weight, problem.discount, regularisation=1e-12)
    return lqr_gain(problem, d.B, P)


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
        if problem.is_bounded:  # the LQR tail within the actuator's bounds
            a = problem.control_limit_at(rho)
            out = np.clip(out, -a, a)
        return out

    return u


def _time_step_bias(problem, rho, run, dt, horizon, rng, budget, cost) -> dict:
    """The same initial states at step 2·dt: the difference of the weighted means and its
    standard error (the two runs' noise is independent), and whether it is significant. With a
    weak error J(h) ≈ J + c·h, J(2dt) − J(dt) ≈ c·dt is the bias of J(dt)."""
    w0 = run.w0
    coarse = euler_maruyama(problem, rho, run.law, run.X0, w0, 2 * dt, horizon, rng, run.tail_value,
                            budget=budget).cost
    if not (np.isfinite(cost).all() and np.isfinite(coarse).all()):
        return {"dt": dt, "bias_estimate": None, "significant": False}
    N = len(cost)
    z_fine, z_coarse = N * w0 * cost, N * w0 * coarse
    diff = problem.w_c * float(np.mean(z_coarse - z_fine))
    se = problem.w_c * math.sqrt((np.var(z_fine, ddof=1) + np.var(z_coarse, ddof=1)) / N)
    return {"dt": dt, "J_at_2dt_minus_J": diff, "bias_estimate": diff, "standard_error": se,
            "significant": bool(abs(diff) > 3 * se)}


# ---------------------------------------------------------------------- initial states
def initial_state_rule(problem: Problem, max_nodes: int = 400):
    """Tensor Gauss nodes of ω on 𝕏 × Φ with probability weights (at most ``max_nodes``), or None beyond n_aug = 4."""
    na = problem.n_aug
    if na > 4:
        return None
    return problem.omega_quadrature(max(2, int(math.floor(max_nodes ** (1.0 / na)))))


@torch_on_one_thread()  # many small batched evaluations: one thread is as fast, and stays so under load
def simulate(problem: Problem, rho, value_function: ValueFunction, *, J_predicted: Optional[float] = None,
             samples: int = 2000, seed: int = 0, dt: float = 1e-3, horizon: Optional[float] = None,
             rtol: float = 1e-10, initial_states=None, tail_tol: float = 1e-10,
             max_seconds: Optional[float] = None, method: str = "DOP853", settle_tol: float = 0.0,
             design_gradient: bool = False, step_check: bool = True) -> SimulationResult:
    """Run the solution's control law in closed loop (open loop for ``trajopt``) and measure J.

    Parameters
    ----------
    problem, rho
        The problem and the design.
    value_function
        A solver's V̂ (its gradient gives the feedback), or an
        :class:`~codesign.hjb.trajopt.solver.OpenLoopValue` whose controls are replayed.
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
    initial_states
        ``(X0, w0)``: start from these states with these probability weights instead of
        the Gauss rule or samples of ω (a closed-loop law only); the interval treats them as
        samples.
    tail_tol
        Deterministic regulators stop once every remaining cost e^{−γt}V̂(x_t) is below
        this fraction of the cost so far.
    max_seconds
        A wall-clock budget; past it :class:`~codesign.integrators.SimulationBudgetError`
        is raised (None: no limit).
    method, settle_tol
        Deterministic regulators: solve_ivp's method (``DOP853`` or the implicit ``BDF`` for
        stiff closed loops) and the settled-cost stop of
        :func:`~codesign.integrators.deterministic_regulator`.
    step_check
        Stochastic problems: also run the paths at 2·``dt`` (fresh noise, half the work) and
        report the difference in ``details["time_step"]``: Euler–Maruyama's bias is first
        order in dt, so J(2dt) − J(dt) estimates the bias of J(dt), which the Monte Carlo
        interval does not cover. A difference beyond both runs' noise is a warning in
        :meth:`SimulationResult.summary`.
    design_gradient
        Stochastic problems under a feedback: also estimate each path's ∂_ρ of its cost by the
        envelope theorem (:func:`~codesign.integrators.euler_maruyama`), in
        :attr:`SimulationResult.design_gradient`.
    """
    t_start = time.perf_counter()
    rho = problem.check_rho(rho)
    _check_settings(problem, samples, dt, horizon, max_seconds)
    budget = Budget(max_seconds)
    rng = np.random.default_rng(seed)
    horizon = _default_horizon(problem) if horizon is None else horizon
    run = _law_and_starts(problem, rho, value_function, samples, initial_states, rng)
    if problem.is_stochastic:
        bias_rng = np.random.default_rng([seed, 1])  # the coarse step's noise, apart from the main run's
        traj = euler_maruyama(problem, rho, run.law, run.X0, run.w0, dt, horizon, rng, run.tail_value,
                              budget=budget, design_gradient=design_gradient and not run.open_loop)
        if step_check:
            traj.info["time_step"] = _time_step_bias(problem, rho, run, dt, horizon, bias_rng, budget, traj.cost)
        method = (f"{run.kind}; Euler–Maruyama, dt = {dt:g}, {len(run.X0)} paths"
                  + (", Brownian-bridge exit correction" if not problem.is_regulator else f", T = {horizon:.3g}"))
    elif problem.is_regulator:
        traj = deterministic_regulator(problem, rho, run.law, run.X0, horizon, rtol, run.tail_value, tail_tol,
                                       budget=budget, method=method, settle_tol=settle_tol)
        method = f"{run.kind}; {len(run.X0)} {run.start}, {traj.info['integrator']}"
    else:
        traj = deterministic_exit(problem, rho, run.law, run.X0, horizon, rtol, budget=budget)
        method = f"{run.kind}; {len(run.X0)} initial states, {traj.info['integrator']}"
    return _result(problem, rho, run, traj, method, J_predicted, rtol, time.perf_counter() - t_start)


def _check_settings(problem, samples, dt, horizon, max_seconds) -> None:
    if samples < 2:
        raise UsageError(f"samples must be at least 2, got {samples}")
    check_paths(samples, "samples", problem.n_aug)
    if not (math.isfinite(dt) and dt > 0):
        raise UsageError(f"dt must be positive and finite, got {dt}")
    if horizon is not None and not (math.isfinite(horizon) and horizon > 0):
        raise UsageError(f"horizon must be positive and finite, got {horizon}: with no time to run, J_sim would "
                         "be V̂'s own prediction (the tail estimate), not a check of it")
    if horizon is not None and problem.is_stochastic and horizon < 10 * dt:
        raise UsageError(f"horizon {horizon:g} is less than 10 steps of dt {dt:g}: lower dt or raise the horizon")
    if max_seconds is not None and not max_seconds > 0:
        raise UsageError(f"max_seconds must be positive, got {max_seconds}")


def _default_horizon(problem) -> float:
    """e^{−γT} = 1e-8 for a stochastic regulator; 50 for an exit-time problem (its paths leave 𝕏
    long before); :data:`~codesign.integrators.REGULATOR_HORIZON` for a deterministic regulator."""
    if problem.is_stochastic and problem.is_regulator:
        return -math.log(1e-8) / problem.discount
    if problem.is_stochastic or not problem.is_regulator:
        return 50.0
    return REGULATOR_HORIZON


class _Run(NamedTuple):
    """The control law to run, from which initial states with which weights, and what to say of it."""

    law: object
    X0: np.ndarray
    w0: np.ndarray
    tail_value: object
    kind: str
    start: str
    open_loop: bool


def _law_and_starts(problem, rho, value_function, samples, initial_states, rng) -> _Run:
    from .hjb.trajopt.solver import OpenLoopValue

    if isinstance(value_function, OpenLoopValue):
        return _open_loop_run(problem, rho, value_function, samples)
    if isinstance(value_function, TorchValueFunction):
        law = torch_closed_loop(problem, rho, value_function)
    else:
        law = feedback_closed_loop(problem, rho, value_function)
    kind = "closed-loop feedback u = −½R⁻¹gᵀ∂ₓV̂" + (f" within the bounds ({problem.saturation})" if problem.is_bounded else "")
    rule = None if problem.is_stochastic or initial_states is not None else initial_state_rule(problem)
    if initial_states is not None:
        X0, w0 = (np.asarray(a, float) for a in initial_states)
        start = "given initial states"
    elif rule is not None:
        (X0, w0), start = rule, "Gauss nodes of ω"
    else:
        start = "samples of ω"
        X0 = problem.sample(rng, samples)
        h = problem.weight_density(X0)
        w0 = h / h.sum()
    return _Run(law, X0, w0, value_function.value, kind, start, False)


def _open_loop_run(problem, rho, value_function, samples) -> _Run:
    """trajopt's controls replayed from its own nodes (on a stochastic problem, each node over
    fresh noise paths), then the LQR of the linearisation after T."""
    from .hjb.trajopt.solver import OpenLoopValue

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
    kind = "open-loop replay of the trajopt controls (then the LQR of the linearisation after T)"
    amp = replay_amplification(problem, rho, float(value_function.times[-1]))
    if amp > REPLAY_AMPLIFICATION_LIMIT:
        kind += (f"; ill-conditioned: the plant's linearisation grows by e^(λT) = {amp:.3g} over the replay, "
                 "which multiplies the controls' discretisation error, so J_sim measures the replay, not the "
                 "open-loop optimum (the self-check re-solves its quadrature and time grid instead)")
    return _Run(closed_loop(problem, rho, base), X0, w0, None, kind, "trajopt nodes", True)


def _result(problem, rho, run: _Run, traj: Trajectories, method, J_predicted, rtol, wall) -> SimulationResult:
    """J_sim, its interval and the fractions, from the trajectories' costs."""
    cost, w0, info = traj.cost, run.w0, traj.info
    Jp = problem.evaluate_design_cost(rho)
    finite = np.isfinite(cost)
    integral = float(np.sum(w0 * cost)) if finite.all() else float("inf")
    J_sim = problem.w_p * Jp + problem.w_c * integral
    if problem.is_stochastic or run.start in ("samples of ω", "given initial states"):
        # Monte Carlo (given initial states count as samples): weighted mean with w0 ∝ h, its
        # standard error by the ratio estimator
        if finite.all():
            Nn = len(cost)
            se = problem.w_c * float(np.std(Nn * w0 * cost, ddof=1) / math.sqrt(Nn))
        else:
            se = float("inf")
        ci = (J_sim - Z95 * se, J_sim + Z95 * se)
        info["standard_error"] = se
    else:
        bound = problem.w_c * (info.get("tail_max", 0.0) + 10 * rtol * max(abs(integral), 1.0))
        ci = (J_sim - bound, J_sim + bound)
        info["error_bound"] = bound
    if problem.is_bounded:
        info["saturation"] = saturation_fractions(problem, rho, run.law, traj.times, traj.paths)
    worst = int(np.argmax(np.where(finite, cost, np.inf)))
    rel = None
    if J_predicted is not None and np.isfinite(J_predicted) and J_predicted != 0:
        rel = float((J_sim - J_predicted) / abs(J_predicted))
    ts, paths = traj.times, traj.paths
    return SimulationResult(
        J_sim=float(J_sim), J_sim_ci95=tuple(float(v) for v in ci), J_predicted=J_predicted,
        integral_sim=integral, design_cost=Jp, n_trajectories=int(len(run.X0)), method=method,
        fraction_reached_origin=None if traj.reached is None else float(np.mean(traj.reached)),
        fraction_exited=None if traj.exited is None else float(np.mean(traj.exited)),
        fraction_diverged=float(np.mean(traj.diverged)),
        worst_case={"x0": run.X0[worst].tolist(), "cost": float(cost[worst])},
        relative_difference=rel, wall_time_s=wall, details=info,
        trajectories=(run.X0, w0, cost), martingale=None if run.open_loop else traj.martingale,
        design_gradient=info.pop("design_gradient", None),
        design_gradient_features=(info.pop("design_gradient_features"), info.pop("design_gradient_feature_variance"))
        if "design_gradient_features" in info else None,
        sample_paths=(ts, paths[:, np.unique(np.linspace(0, paths.shape[1] - 1, 24).round().astype(int))]),
    )
