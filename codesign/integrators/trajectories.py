"""What every closed-loop integrator shares: the closed loop's :class:`Flow` at a batch of
states, the wall-clock :class:`Budget`, the one :class:`Trajectories` type they return, the one
definition of a diverged state, and the fraction of time a bounded input is saturated."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import NamedTuple, Optional

import numpy as np

from ..errors import CodesignError

__all__ = ["REGULATOR_HORIZON", "REACHED_RADIUS", "REACHED_TAIL", "FAR_AT_END", "DIVERGENCE_WIDTHS",
           "diverged_states", "Trajectories", "Flow", "SimulationBudgetError", "Budget", "saturation_fractions"]

#: The default final time of a deterministic regulator's closed loop (simulate, the polish):
#: a converged regulator has met the reached tests well before it.
REGULATOR_HORIZON = 200.0
#: A regulator's trajectory has reached the origin within this fraction of the domain's extent ...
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
