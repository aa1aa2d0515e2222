"""Inner HJB solvers behind one interface (:class:`~codesign.hjb.base.HJBSolver`).

* :mod:`.base`: the interface, the capability classes, the solution type and the residual;
* :mod:`.riccati`: the closed-form LQR/Riccati solver (and the discounted CARE);
* :mod:`.galerkin`: successive Galerkin approximation on a polynomial basis;
* :mod:`.pinn`: the physics-informed network (nested and Algorithm 1);
* :mod:`.trajopt`: the open-loop baseline (direct collocation or shooting).
"""

from .base import (AlgebraicSolver, HJBSolution, HJBSolver, JointTrainingOutcome, JointTrainingSolver,
                   JournalledSolver, ValueFunction, hjb_residual)
from .galerkin import GalerkinSolver, GalerkinValue
from .pinn import PINNSolver, PINNValue
from .lqr import QuadraticValue, RiccatiSolver
from .trajopt import OpenLoopValue, TrajoptSolver

__all__ = ["HJBSolution", "HJBSolver", "AlgebraicSolver", "JointTrainingSolver", "JointTrainingOutcome",
           "JournalledSolver", "ValueFunction", "hjb_residual", "QuadraticValue", "RiccatiSolver", "GalerkinSolver",
           "GalerkinValue", "PINNSolver", "PINNValue", "TrajoptSolver", "OpenLoopValue"]
