"""The front door: co-design a problem, evaluate a design, or simulate a result, in one call.

:func:`solve` and :func:`evaluate` take a problem as an object, a name in ``problems/`` or a
path to a problem file, and a solver as an object or a name; they run the one run path, self-check
included, and with ``out`` write the result folder that :func:`~codesign.runs.load_run`,
:func:`simulate` and ``codesign export`` read. The command line (``codesign solve``, ``codesign
evaluate``, ``codesign simulate``) is a thin layer over these three functions.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Optional, Union

import numpy as np

from .diagnostics import check_reference_name
from .errors import UsageError
from .hjb.base import HJBSolver, ValueFunction
from .loading import LoadedProblem, load_problem_file
from .outer import CoDesignResult, Polish
from .problem import Problem
from .registry import SOLVERS, build_solver, solver_options
from .runs import STRATEGIES, check_resumable, evaluate as evaluate_at, load_run, prepare_folder, run, save_run
from .selfcheck import SelfCheck
from .simulation import simulate as simulate_law
from .simulation_result import SimulationResult

__all__ = ["solve", "evaluate", "simulate"]

ProblemLike = Union[Problem, str, Path, LoadedProblem]
SolverLike = Union[HJBSolver, str]


def solve(problem: ProblemLike, solver: SolverLike = "galerkin", strategy: str = "nested", *,
          params: Optional[dict] = None, options: Optional[dict] = None, seed: Optional[int] = None,
          check: Optional[SelfCheck] = SelfCheck(), polish: Optional[Polish] = Polish(),
          ipopt_options: Optional[dict] = None, out=None, resume: bool = False,
          reference: str = "", verbose: bool = False) -> CoDesignResult:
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
        run (the PINN's Algorithm 1, a nested run's inner-solve journal) continues from the
        folder's checkpoint with ``resume=True``, which refuses a folder of another run.
    reference
        The name of a second solver (``"galerkin"``): the result records the relative L²
        differences of V and of the feedback from that solver's solution at the final design.
        A problem with a closed form (``exact_value``) is compared with it in any case.
    verbose
        Print the outer loop's progress.

    Returns
    -------
    CoDesignResult
        ``rho``, ``fun`` (J), ``status``, ``success`` (true only where the self-check confirmed
        J), ``message``, ``history`` and the ``solution`` with its value function. A failed,
        interrupted or unverified run is returned, never raised: read ``status``.

    Raises
    ------
    UsageError
        For an unknown problem, solver, strategy, parameter or option, a value out of range, or
        a resume with nothing to continue.
    SolverNotApplicableError
        Where the solver cannot solve this problem (the message says which one can).

    Examples
    --------
    >>> import codesign
    >>> res = codesign.solve("planar", "galerkin")
    >>> round(float(res.rho[0]), 3), res.success
    (2.125, True)
    """
    if strategy not in STRATEGIES:
        raise UsageError(f"strategy must be one of {', '.join(STRATEGIES)}, got {strategy!r}")
    check_reference_name(reference)
    pb, typed_params, spec, name, hjb = _resolve(problem, params, solver, options, seed)
    hjb.check_applicable(pb)
    if resume and out is None:
        raise UsageError("resume continues the run in a result folder: give its folder as out")
    if resume:
        check_resumable(out, hjb, strategy, {"problem": pb.name, "params": typed_params, "solver": name,
                                             "strategy": strategy, "seed": seed})
    folder = prepare_folder(out, resume=resume) if out is not None else None
    result = run(pb, hjb, strategy, folder, resume=resume, ipopt_options=ipopt_options, verbose=verbose,
                 reference=reference, check=check, polish=polish)
    if folder is not None:
        save_run(folder, result, pb, typed_params, solver_options(hjb), seed, spec, name)
    return result


def evaluate(problem: ProblemLike, rho, solver: SolverLike = "galerkin", *, params: Optional[dict] = None,
             options: Optional[dict] = None, seed: Optional[int] = None, out=None, reference: str = "",
             allow_outside_bounds: bool = False) -> Union[CoDesignResult, list[CoDesignResult]]:
    """J(ρ) at a fixed design ``rho``: one HJB solve, no optimisation.

    Parameters
    ----------
    problem, solver, params, options, seed, out, reference
        As in :func:`solve`.
    rho
        One value per design parameter; or several designs, one per row (a 2-D array), each
        solved in turn.
    allow_outside_bounds
        Evaluate a design outside the problem's bounds (the result records that it is).

    Returns
    -------
    CoDesignResult or list of CoDesignResult
        ``fun`` is J(ρ); ``success`` says that the solve converged. For several designs, a list
        with one result per design; ``out`` then records all of them, with the best successful
        one (the first, where none succeeded) as the folder's result.

    Raises
    ------
    UsageError
        As in :func:`solve`, and for a design of the wrong length, not finite, or outside the
        bounds unless ``allow_outside_bounds``.

    Examples
    --------
    >>> import codesign
    >>> res = codesign.evaluate("planar", [2.0], "galerkin", options={"degree": 8})
    >>> round(res.fun, 3)
    4.649
    """
    check_reference_name(reference)
    pb, typed_params, spec, name, hjb = _resolve(problem, params, solver, options, seed)
    hjb.check_applicable(pb)
    designs = _designs(pb, rho)
    notes = [_bounds_note(pb, r, allow_outside_bounds) for r in designs]
    folder = prepare_folder(out) if out is not None else None
    results = [evaluate_at(pb, hjb, r, reference=reference) for r in designs]
    results = [dataclasses.replace(r, outside_bounds=note) if note else r for r, note in zip(results, notes)]
    ok = [r for r in results if r.success]
    result = min(ok, key=lambda r: r.fun) if ok else results[0]
    if folder is not None:
        save_run(folder, result, pb, typed_params, solver_options(hjb), seed, spec, name,
                 evaluations=results if len(results) > 1 else None)
    return results if _is_design_list(rho) else result


