"""codesign: control co-design through solutions of the HJB equation.

The plant's design parameters ρ and its optimal feedback are chosen together:
an outer CasADi/IPOPT loop on ρ, and a pluggable inner HJB solver (closed-form
Riccati, polynomial Galerkin, PINN, and the open-loop trajopt baseline). See the paper
(Nishimura, Hoshino & Furutani, *Combined plant and control co-design via solutions of the HJB
equation based on physics-informed learning*) and ``README.md``.

The layers, bottom up (each imports only from those below; ``tests/test_layers.py``):

* ``vocabulary``, ``errors``, ``io``, ``interrupts``, ``signals``, ``backend``: the shared
  words (:class:`~codesign.vocabulary.InnerStatus`, :class:`~codesign.vocabulary.RunStatus`, history records), error types, atomic
  writes, signal handling, the per-point array namespaces;
* ``domains``: :class:`Box` and :class:`Ball` (sampling, quadrature, geometry);
* ``problem``: :class:`Problem`, one definition for CasADi, NumPy and torch;
* ``hjb``: the inner solvers behind :class:`~codesign.hjb.base.HJBSolver`, one package each
  (``lqr``, ``galerkin``, ``trajopt``, ``pinn``);
* ``outer``: the Callback and the nested and simultaneous strategies;
* ``registry``: solver names and option parsing;
* ``simulation`` (with ``integrators``), ``diagnostics``: checks of a solution;
* ``plots``, ``runs``: figures and the one run path (result folders, resume);
* ``front`` (:func:`solve`, :func:`evaluate`, :func:`simulate`), ``compare``, ``sweep``, ``export``,
  ``cli``: the front ends.
"""

import importlib

#: The public names and the module each comes from: imported on first use (PEP 562), so that
#: ``import codesign`` (and the command line's first instant, where a Ctrl-C must already be
#: handled) does not load NumPy, CasADi and torch.
_PUBLIC = {
    "solve": "front", "evaluate": "front", "simulate": "front", "SimulationResult": "simulation_result",
    "Ball": "domains", "Box": "domains",
    "Problem": "problem", "UncertainParameter": "problem", "LinearQuadraticData": "problem",
    "linear_quadratic": "problem",
    "load_problem": "loading", "load_problem_file": "loading", "LoadedProblem": "loading", "load_run": "runs",
    "RiccatiSolver": "hjb", "GalerkinSolver": "hjb", "PINNSolver": "hjb", "TrajoptSolver": "hjb",
    "HJBSolution": "hjb", "ValueFunction": "hjb",
    "CoDesignResult": "outer", "Polish": "outer", "SelfCheck": "selfcheck",
    "CodesignError": "errors", "ProblemDefinitionError": "errors",
    "SolverNotApplicableError": "errors", "UsageError": "errors", "SettingError": "errors",
}
__all__ = list(_PUBLIC)
__version__ = "0.6.0"  # the one place the version is written (pyproject reads it; CHANGELOG.md)


def __getattr__(name):
    module = _PUBLIC.get(name)
    if module is None:
        raise AttributeError(f"module 'codesign' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
