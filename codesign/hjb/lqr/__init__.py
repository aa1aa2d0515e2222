"""The closed-form linear-quadratic solver: the (discounted) Riccati equation, its quadratic
value function, and the Riccati solution's sensitivity to the design (:class:`RiccatiSolver`,
:class:`QuadraticValue`)."""

from .quadratic_value import QuadraticValue
from .riccati import RiccatiSolver

__all__ = ["RiccatiSolver", "QuadraticValue"]
