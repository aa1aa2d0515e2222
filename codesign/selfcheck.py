"""A co-design result that checks itself: its own feedback, run in closed loop from a sample of
ω, must realise the cost its value function predicts.

A solver's J rests on ∫ωV̂. Where V̂ is wrong (a spurious HJB solution, an under-trained
network, the LQR of a linearisation on a nonlinear plant) its feedback realises a different
cost from the one V̂ predicts: this check measures both on the same initial states,

    realised  = Σ_i w_i · cost_i,   cost_i = ∫₀^τ e^{−γt}(L̂ + uᵀRu) dt + e^{−γτ}M(X_τ) under u = −½R⁻¹gᵀ∂ₓV̂,
    predicted = Σ_i w_i · V̂(x_i),

x_i ~ ω with weights w_i ∝ h(x_i), and passes when |realised − predicted| ≤ tolerance·|predicted|
(+ 2 standard errors of the paired Monte Carlo difference for stochastic problems). A stochastic
problem's realised cost is that of each path less its Itô martingale Σ e^{−γt}∂ₓV̂ᵀσΔW, a
control variate of mean zero (:func:`~codesign.integrators.euler_maruyama`): for a V̂ that
solves its HJB, cost − V̂(x₀) − martingale is nearly deterministic, so the difference's
standard error falls from about 4% of V to 0.2% on 128 paths of the stochastic LQR at d = 10
(and a V̂ that does not solve it leaves the mean difference, which the martingale does not
change, to show it). The
open-loop ``trajopt`` baseline replays its controls from its own initial states instead.
A result that fails is reported with :attr:`~codesign.vocabulary.RunStatus.UNVERIFIED`.

A V̂ can be right at its design and its design wrong: a network's learned ∂V̂/∂ρ steers the
design (Algorithm 1, and nested IPOPT on a stochastic problem), and the check above looks at
one ρ. For a network on a stochastic problem the same paths therefore also carry each one's
∂_ρ of its cost by the envelope theorem (:func:`~codesign.integrators.euler_maruyama`), so
dJ/dρ = w_p ∂J_p + w_c Σ w_i ∂_ρcost_i is measured without the network's ρ-derivative; where a
step of ``design_step`` of a parameter's range along it (projected on the bounds, less 2
standard errors) would lower J by more than ``tolerance``·|J|, the design is not verified.
(Deterministic regulators have the polish, which follows the same closed-loop gradient.)
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Optional

import numpy as np

from .check_step import resolved_step
from .control_variates import controlled_mean
from .design_gradient import INITIAL_STATES_STREAM, draw_initial_states
from .errors import UsageError
from .sizes import check_paths
from .hjb.base import TorchValueFunction, ValueFunction
from .hjb.trajopt.solver import OpenLoopValue
from .problem import Problem
from .integrators import SimulationBudgetError
from .optimality_check import optimality_check
from .openloop_check import REPLAY_AMPLIFICATION_LIMIT, open_loop_parts, replay_amplification
from .simulation import simulate

__all__ = ["SelfCheck", "CheckOutcome", "check_solution", "check_horizon", "initial_states"]

#: A regulator's trajectory stops once its remaining cost is below this fraction of its
#: cost so far; the remainder is then V̂'s, whose error there is far below the tolerance.
CHECK_TAIL = 1e-4
#: ... or once every cost grew by less than this fraction over the integrator's last chunk
#: of time (20 units), which does not rely on V̂.
CHECK_SETTLED = 1e-5
#: Discounted problems are simulated to the time T with e^{−γT} = this (T = 4.6 for γ = 1): the
#: cost after T, about this fraction of the whole, is V̂'s, so an error of V̂ there reaches the
#: check at 1e-2 of its size, far below the tolerance (1e-4 took twice the steps).
CHECK_DISCOUNT_TAIL = 1e-2


@dataclass(frozen=True)
class SelfCheck:
    """Settings of the self-check (``--check NAME=VALUE`` on the command line).

    Parameters
    ----------
    samples
        Initial states drawn from ω (64) for deterministic problems.
    paths
        Paths of a stochastic problem (128): the paired Monte Carlo difference's standard
        error, which widens the tolerance, falls like 1/√paths; the martingale control variate
        divides it by about ten (the measurements: the design notes, "The self-check").
    tolerance
        Relative disagreement allowed between the realised and the predicted cost (0.02).
    seed
        Seeds the initial states and the noise (0).
    dt
        Euler–Maruyama step of stochastic problems (2e-3), halved while the realised cost
        still depends on it (:mod:`codesign.check_step`).
    rtol
        Relative tolerance of the ODE integrator of deterministic problems (1e-4, as the
        polish's; regulators run the implicit BDF, suited to the stiff closed loops of large
        cost weights). Against 1e-6 the realised cost moved by at most 0.02% on planar,
        Nevistić–Primbs and the plant, a hundredth of the tolerance, in half the time.
    horizon
        Final time (None: e^{−γT} = 1e-2 for discounted problems, else the simulator's default,
        200 for deterministic regulators).
    max_seconds
        Wall-clock budget of the check (120); a check that does not finish in it fails.
    design_step
        The design check's step, a fraction of each parameter's range (0.05).
    optimality
        Deterministic problems: the feedback's realised cost from this many of the check's
        states against the open-loop optimum from the same states (8; 0: off;
        :mod:`codesign.optimality_check`). A feedback more than ``tolerance`` above it fails.
    enabled
        False skips the check (the result is then reported as its strategy found it).

    Examples
    --------
    >>> import codesign
    >>> check = codesign.SelfCheck(tolerance=0.05, samples=32)
    >>> res = codesign.solve("planar", codesign.GalerkinSolver(degree=6), check=check)
    >>> res.success
    True
    """

    samples: int = 64
    paths: int = 128
    tolerance: float = 0.02
    seed: int = 0
    dt: float = 2e-3
    rtol: float = 1e-4
    horizon: Optional[float] = None
    max_seconds: float = 120.0
    design_step: float = 0.05
    optimality: int = 8
    enabled: bool = True

    def __post_init__(self):
        for name in ("samples", "paths"):
            if int(getattr(self, name)) < 2:
                raise UsageError(f"self-check: {name} must be ≥ 2, got {getattr(self, name)!r}")
        for name in ("tolerance", "dt", "rtol", "max_seconds", "design_step"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise UsageError(f"self-check: {name} must be a positive finite number, got {v!r}")
        if int(self.optimality) < 0:
            raise UsageError(f"self-check: optimality must be ≥ 0 (0: off), got {self.optimality!r}")
        for name in ("samples", "paths"):
            check_paths(int(getattr(self, name)), f"self-check {name}")
        if self.horizon is not None and not (math.isfinite(self.horizon) and self.horizon > 0):
            raise UsageError(f"self-check: horizon must be positive (None: the default), got {self.horizon!r}")


@dataclass(frozen=True)
class CheckOutcome:
    """What the self-check measured (JSON-serialisable through :meth:`to_dict`)."""

    passed: bool
    realised: float
    predicted: float
    relative_difference: float
    standard_error: float
    tolerance: float
    samples: int
    fraction_diverged: float
    wall_time_s: float
    method: str
    message: str
    #: The design check (a network on a stochastic problem): the closed loop's dJ/dρ, its
    #: standard errors, and the relative gain of a projected step (None where it does not apply).
    design_gradient: Optional[list] = None
    design_gradient_se: Optional[list] = None
    design_gain: Optional[float] = None
    #: An open-loop (trajopt) result: each part it rests on, re-solved (:mod:`codesign.openloop_check`).
    open_loop: Optional[dict] = None
    #: Bounded inputs: how much each input is at its limit on the check's paths (simulate's ``saturation``).
    saturation: Optional[dict] = None
    #: Bounded regulators: the fraction of the check's trajectories that diverged or were still far
    #: from the origin when the run ended (:data:`~codesign.integrators.FAR_AT_END`).
    fraction_not_reached: Optional[float] = None
    #: A stochastic feedback: the Euler–Maruyama step the check chose and the realised cost at
    #: each step tried (:mod:`codesign.check_step`).
    time_step: Optional[dict] = None
    #: A deterministic feedback: its realised cost from a few states against the open-loop
    #: optimum from them (:mod:`codesign.optimality_check`).
    optimality: Optional[dict] = None

    @property
    def not_null_controllable(self) -> bool:
        """A bounded regulator's check in which some trajectories diverged or never reached the origin."""
        return self.saturation is not None and (
            not math.isfinite(self.realised) or self.fraction_diverged > 0 or (self.fraction_not_reached or 0) > 0)

    def to_dict(self) -> dict:
        return asdict(self)


