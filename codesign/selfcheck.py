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
A result that fails is reported with :attr:`~codesign.vocabulary.Status.UNVERIFIED`.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Optional

import numpy as np

from .errors import UsageError
from .hjb.base import ValueFunction
from .hjb.trajopt import OpenLoopValue
from .problem import Problem
from .integrators import SimulationBudgetError
from .simulate import simulate

__all__ = ["SelfCheck", "CheckOutcome", "check_solution", "check_horizon", "initial_states"]

#: Entropy that keeps the initial states' random stream apart from the noise's.
INITIAL_STATES_STREAM = 20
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
        error, which widens the tolerance, falls like 1/√paths (with the martingale control
        variate about 0.2% of V at 128 on the stochastic LQR at d = 10, R = 4, and 0.6% at
        d = 5, R = 2, where more paths exit; without it 4–8%). The steps, not the paths,
        cost the time: 3.3, 4.0 and 4.9 s for 64, 128 and 256 paths at d = 10.
    tolerance
        Relative disagreement allowed between the realised and the predicted cost (0.02).
    seed
        Seeds the initial states and the noise (0).
    dt
        Euler–Maruyama step of stochastic problems (2e-3).
    rtol
        Relative tolerance of the ODE integrator of deterministic problems (1e-4, as the
        polish's; regulators run the implicit BDF, suited to the stiff closed loops of large
        cost weights). Against 1e-6 the realised cost moved by at most 0.02% on planar,
        Nevistić–Primbs and the plant, a hundredth of the tolerance, in half the time.
    horizon
        Final time (0: e^{−γT} = 1e-2 for discounted problems, else the simulator's default,
        200 for deterministic regulators).
    max_seconds
        Wall-clock budget of the check (120); a check that does not finish in it fails.
    enabled
        False skips the check (the result is then reported as its strategy found it).
    """

    samples: int = 64
    paths: int = 128
    tolerance: float = 0.02
    seed: int = 0
    dt: float = 2e-3
    rtol: float = 1e-4
    horizon: float = 0.0
    max_seconds: float = 120.0
    enabled: bool = True

    def __post_init__(self):
        for name in ("samples", "paths"):
            if int(getattr(self, name)) < 2:
                raise UsageError(f"self-check: {name} must be ≥ 2, got {getattr(self, name)!r}")
        for name in ("tolerance", "dt", "rtol", "max_seconds"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise UsageError(f"self-check: {name} must be a positive finite number, got {v!r}")
        if not (math.isfinite(self.horizon) and self.horizon >= 0):
            raise UsageError(f"self-check: horizon must be ≥ 0 (0: the default), got {self.horizon!r}")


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
    if check.horizon:
        return float(check.horizon)
    if problem.discount > 0:
        return -math.log(CHECK_DISCOUNT_TAIL) / problem.discount
    return None


def initial_states(problem: Problem, check: SelfCheck) -> tuple[np.ndarray, np.ndarray]:
    """The check's initial states x_i ~ ω and their probability weights w_i ∝ h(x_i), from a
    stream of their own (drawn from the noise's stream, simulate's default_rng(seed), a path's
    first increments would repeat its start)."""
    count = int(check.paths if problem.is_stochastic else check.samples)
    X0 = problem.sample(np.random.default_rng([INITIAL_STATES_STREAM, check.seed]), count)
    h = problem.weight_density(X0)
    return X0, h / h.sum()


def _check(problem, rho, value_function, check, t0) -> CheckOutcome:
    horizon = check_horizon(problem, check)
    controlled = False  # whether the paths' martingale control variate was subtracted
    if isinstance(value_function, OpenLoopValue):
        count = int(check.paths if problem.is_stochastic else check.samples)
        sim = simulate(problem, rho, value_function, samples=count, seed=check.seed, dt=check.dt,
                       horizon=horizon, rtol=check.rtol, max_seconds=check.max_seconds)
        X0, w0, cost = sim.trajectories
        predicted_i = np.repeat(value_function.values, max(1, len(X0) // len(value_function.values)))
    else:
        X0, w0 = initial_states(problem, check)
        count = len(X0)
        sim = simulate(problem, rho, value_function, samples=count, seed=check.seed, dt=check.dt,
                       horizon=horizon, rtol=check.rtol, initial_states=(X0, w0), tail_tol=CHECK_TAIL,
                       max_seconds=check.max_seconds, method="BDF", settle_tol=CHECK_SETTLED)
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
    return CheckOutcome(passed=bool(passed), realised=realised, predicted=predicted, relative_difference=float(rel),
                        standard_error=se, tolerance=float(check.tolerance), samples=int(len(X0)),
                        fraction_diverged=float(sim.fraction_diverged), wall_time_s=time.perf_counter() - t0,
                        method=sim.method, message=message)