def simulate(problem, result=None, *, rho=None, J_predicted: Optional[float] = None, samples: int = 2000,
             seed: int = 0, dt: float = 1e-3, horizon: Optional[float] = None,
             max_seconds: Optional[float] = None) -> SimulationResult:
    """Run a solution's feedback in closed loop and measure the cost J it realises.

    Parameters
    ----------
    problem
        A :class:`~codesign.Problem`, a problem name or file (with ``result``); or, alone, a result
        folder written by :func:`solve` or ``codesign solve``.
    result
        A :class:`~codesign.CoDesignResult` (its design and value function are run), or a
        :class:`~codesign.ValueFunction` (then give ``rho``).
    rho
        The design, where ``result`` is a value function; else the result's own.
    J_predicted
        The J to compare with; default the result's (none for a value function).
    samples, seed, dt, horizon, max_seconds
        Monte Carlo paths (stochastic problems, and deterministic ones in more than four
        dimensions), their seed, the Euler–Maruyama step, the final time (default: long enough
        for the discount or the exit) and a wall-clock budget.

    Returns
    -------
    SimulationResult
        ``J_sim`` with its 95% interval ``J_sim_ci95`` beside the predicted ``J_predicted``,
        ``relative_difference``, the fractions of paths that reached the origin, exited or
        diverged, and, for a bounded actuator, the fraction of time each input saturates.

    Raises
    ------
    UsageError
        For a folder without a solution, a result without a value function, or bad settings.

    Examples
    --------
    >>> import codesign
    >>> res = codesign.solve("planar", "galerkin")
    >>> sim = codesign.simulate("planar", res)
    >>> round(sim.J_sim, 4), round(res.fun, 4)         # degree 8's V̂ is 0.12% low
    (4.6442, 4.6388)
    """
    if result is None:
        if not isinstance(problem, (str, Path)) or not (Path(problem) / "result.json").is_file():
            raise UsageError("simulate: give a result folder, or a problem and its result (or value function and rho)")
        pb, record, vf = load_run(problem)
        rho, J = np.asarray(record["rho"], float), record.get("J")
    else:
        pb = _resolve_problem(problem, None)[0]
        if isinstance(result, CoDesignResult):
            if result.solution is None or result.solution.value_function is None:
                raise UsageError(f"simulate: the result (status {result.status!r}) has no value function to run")
            vf, J = result.solution.value_function, result.fun
            rho = result.rho if rho is None else rho
        elif isinstance(result, ValueFunction):
            if rho is None:
                raise UsageError("simulate: a value function needs its design: give rho")
            vf, J = result, None
        else:
            raise UsageError(f"simulate: result must be a CoDesignResult or a ValueFunction, got {type(result).__name__}")
    return simulate_law(pb, pb.check_rho(rho), vf, J_predicted=J if J_predicted is None else J_predicted, samples=samples, seed=seed, dt=dt,
                        horizon=horizon, max_seconds=max_seconds)


def _is_design_list(rho) -> bool:
    """Whether ``rho`` holds several designs (a 2-D array, one per row)."""
    try:
        return np.asarray(rho, float).ndim == 2
    except (TypeError, ValueError):
        return False


def _designs(problem: Problem, rho) -> list[np.ndarray]:
    return [problem.check_rho(r) for r in (rho if _is_design_list(rho) else [rho])]


def _bounds_note(problem: Problem, rho, allowed: bool) -> str:
    """'' for a design within the bounds; else the reason, or a UsageError unless ``allowed``."""
    bad = problem.bounds_violations(rho)
    if not bad:
        return ""
    if not allowed:
        raise UsageError(f"problem {problem.name!r}: the design {', '.join(f'{v:g}' for v in rho)} is outside its "
                         f"bounds ({'; '.join(bad)}); give a design within them, or allow designs outside the bounds")
    return f"the design is outside the problem's bounds ({'; '.join(bad)})"


def _resolve_problem(problem, params):
    """(problem, its typed parameters, its solver defaults, its spec)."""
    if isinstance(problem, Problem):
        if params:
            raise UsageError("params apply to a problem given by name or file; a Problem object is already built")
        return problem, {}, {}, problem.name
    if isinstance(problem, LoadedProblem):
        if params:
            raise UsageError("params apply to a problem given by name or file; a loaded problem is already built")
        return problem.problem, problem.params, problem.solver_defaults, problem.spec
    if isinstance(problem, (str, Path)):
        loaded = load_problem_file(str(problem), params)
        return loaded.problem, loaded.params, loaded.solver_defaults, loaded.spec
    raise UsageError(f"problem must be a Problem, a problem name or a path to a problem file, "
                     f"got {type(problem).__name__}")


def _resolve(problem, params, solver, options, seed):
    """(problem, its typed parameters, its spec, the solver's name, the solver)."""
    pb, typed_params, defaults, spec = _resolve_problem(problem, params)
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
