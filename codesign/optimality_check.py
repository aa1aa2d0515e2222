"""Whether a deterministic feedback is optimal, not only consistent: its realised cost from a few
states of ω against the open-loop optimum from the same states.

The self-check (:mod:`codesign.selfcheck`) compares the cost a feedback realises with the cost
its V̂ predicts. A feedback that is suboptimal but predicts its own cost correctly passes it.
For a deterministic problem the optimum from one state x₀ is known independently: the
open-loop optimal control from x₀ (direct collocation, :class:`~codesign.hjb.trajopt.TrajoptSolver`)
costs V(x₀), and no feedback can realise less. So on k states x_i of the check's sample,

    suboptimality = Σ_i (cost_i − V_open(x_i)) / Σ_i |V_open(x_i)|,

and a feedback more than the check's tolerance above the open-loop optimum is not optimal.
The open-loop solution is itself a discretisation (its time grid and, for a regulator, the
LQR terminal cost at T), so a value slightly below zero only says the feedback is as good
as the grid can tell.
"""

from __future__ import annotations

import time
from typing import Optional

import numpy as np

from .problem import Problem

__all__ = ["optimality_check", "OPTIMALITY_MAX_STATES_DIM"]

#: The check runs for problems of at most this many states: the open-loop NLP grows with n, and
#: on the load-positioning plant (n = 4) the command took 74 s with them against 37 s without (2026-12-25).
OPTIMALITY_MAX_STATES_DIM = 3


def optimality_unavailable(problem: Problem, count: int) -> Optional[str]:
    """None where the open-loop comparison applies to ``problem``, else why not."""
    if count <= 0:
        return "off (optimality = 0)"
    if problem.is_stochastic:
        return "the open-loop optimum is a feedback's lower bound on deterministic problems only"
    if problem.p:
        return "uncertain parameters: the open-loop optimum would share one control across scenarios"
    if problem.n > OPTIMALITY_MAX_STATES_DIM:
        return (f"n = {problem.n} states, above {OPTIMALITY_MAX_STATES_DIM}: the open-loop solves can cost more than the "
                "run")
    return None


def optimality_check(problem: Problem, rho, X0: np.ndarray, cost: np.ndarray, count: int,
                     tolerance: float) -> dict:
    """The open-loop comparison (module docstring) on the first ``count`` of the states ``X0``
    (n_aug columns) whose closed-loop costs are ``cost``: a record with ``passed`` (None where
    it did not run, with ``skipped`` saying why), the ``suboptimality`` and its seconds."""
    from .hjb.trajopt.solver import TrajoptSolver

    why = optimality_unavailable(problem, count)
    if why is not None:
        return {"passed": None, "skipped": why}
    t0 = time.perf_counter()
    k = min(int(count), len(X0))
    states = np.asarray(X0[:k, : problem.n], float)
    solver = TrajoptSolver(states=tuple(map(tuple, states)))
    try:
        sol = solver.solve(problem, rho)
    except Exception as e:  # noqa: BLE001 - an open-loop solve that cannot be made is reported, not raised
        return {"passed": None, "skipped": f"the open-loop solve failed: {e}", "wall_time_s": time.perf_counter() - t0}
    if not sol.success:
        return {"passed": None, "skipped": f"the open-loop solve did not succeed: {sol.message}",
                "wall_time_s": time.perf_counter() - t0}
    v_open = np.asarray(sol.value_function.values, float)[:k]
    c = np.asarray(cost, float)[:k]
    sub = float(np.sum(c - v_open) / max(np.sum(np.abs(v_open)), 1e-300)) if np.all(np.isfinite(c)) else np.inf
    return {"passed": bool(sub <= tolerance), "states": k, "suboptimality": sub, "tolerance": float(tolerance),
            "realised": c.tolist(), "open_loop": v_open.tolist(), "wall_time_s": time.perf_counter() - t0}