def check_solution(problem: Problem, rho, value_function: ValueFunction, check: SelfCheck) -> CheckOutcome:
    """Run ``value_function``'s feedback from a sample of ω and compare its cost with V̂ there."""
    t0 = time.perf_counter()
    rho = problem.check_rho(rho)
    try:
        return _check(problem, rho, value_function, check, t0)
    except SimulationBudgetError as e:
        return CheckOutcome(passed=False, realised=math.nan, predicted=math.nan, relative_difference=math.nan,
                            standard_error=math.nan, tolerance=float(check.tolerance), samples=int(check.samples),
                            fraction_diverged=math.nan, wall_time_s=time.perf_counter() - t0, method="",
                            message=f"self-check did not finish: {e}")


def check_horizon(problem: Problem, check: SelfCheck) -> Optional[float]:
    """The check's final time: its ``horizon``, else e^{−γT} = CHECK_DISCOUNT_TAIL for a discounted
    problem (what is left after T is far below the tolerance, and is added from V̂ at the
    paths' ends), else None (the simulator's)."""
    if check.horizon is not None:
        return float(check.horizon)
    if problem.discount > 0:
        return -math.log(CHECK_DISCOUNT_TAIL) / problem.discount
    return None


def initial_states(problem: Problem, check: SelfCheck) -> tuple[np.ndarray, np.ndarray]:
    """The check's initial states x_i ~ ω and their probability weights w_i ∝ h(x_i)
    (:func:`~codesign.design_gradient.draw_initial_states`)."""
    return draw_initial_states(problem, int(check.paths if problem.is_stochastic else check.samples), check.seed)


