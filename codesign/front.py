"""The front door: co-design a problem, or evaluate a design, in one call from Python.

:func:`solve` and :func:`evaluate` take a problem as an object, a name in ``problems/`` or a
path to a problem file, and a solver as an object or a name; they run the one run path the
command line runs (``codesign solve`` and ``codesign evaluate``), self-check included, and with
``out`` write the same result folder, which :func:`~codesign.runs.load_run`, ``codesign
simulate`` and ``codesign export`` read.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Union

from .errors import UsageError
from .hjb.base import HJBSolver
from .loading import load_problem_and_defaults
from .outer import CoDesignResult, Polish
from .problem import Problem
from .registry import SOLVERS, build_solver, solver_options
from .runs import STRATEGIES, evaluate as evaluate_at, prepare_folder, run, save_run
from .selfcheck import SelfCheck

__all__ = ["solve", "evaluate"]

ProblemLike = Union[Problem, str, Path]
SolverLike = Union[HJBSolver, str]


def solve(problem: ProblemLike, solver: SolverLike = "galerkin", strategy: str = "nested", *,
          params: Optional[dict] = None, options: Optional[dict] = None, seed: Optional[int] = None,
          check: Optional[SelfCheck] = SelfCheck(), polish: Optional[Polish] = Polish(),
          ipopt_options: Optional[dict] = None, out=None, resume: bool = False,
          verbose: bool = False) -> CoDesignResult:
    """Co-design ``problem``: the optimal design ρ* and its optimal feedback.

    Parameters
    ----------
    problem
        A :class:`~codesign.Problem`, or the name of a file in ``problems/`` (``"planar"``), or a
        path to a problem file. A name or path is built with ``params`` and brings its
        ``SOLVER_DEFAULTS``.
    solver
        ``"lqr"``, ``"galerkin"``, ``"pinn"`` or ``"trajopt"`` (built with ``options`` over the
        problem's defaults), or a solver object (``GalerkinSolver(degree=10)``).
    strategy
        ``"nested"`` (IPOPT on ρ, an inner HJB solve per design) or ``"simultaneous"`` (one NLP,
        or the paper's Algorithm 1 for the PINN).
    params, options, seed
        The problem's parameters, the solver's settings (typed values: ``{"degree": 10}``) and
        the random seed of a solver that draws samples.
    check
        The self-check of the final design (:class:`~codesign.selfcheck.SelfCheck`), or None to
        skip it; without it a result is never ``success``.
    polish
        The polish of a trained network's design (:class:`~codesign.outer.Polish`), or None.
    ipopt_options
        IPOPT's own options for the outer NLP (``{"tol": 1e-10}``).
    out, resume
        A result folder to write (``result.json``, ``solution.json``, figures); a checkpointed
        solver (the PINN) continues from the folder's checkpoint with ``resume=True``.

    Returns
    -------
    CoDesignResult
        ``rho``, ``fun`` (J), ``status``, ``success`` (true only where the result was checked),
        ``message``, ``history`` and the ``solution`` with its value function.

    Raises
    ------
    UsageError
        For an unknown problem, solver, strategy, parameter or option, or a value out of range.
    SolverNotApplicableError
        Where the solver cannot solve this problem (the message says which one can).

    Examples
    --------
    >>> import codesign
    >>> res = codesign.solve("planar", "galerkin")                       # doctest: +SKIP
    >>> round(float(res.rho[0]), 3), res.success                         # doctest: +SKIP
    (2.125, True)
    """
    if strategy not in STRATEGIES:
        raise UsageError(f"strategy must be one of {', '.join(STRATEGIES)}, got {strategy!r}")
    pb, typed_params, spec, name, hjb = _resolve(problem, params, solver, options, seed)
    hjb.check_applicable(pb)
    folder = prepare_folder(out, resume=resume) if out is not None else None
    result = run(pb, hjb, strategy, folder, resume=resume, ipopt_options=ipopt_options, verbose=verbose,
                 check=check, polish=polish)
    if folder is not None:
        save_run(folder, result, pb, typed_params, solver_options(hjb), seed, spec, name)
    return result


def evaluate(problem: ProblemLike, rho, solver: SolverLike = "galerkin", *, params: Optional[dict] = None,
             options: Optional[dict] = None, seed: Optional[int] = None, out=None) -> CoDesignResult:
    """J(ρ) at the fixed design ``rho``: one HJB solve, no optimisation.

    The arguments are :func:`solve`'s; ``rho`` holds one value per design parameter, within the
    problem's bounds. The result's ``success`` says that the solve converged.

    Examples
    --------
    >>> import codesign
    >>> res = codesign.evaluate("planar", [2.0], "galerkin", options={"degree": 8})  # doctest: +SKIP
    >>> round(res.fun, 3)                                                             # doctest: +SKIP
    4.647
    """
    pb, typed_params, spec, name, hjb = _resolve(problem, params, solver, options, seed)
    hjb.check_applicable(pb)
    rho = pb.check_rho(rho)
    bad = pb.bounds_violations(rho)
    if bad:
        raise UsageError(f"problem {pb.name!r}: the design is outside its bounds ({'; '.join(bad)})")
    folder = prepare_folder(out) if out is not None else None
    result = evaluate_at(pb, hjb, rho)
    if folder is not None:
        save_run(folder, result, pb, typed_params, solver_options(hjb), seed, spec, name)
    return result


def _resolve(problem, params, solver, options, seed):
    """(problem, its typed parameters, its spec, the solver's name, the solver)."""
    if isinstance(problem, Problem):
        if params:
            raise UsageError("params apply to a problem given by name or file; a Problem object is already built")
        pb, typed_params, defaults, spec = problem, {}, {}, problem.name
    elif isinstance(problem, (str, Path)):
        spec = str(problem)
        pb, typed_params, defaults = load_problem_and_defaults(spec, params)
    else:
        raise UsageError(f"problem must be a Problem, a problem name or a path to a problem file, "
                         f"got {type(problem).__name__}")
    if isinstance(solver, HJBSolver):
        if options:
            raise UsageError("options apply to a solver given by name; set them on the solver object instead")
        name = next((k for k, cls in SOLVERS.items() if type(solver) is cls), solver.name)
        return pb, typed_params, spec, name, solver
    if not isinstance(solver, str):
        raise UsageError(f"solver must be a solver object or one of {', '.join(sorted(SOLVERS))}, "
                         f"got {type(solver).__name__}")
    hjb = build_solver(solver, dict(options or {}), seed=seed, defaults=defaults.get(solver))
    return pb, typed_params, spec, solver, hjb
