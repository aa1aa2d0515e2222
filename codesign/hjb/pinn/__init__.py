"""The PINN inner solver (paper §III): a network V̂(ρ, x; θ) trained on the HJB residual,
in the nested strategy at one design at a time and in Algorithm 1 together with ρ.

* :mod:`.solver`: :class:`PINNSolver`, the nested inner solve and Algorithm 1;
* :mod:`.options`: its settings, grouped (network, loss, collocation, optimiser, design,
  exploration, stop, inner, runtime);
* :mod:`.trainer`: the state of one run and its θ and ρ steps;
* :mod:`.residual`: the batch and the two formulations of the HJB residual;
* :mod:`.loop`: the epoch loop, interrupts and progress;
* :mod:`.checkpoint`: checkpoints and the fingerprint a resumed run must match;
* :mod:`.acceleration`: fused kernel, ``torch.compile`` or eager, exact or Hutchinson;
* :mod:`.network`, :mod:`.fused` (with ``forward_laplacian.cpp``): the network and its
  exact forward-Laplacian pass; :mod:`.value`: a trained network at one design.
"""

from .options import Collocation, DesignStep, Exploration, InnerSolve, Loss, Network, Optimiser, Runtime, Stopping
from .solver import PINNSolver
from .value import PINNValue

__all__ = ["PINNSolver", "PINNValue", "Network", "Loss", "Collocation", "Optimiser", "DesignStep", "Exploration",
           "Stopping", "InnerSolve", "Runtime"]
