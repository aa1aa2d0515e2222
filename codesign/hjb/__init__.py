"""Inner HJB solvers behind one interface (:class:`~codesign.hjb.base.HJBSolver`)."""

from .base import HJBSolution, HJBSolver, ValueFunction, hjb_residual
from .galerkin import GalerkinSolver, GalerkinValue
from .pinn import PINNSolver, PINNValue
from .riccati import QuadraticValue, RiccatiSolver
from .trajopt import OpenLoopValue, TrajoptSolver

__all__ = ["HJBSolution", "HJBSolver", "ValueFunction", "hjb_residual", "QuadraticValue", "RiccatiSolver", "GalerkinSolver", "GalerkinValue", "PINNSolver", "PINNValue", "TrajoptSolver", "OpenLoopValue"]