def _check(problem, rho, value_function, check, t0) -> CheckOutcome:
    horizon = check_horizon(problem, check)
    controlled = False  # whether the paths' martingale control variate was subtracted
    step = None  # a stochastic feedback's resolved step (codesign.check_step)
    if isinstance(value_function, OpenLoopValue) and not problem.is_stochastic:
        parts = open_loop_parts(problem, rho, value_function, check.tolerance)
        if parts is not None:
            return _open_loop_outcome(problem, rho, value_function, check, parts, t0)
    if isinstance(value_function, OpenLoopValue):
        count = int(check.paths if problem.is_stochastic else check.samples)
        sim = simulate(problem, rho, value_function, samples=count, seed=check.seed, dt=check.dt, step_check=False,
                       horizon=horizon, rtol=check.rtol, max_seconds=check.max_seconds)
        X0, w0, cost = sim.trajectories
        predicted_i = np.repeat(value_function.values, max(1, len(X0) // len(value_function.values)))
    else:
        X0, w0 = initial_states(problem, check)
        count = len(X0)
        options = dict(rtol=check.rtol, tail_tol=CHECK_TAIL, method="BDF", settle_tol=CHECK_SETTLED,
                       design_gradient=design_check_applies(problem, value_function))
        if problem.is_stochastic:  # the step at which the realised cost no longer depends on it
            step = resolved_step(problem, rho, value_function, check, horizon, **options)
            sim = step.simulation
        else:
            sim = simulate(problem, rho, value_function, samples=count, seed=check.seed, dt=check.dt,
                           step_check=False, horizon=horizon, initial_states=(X0, w0),
                           max_seconds=check.max_seconds, **options)
        _, _, cost = sim.trajectories
        controlled = sim.martingale is not None  # stochastic problems only
        if controlled:
            cost = cost - sim.martingale
        predicted_i = value_function.value(X0)
    predicted = float(np.sum(w0 * predicted_i))
    finite = bool(np.all(np.isfinite(cost)) and np.all(np.isfinite(predicted_i)))
    realised = float(np.sum(w0 * cost)) if finite else math.inf
    se = 0.0
    if finite and problem.is_stochastic:  # the paired difference's standard error (ratio estimator)
        N = len(cost)
        se = float(np.std(N * w0 * (cost - predicted_i), ddof=1) / math.sqrt(N))
    scale = max(abs(predicted), 1e-300)
    rel = (realised - predicted) / scale if finite else math.inf
    passed = finite and abs(realised - predicted) <= check.tolerance * scale + 2 * se
    what = f"{len(X0)} {'paths' if problem.is_stochastic else 'initial states'} from ω"
    if not finite:
        message = (f"self-check failed: the feedback does not bring every one of {what} to a finite cost "
                   f"({100 * sim.fraction_diverged:.1f}% diverge) where V̂ predicts {predicted:.6g}")
    else:
        message = (f"self-check {'passed' if passed else 'failed'}: on {what} the feedback realises a cost of "
                   f"{realised:.6g} where V̂ predicts {predicted:.6g} ({rel:+.2%}; tolerance ±{check.tolerance:.1%}"
                   + (f" + 2 × {se / scale:.2%} standard error" if se else "")
                   + (", martingale control variate" if controlled else "")
                   + ")")
    design = {}
    if not problem.is_stochastic and not isinstance(value_function, OpenLoopValue):
        design["optimality"] = optimal = optimality_check(problem, rho, X0, cost, int(check.optimality),
                                                          check.tolerance)
        passed, message = _optimality_verdict(optimal, passed, message, check)
    if finite and sim.design_gradient is not None:
        ok, design, note = _design_check(problem, rho, sim, w0, predicted, check)
        passed = passed and ok
        message = f"{message}; {note}"
    saturation = sim.details.get("saturation")
    not_reached = sim.details.get("fraction_far_at_end")  # deterministic regulators: diverged or far at the end
    if saturation is not None:
        if saturation:
            message += (f"; inputs at their bounds {', '.join(f'{v:.1%}' for v in saturation['fraction_of_time'])} of "
                        f"the time (largest |u|/bound {', '.join(f'{v:.3f}' for v in saturation['max_ratio'])})")
        if problem.is_regulator and not_reached:
            passed = False
            message += (f"; {not_reached:.1%} of the trajectories do not come back to the origin within the bounds, "
                        "so those states lie outside what this actuator can bring back")
    return CheckOutcome(passed=bool(passed), realised=realised, predicted=predicted, relative_difference=float(rel),
                        standard_error=se, tolerance=float(check.tolerance), samples=int(len(X0)),
                        fraction_diverged=float(sim.fraction_diverged), wall_time_s=time.perf_counter() - t0,
                        method=sim.method, message=message, saturation=saturation,
                        fraction_not_reached=not_reached if problem.is_bounded and problem.is_regulator else None,
                        time_step=None if step is None else step.to_dict(), **design)


def _optimality_verdict(optimal: dict, passed: bool, message: str, check: SelfCheck) -> tuple[bool, str]:
    """The check's verdict and message with the open-loop comparison's (:mod:`codesign.optimality_check`)."""
    if optimal["passed"] is False:
        return False, (f"{message}; the feedback is not optimal: from {optimal['states']} of those states it "
                       f"realises {optimal['suboptimality']:+.2%} more than the open-loop optimum (tolerance "
                       f"{check.tolerance:.1%})")
    if optimal["passed"]:
        return passed, (f"{message}; optimality: {optimal['suboptimality']:+.3%} against the open-loop optimum "
                        f"from {optimal['states']} states")
    return passed, message


def _open_loop_outcome(problem, rho, vf, check, parts, t0) -> CheckOutcome:
    """A deterministic open-loop result's check: its quadrature and time grid re-solved
    (``parts``), and its controls replayed where the plant's growth lets that mean something."""
    I = parts["integral"]
    T = float(vf.times[-1])
    amp = replay_amplification(problem, rho, T)
    replay = {"amplification": amp, "horizon": T}
    if amp <= REPLAY_AMPLIFICATION_LIMIT:
        sim = simulate(problem, rho, vf, samples=int(check.samples), seed=check.seed, horizon=check_horizon(problem, check),
                       rtol=check.rtol, max_seconds=check.max_seconds)
        realised = float(np.sum(sim.trajectories[1] * sim.trajectories[2]))
        rel = (realised - I) / max(abs(I), 1e-300) if math.isfinite(realised) else math.inf
        replay.update(realised=realised, relative_difference=rel, passed=bool(abs(rel) <= check.tolerance))
        if not replay["passed"]:
            parts["failed"].append("replay")
    else:
        replay.update(passed=None, skipped=(
            f"replay skipped: the linearisation grows by e^(λT) = {amp:.3g} over the horizon, which would multiply "
            "the discretisation error of the controls"))
    parts["parts"]["replay"] = replay
    failed = parts["failed"]
    worst = max((p for p in parts["parts"].values() if "relative_difference" in p),
                key=lambda p: abs(p["relative_difference"]), default={"relative_difference": 0.0})
    rel = float(worst["relative_difference"])
    said = "; ".join(f"{name}: {p['what'] if 'what' in p else 'replay'} "
                     + (f"gives {p['relative_difference']:+.3%}" if "relative_difference" in p else "")
                     + (f" ({p['message']})" if p.get("message") else "")
                     for name, p in parts["parts"].items() if name in failed)
    if failed:
        message = (f"self-check failed: the open-loop ∫ωV = {I:.6g} is not confirmed by its {', '.join(failed)} "
                   f"(tolerance ±{check.tolerance:.1%}): {said}")
    else:
        message = (f"self-check passed: the open-loop ∫ωV = {I:.6g} is confirmed by an independent quadrature "
                   f"({parts['parts']['quadrature']['relative_difference']:+.3%}) and time grid "
                   f"({parts['parts']['discretisation']['relative_difference']:+.3%}); "
                   + (replay["skipped"] if "skipped" in replay else f"replay {replay['relative_difference']:+.2%}"))
    return CheckOutcome(passed=not failed, realised=I * (1 + rel), predicted=I, relative_difference=rel,
                        standard_error=float(parts["parts"]["quadrature"].get("standard_error", 0.0)),
                        tolerance=float(check.tolerance), samples=int(len(vf.values)), fraction_diverged=0.0,
                        wall_time_s=time.perf_counter() - t0, method="open-loop parts re-solved", message=message,
                        open_loop=parts)


def design_check_applies(problem: Problem, value_function: ValueFunction) -> bool:
    """The design check runs for a network (whose ∂V̂/∂ρ is learned) on a stochastic problem
    whose σ does not depend on ρ (:func:`path_gradient_unavailable`)."""
    return path_gradient_unavailable(problem, value_function) is None


def path_gradient_unavailable(problem: Problem, value_function) -> Optional[str]:
    """None where the paths' design gradient measures a network's design on ``problem``, else why not."""
    import casadi as ca

    if not problem.is_stochastic:
        return "the paths' design gradient is for stochastic problems"
    if not isinstance(value_function, TorchValueFunction):
        return "the paths' design gradient is for a network's value function (its ∂V̂/∂ρ is learned)"
    s = problem.symbolic
    if ca.depends_on(s.sigma, s.rho):
        return "σ depends on ρ: the path gradient would need ∂_ρ(σσᵀ)∂²V̂, which it does not measure"
    return None


def _design_check(problem, rho, sim, w0, predicted, check):
    """(passed, CheckOutcome fields, message) of the design check from each path's ∂_ρ cost
    (N, l), averaged with its control variates (:mod:`codesign.control_variates`)."""
    F, var = sim.design_gradient_features if sim.design_gradient_features is not None else (None, None)
    grad_c, se_c, _ = controlled_mean(sim.design_gradient, w0, F, var)
    g = problem.objective_gradient(rho, grad_c)
    se = problem.w_c * se_c
    lo, hi = (np.asarray(b, float) for b in (problem.rho_lower, problem.rho_upper))
    span = hi - lo
    at_lo, at_hi = rho <= lo + 1e-6 * span, rho >= hi - 1e-6 * span
    down = np.where(at_lo, np.maximum(-g, 0.0), np.where(at_hi, np.maximum(g, 0.0), np.abs(g)))  # descent room
    gain_abs = float(np.sum(np.maximum(down - 2 * se, 0.0) * check.design_step * span))
    J = abs(problem.objective(rho, predicted))
    gain = gain_abs / max(J, 1e-300)
    ok = gain <= check.tolerance
    fmt = ", ".join(f"{v:+.4g} ± {e:.2g}" for v, e in zip(g, se))
    note = (f"design check {'passed' if ok else 'failed'}: the closed loop's dJ/dρ = ({fmt}) at ρ = "
            f"{np.round(rho, 6).tolist()}" + ("" if ok else
            f"; a step of {check.design_step:.0%} of the range against it would lower J by {gain:.2%} "
            f"(tolerance {check.tolerance:.1%}): the design is not optimal"))
    return ok, {"design_gradient": g.tolist(), "design_gradient_se": se.tolist(), "design_gain": gain}, note


def null_controllability_probe(problem: Problem, rho, samples: int = 64, max_seconds: float = 60.0) -> Optional[str]:
    """For a bounded regulator whose solve found no admissible feedback: run the LQR of the
    linearisation, saturated at the bounds, from ``samples`` states of ω. Returns what it saw where
    some of them are not brought to the origin (the design's actuator is then too small for ω,
    as far as that feedback and the solver can tell), else None."""
    from .hjb.lqr.riccati import RiccatiSolver

    if not (problem.is_bounded and problem.is_regulator):
        return None
    try:
        lqr = RiccatiSolver(linearize=True).solve(problem, rho)
    except Exception:  # noqa: BLE001 - no LQR to probe with: nothing to say
        return None
    if not lqr.success:
        return None
    X0 = problem.sample(np.random.default_rng([INITIAL_STATES_STREAM, 0]), samples)
    try:
        sim = simulate(problem, rho, lqr.value_function, initial_states=(X0, np.full(samples, 1.0 / samples)),
                       rtol=1e-6, max_seconds=max_seconds, method="BDF", settle_tol=CHECK_SETTLED)
    except SimulationBudgetError:
        return None
    lost = float(sim.details.get("fraction_far_at_end", 0.0))
    if lost <= 0:
        return None
    return (f"the LQR feedback saturated at the bounds {problem.control_limit_at(rho).tolist()} does not bring "
            f"{lost:.0%} of {samples} states of ω to the origin")
