"""What an open-loop (``trajopt``) result rests on, checked part by part.

The open-loop optimum from x₀ is V(x₀), so on a deterministic problem the baseline's J is exact
up to three approximations, and each is checked at the final design by a solve of its own:

* **quadrature over ω**: ∫ωV is a rule over the run's initial states. It is re-estimated on an
  independent set of states, each with its own OCP solve: the tensor Gauss rule with two more
  nodes per dimension (a rule of at most 4), or two fewer (a finer one: cheaper than the run, and
  its difference bounds the finer rule's error, since Gauss rules converge fast on a smooth V),
  or, where the run sampled ω, a fresh sample of the same size (the Monte Carlo standard error
  then enters the comparison, and one above the tolerance is a failure of its own);
* **time grid and horizon**: up to 16 of the run's states, spread through them, re-solved with
  twice the intervals and 1.5× the horizon (the LQR terminal cost stands in for the rest), their
  ω-weighted values compared with the run's at the same states;
* **the NLP**: IPOPT's own convergence, which the run's success already requires.

The replay of the open-loop controls through an accurate integrator, the check this replaces,
says little on a plant whose linearisation is unstable: a control that is right to the grid's
accuracy, replayed, drifts by that error multiplied by the growth e^{λ⁺T} of the linearisation
(λ⁺ its largest real part, T the horizon). Where that growth exceeds
:data:`REPLAY_AMPLIFICATION_LIMIT` the replay is skipped, and the reason recorded.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional

import numpy as np

from .hjb.trajopt.solver import OpenLoopValue
from .problem import Problem

__all__ = ["REPLAY_AMPLIFICATION_LIMIT", "TIME_GRID_STATES", "replay_amplification", "open_loop_parts"]

#: A replay is meaningful where the linearisation grows by at most this factor over its horizon.
REPLAY_AMPLIFICATION_LIMIT = 10.0
#: A tensor rule with at most this many nodes per dimension is checked against two more, a finer
#: one against two fewer.
COARSE_RULE = 4
#: States of the run re-solved on the refined time grid (a time grid's error is each trajectory's own).
TIME_GRID_STATES = 16


def replay_amplification(problem: Problem, rho, horizon: float) -> float:
    """e^{λ⁺T}: how much the open-loop linearisation at the origin (at Φ's mid-point) can grow a
    state error over the horizon T (1 for a stable linearisation)."""
    d = problem.linear_quadratic_data(np.asarray(rho, float), problem.uncertain_midpoint)
    lam = float(np.max(np.linalg.eigvals(d.A).real))
    return math.exp(min(max(lam, 0.0) * float(horizon), 700.0))


def _integral(vf: OpenLoopValue) -> float:
    return float(np.asarray(vf.weights) @ np.asarray(vf.values))


def _standard_error(vf: OpenLoopValue) -> float:
    """The Monte Carlo standard error of ∫ωV over the run's sampled states (weights ∝ h)."""
    N = len(vf.values)
    z = N * np.asarray(vf.weights) * np.asarray(vf.values)
    return float(np.std(z, ddof=1) / math.sqrt(N)) if N > 1 else math.inf


def open_loop_parts(problem: Problem, rho, vf: OpenLoopValue, tolerance: float) -> Optional[dict]:
    """The parts of a deterministic open-loop result, each re-solved at ``rho`` and compared with
    the run's ∫ωV within ``tolerance`` (relative): ``{"parts": {name: {...}}, "failed": [names],
    "integral": the run's ∫ωV}``. None where the result does not carry its solver's settings
    (a reloaded folder) or the problem is stochastic."""
    solver = getattr(vf, "solver", None)
    if solver is None or problem.is_stochastic:
        return None
    rho = np.asarray(rho, float)
    I = _integral(vf)
    scale = max(abs(I), 1e-300)
    parts, failed = {}, []

    sampled = not solver._uses_rule(problem)
    if sampled:
        quad = dataclasses.replace(solver, seed=int(solver.seed) + 1)
        what = f"an independent sample of {solver._N(problem)} states of ω"
    else:  # two more nodes per dimension on a coarse rule, two fewer on a fine one (cheaper, and its
        # difference bounds the finer rule's error: Gauss rules converge fast on a smooth V)
        q = int(solver.nodes_per_dim)
        q2 = q + 2 if q <= COARSE_RULE else q - 2
        quad = dataclasses.replace(solver, nodes_per_dim=q2)
        what = f"the Gauss rule with {q2} nodes per dimension (the run: {q})"
    parts["quadrature"] = _compare(problem, rho, quad, I, scale, tolerance, what, sampled, vf)
    parts["discretisation"] = _time_grid(problem, rho, solver, vf, tolerance)
    parts["nlp"] = {"passed": True, "what": "IPOPT converged (the run's own status)"}
    for name, part in parts.items():
        if not part["passed"]:
            failed.append(name)
    return {"parts": parts, "failed": failed, "integral": I}


def _time_grid(problem, rho, solver, vf, tolerance) -> dict:
    """Up to :data:`TIME_GRID_STATES` of the run's states, evenly spread through them, re-solved on
    twice the intervals and 1.5× the horizon: Σ w V there against the run's values at the same states."""
    K, T = solver._K(problem), solver._T(problem)
    X = np.asarray(vf.nodes)[:, : problem.n]
    pick = np.unique(np.linspace(0, len(X) - 1, min(len(X), TIME_GRID_STATES)).round().astype(int))
    fine = dataclasses.replace(solver, intervals=2 * K, horizon=1.5 * T, states=tuple(map(tuple, X[pick])),
                               weights=())
    what = f"{len(pick)} of the run's states on {2 * K} intervals of [0, {1.5 * T:g}] (the run: {K} on [0, {T:g}])"
    sol = fine.solve(problem, rho)
    if not sol.success:
        return {"passed": False, "what": what, "message": f"the re-solve failed: {sol.message}"}
    w = np.asarray(vf.weights)[pick]
    mine, theirs = float(w @ np.asarray(vf.values)[pick]), float(w @ sol.value_function.values)
    rel = (theirs - mine) / max(abs(mine), 1e-300)
    return {"what": what, "integral": theirs, "relative_difference": float(rel), "passed": bool(abs(rel) <= tolerance)}


def _compare(problem, rho, solver, I, scale, tolerance, what, sampled, vf) -> dict:
    sol = solver.solve(problem, rho)
    if not sol.success:
        return {"passed": False, "what": what, "message": f"the re-solve failed: {sol.message}"}
    I2 = _integral(sol.value_function)
    rel = (I2 - I) / scale
    out = {"what": what, "integral": I2, "relative_difference": float(rel)}
    bound = tolerance * scale
    if sampled:  # two independent Monte Carlo estimates: their difference's standard error counts
        se = math.hypot(_standard_error(vf), _standard_error(sol.value_function))
        out["standard_error"] = se
        out["passed"] = bool(abs(I2 - I) <= bound + 2 * se and _standard_error(vf) <= bound)
        if _standard_error(vf) > bound:
            out["message"] = (f"the run's ∫ωV has a Monte Carlo standard error of {_standard_error(vf) / scale:.2%}, "
                              f"above the tolerance {tolerance:.1%}: sample more states (n_states)")
    else:
        out["passed"] = bool(abs(I2 - I) <= bound)
    return out
