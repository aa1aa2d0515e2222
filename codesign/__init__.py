"""codesign: control co-design through solutions of the HJB equation.

The plant's design parameters ρ and its optimal feedback are chosen together:
an outer CasADi/IPOPT loop on ρ, and a pluggable inner HJB solver (closed-form
Riccati, polynomial Galerkin, PINN, and the open-loop trajopt baseline). See the paper
(Nishimura, Hoshino & Furutani, *Combined plant and control co-design via solutions of the HJB
equation based on physics-informed learning*) and ``README.md``.

The layers, bottom up (each imports only from those below; ``tests/test_layers.py``):

* ``vocabulary``, ``errors``, ``io``, ``interrupts``, ``progress``, ``backend``: the shared
  words (:class:`~codesign.vocabulary.Status`, history records), error types, atomic
  writes, signal handling, the per-point array namespaces;
* ``domains``: :class:`Box` and :class:`Ball` (sampling, quadrature, geometry);
* ``problem``: :class:`Problem`, one definition for CasADi, NumPy and torch;
* ``hjb``: the inner solvers behind :class:`~codesign.hjb.base.HJBSolver`;
* ``outer``: the Callback and the nested and simultaneous strategies;
* ``registry``: solver names and option parsing;
* ``simulate`` (with ``integrators``), ``diagnostics``: checks of a solution;
* ``plots``, ``runs``: figures and the one run path (result folders, resume);
* ``compare``, ``sweep``, ``cli``: the front ends.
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
