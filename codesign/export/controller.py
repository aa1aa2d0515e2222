"""The co-designed feedback as one CasADi function of the state: x ↦ (u(x), V(x)).

u is the problem's own minimising control (:meth:`SymbolicProblem.control_law`: −½R⁻¹gᵀ∂ₓV,
or the actuator's saturated law for bounded inputs) of the value function's symbolic form
(:meth:`ValueFunction.symbolic`), with ρ fixed at the result's design. Every number in it is
float64, so the function reproduces the library's feedback to round-off.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..errors import UsageError
from ..problem import Problem

__all__ = ["controller_function", "CONTROLLER_NAME"]

#: The name of the exported function (and of its C entry point).
CONTROLLER_NAME = "codesign_controller"


def controller_function(problem: Problem, rho, value_function, name: str = CONTROLLER_NAME) -> ca.Function:
    """``name(x) -> (u, V)``: x the (n_aug,) state (the uncertain parameters φ after the
    physical state), u (m,), V a scalar. Raises UsageError where the value function has no
    symbolic form (the open-loop baseline, a Riccati solution over uncertain parameters)."""
    rho = np.asarray(rho, float)
    s = problem.symbolic
    x = ca.SX.sym("x", problem.n_aug)
    try:
        V = value_function.symbolic(x)
    except NotImplementedError as e:
        raise UsageError(f"this result's controller cannot be exported: {e}") from None
    at_design = lambda expr: ca.substitute(expr, ca.vertcat(s.xa, s.rho), ca.vertcat(x, ca.DM(rho)))  # noqa: E731
    g = at_design(s.g)
    u = s.control_law(ca.mtimes(g.T, ca.gradient(V, x)))
    u = at_design(u)
    if ca.depends_on(ca.vertcat(u, V), s.rho) or ca.depends_on(ca.vertcat(u, V), s.xa):
        raise RuntimeError("the exported controller still depends on the problem's own symbols")
    return ca.Function(name, [x], [u, V], ["x"], ["u", "V"])
