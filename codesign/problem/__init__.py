"""The problem model: one definition of a co-design problem for every backend.

* :mod:`.model`: :class:`Problem`, the user's per-point functions with validation,
  structure (dimensions, domain, ω) and named float64 evaluations (``problem.f(X, ρ)``);
* :mod:`.casadi_form`: its CasADi expressions and compiled evaluators (``problem.symbolic``);
* :mod:`.torch_form`: its batched torch evaluators (``problem.torch()``);
* :mod:`.lq`: the linear-quadratic data at x = 0; :mod:`.factories`: :func:`linear_quadratic`;
* :mod:`.validation`: the checks run when a problem is built.
"""

from .casadi_form import SymbolicProblem
from .factories import linear_quadratic
from .lq import LinearQuadraticData
from .model import Problem, UncertainParameter
from .torch_form import TorchProblem

__all__ = ["Problem", "UncertainParameter", "LinearQuadraticData", "linear_quadratic", "SymbolicProblem",
           "TorchProblem"]
