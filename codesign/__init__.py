"""codesign: control co-design through solutions of the HJB equation.

The plant's design parameters ρ and its optimal feedback are chosen together:
an outer CasADi/IPOPT loop on ρ, and a pluggable inner HJB solver (closed-form
Riccati, polynomial Galerkin, PINN). See the paper in ``shared/paper`` (Nishimura,
Hoshino & Furutani) and ``README.md``.
"""

from .domains import Ball, Box
from .errors import (CodesignError, ProblemDefinitionError, SolverFailedError,
                     SolverNotApplicableError, UsageError)
from .problem import LinearQuadraticData, Problem, UncertainParameter, linear_quadratic

__all__ = [
    "Ball", "Box", "Problem", "UncertainParameter", "LinearQuadraticData", "linear_quadratic",
    "CodesignError", "ProblemDefinitionError", "SolverFailedError", "SolverNotApplicableError", "UsageError",
]
__version__ = "0.1.0"
