"""The check of an exported controller: its u and V against the library's at states of ω, and
its realised cost in the library's own closed loop against the in-library feedback's."""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..hjb.base import ValueFunction
from ..problem import Problem
from ..simulation import simulate

__all__ = ["ExportedController", "agreement", "closed_loop_agreement", "AGREEMENT_STATES", "CHECK_SEED",
           "CLOSED_LOOP_STATES", "CHECK_RTOL"]

#: States of ω at which the exported u and V are compared with the library's.
AGREEMENT_STATES = 1000
#: Seed of those states and of the closed loop's initial states and noise.
CHECK_SEED = 2027
#: Initial states of ω of the closed-loop comparison on deterministic problems.
CLOSED_LOOP_STATES = 32
#: The Euler–Maruyama step of the closed-loop comparison on stochastic problems.
CHECK_DT = 4e-3
#: The ODE integrator's relative tolerance of the deterministic closed-loop comparison, for a
#: float64 artefact and for a float32 one (ONNX): an adaptive step cannot meet 1e-10 on a
#: right-hand side that carries float32 round-off, and shrinks without end.
CHECK_RTOL = {"float64": 1e-10, "float32": 1e-6}


class ExportedController(ValueFunction):
    """A value function whose values and feedback come from an exported artefact:
    ``evaluate(X) -> (U (N, m), V (N,))``. Its :meth:`control` replaces the library's
    feedback in closed loop (:func:`codesign.simulation.feedback_closed_loop`)."""

    def __init__(self, evaluate: Callable, n_aug: int):
        self._evaluate = evaluate
        self.n_aug = n_aug

    def control(self, X):
        return self._evaluate(np.atleast_2d(np.asarray(X, float)))[0]

    def value(self, X):
        return self._evaluate(np.atleast_2d(np.asarray(X, float)))[1]

    def gradient(self, X):  # the feedback is the artefact's own; nothing here needs ∂ₓV
        raise NotImplementedError("an exported controller gives u and V, not ∂ₓV")

    def hessian(self, X):
        raise NotImplementedError("an exported controller gives u and V, not ∂²ₓV")

    def to_dict(self):
        return {"kind": "exported"}


def agreement(problem: Problem, rho, value_function, exported: ExportedController) -> dict:
    """The largest relative differences of u and V at AGREEMENT_STATES states of ω."""
    rho = np.asarray(rho, float)
    X = problem.sample(np.random.default_rng(CHECK_SEED), AGREEMENT_STATES)
    U_lib = problem.feedback(X, rho, value_function.gradient(X))
    V_lib = value_function.value(X)
    U, V = exported._evaluate(X)
    return {"states": AGREEMENT_STATES, "u_max_relative": _relative(U, U_lib), "V_max_relative": _relative(V, V_lib)}


def closed_loop_agreement(problem: Problem, rho, value_function, exported: ExportedController,
                          samples: int = 128, dt: float = CHECK_DT, states: int = CLOSED_LOOP_STATES,
                          rtol: float = CHECK_RTOL["float64"]) -> dict:
    """J realised by the exported controller and by the library's feedback from the same
    initial states (and noise), and their difference against the standard error. The two
    run in the same scheme (for a stochastic problem Euler–Maruyama at ``dt``, coarser than
    simulate's default: the comparison is of the controllers, not of J's time step; for a
    deterministic one the ODE integrator at ``rtol``)."""
    kw = dict(samples=samples, seed=CHECK_SEED, step_check=False, dt=dt, rtol=rtol)
    if not problem.is_stochastic:  # a few states of ω: the comparison is of the two controllers
        X0 = problem.sample(np.random.default_rng(CHECK_SEED), states)
        kw["initial_states"] = (X0, np.full(len(X0), 1.0 / len(X0)))
    lib = simulate(problem, rho, value_function, **kw)
    out = simulate(problem, rho, exported, **kw)
    diff = out.J_sim - lib.J_sim
    return {"J_library": lib.J_sim, "J_exported": out.J_sim, "relative_difference": diff / abs(lib.J_sim),
            "standard_error": (lib.J_sim_ci95[1] - lib.J_sim_ci95[0]) / 3.92, "method": lib.method}


def _relative(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = max(float(np.max(np.abs(b))), np.finfo(float).tiny)
    return float(np.max(np.abs(a - b)) / scale)
