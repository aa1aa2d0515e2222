"""Finding problem files and building problems from ``--param NAME=VALUE`` strings."""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import pkgutil
import sys
from dataclasses import dataclass
from pathlib import Path

from .errors import CodesignError, ProblemDefinitionError, UsageError
from .heartbeat import stage
from .parsing import parse_assignments, parse_value
from .problem import Problem

__all__ = ["LoadedProblem", "load_problem_file", "load_problem", "load_problem_and_defaults", "problem_factory", "available_problems", "parse_value", "parse_assignments",
           "solver_defaults"]


def available_problems() -> list[str]:
    """Names of the problem modules shipped in ``problems/``."""
    try:
        import problems
    except ImportError:
        return []
    return sorted(m.name for m in pkgutil.iter_modules(problems.__path__) if not m.name.startswith("_"))


def problem_factory(spec: str):
    """The ``problem(**params)`` function of a problem file path or a name in ``problems/``.

    Returns (factory, name).
    """
    return _factory(_module(spec), spec)


def _factory(module, spec: str):
    name = Path(spec).stem if (spec.endswith(".py") or Path(spec).is_file()) else spec
    factory = getattr(module, "problem", None)
    if not callable(factory):
        raise ProblemDefinitionError(
            f"problem file {spec!r} must define a function problem(**params) that returns a codesign.Problem"
        )
    return factory, name


def _module(spec: str):
    """The imported module of a problem file path or of a name in ``problems/``."""
    path = Path(spec)
    if spec.endswith(".py") or path.is_file():
        if not path.is_file():
            raise UsageError(f"problem file {spec!r} does not exist")
        name = path.stem
        mod_name = f"_codesign_problem_{name}"
        try:
            module_spec = importlib.util.spec_from_file_location(mod_name, path)
            module = importlib.util.module_from_spec(module_spec)
            sys.modules[mod_name] = module
            module_spec.loader.exec_module(module)
        except CodesignError:
            raise
        except SystemExit as e:
            raise ProblemDefinitionError(
                f"problem file {spec!r} called sys.exit({e.code!r}) while it was imported; a problem file "
                "defines problem(**params) and must not exit (move script code under if __name__ == '__main__':)"
            ) from None
        except Exception as e:
            raise ProblemDefinitionError(f"problem file {spec!r} failed to import: {type(e).__name__}: {e}") from None
    else:
        name = spec
        if not spec.isidentifier():
            raise UsageError(f"unknown problem {spec!r}: give a path to a .py file or one of {available_problems()}")
        try:
            module = importlib.import_module(f"problems.{spec}")
        except ModuleNotFoundError as e:
            if e.name in (f"problems.{spec}", "problems"):
                raise UsageError(
                    f"unknown problem {spec!r}: give a path to a .py file or one of {available_problems()}"
                ) from None
            raise ProblemDefinitionError(f"problem {spec!r} failed to import: {e}") from None
    return module


def solver_defaults(spec: str) -> dict[str, dict]:
    """The solver settings a problem file recommends: its module-level ``SOLVER_DEFAULTS``,
    ``{solver name: {option: typed value}}`` (empty when it declares none). The command line,
    ``compare`` and ``sweep`` start from them; ``--option`` overrides them."""
    return _defaults(_module(spec), spec)


def _defaults(module, spec: str) -> dict[str, dict]:
    defaults = getattr(module, "SOLVER_DEFAULTS", {})
    if not isinstance(defaults, dict) or not all(isinstance(v, dict) for v in defaults.values()):
        raise ProblemDefinitionError(f"problem file {spec!r}: SOLVER_DEFAULTS must be a dict of dicts, "
                                     "{solver name: {option: value}}")
    return {str(k): dict(v) for k, v in defaults.items()}


def load_problem(spec: str, params: dict | None = None) -> tuple[Problem, dict]:
    """Build a problem from its file or name and its parameters (strings as the command line
    gives them, parsed against the factory's signature, or typed values).

    Returns the problem and the typed parameters used (defaults filled in).

    Examples
    --------
    >>> import codesign
    >>> problem, params = codesign.load_problem("stochastic_lqr", {"d": 3})
    >>> problem.n, params["d"]
    (3, 3)
    """
    pb, typed, _ = load_problem_and_defaults(spec, params)
    return pb, typed


@dataclass(frozen=True)
class LoadedProblem:
    """A problem built from its file, with what a result folder records of it.

    Attributes
    ----------
    problem
        The built :class:`~codesign.Problem`.
    params
        Every parameter of the file's ``problem()`` factory, typed (the given ones and the defaults).
    solver_defaults
        The file's ``SOLVER_DEFAULTS``: typed options per solver name.
    spec
        The name or path it was loaded from.

    Examples
    --------
    >>> import codesign
    >>> loaded = codesign.load_problem_file("planar", {"a": "2"})
    >>> loaded.problem.name, loaded.params["a"], loaded.spec
    ('planar', 2.0, 'planar')
    """

    problem: Problem
    params: dict
    solver_defaults: dict
    spec: str


def load_problem_file(spec: str, params: dict | None = None) -> LoadedProblem:
    """The problem named ``spec`` (a file in ``problems/`` or a path) built with ``params``
    (strings, parsed by the factory's annotations, or typed values).

    Examples
    --------
    >>> import codesign
    >>> loaded = codesign.load_problem_file("load_positioning")
    >>> loaded.problem.l, loaded.solver_defaults["galerkin"]
    (5, {'degree': 4})
    """
    problem, typed, defaults = load_problem_and_defaults(str(spec), params)
    return LoadedProblem(problem, typed, defaults, str(spec))


def load_problem_and_defaults(spec: str, params: dict[str, str] | None = None) -> tuple[Problem, dict, dict]:
    """:func:`load_problem` and :func:`solver_defaults` from one import of the problem file."""
    module = _module(spec)
    factory, name = _factory(module, spec)
    sig = inspect.signature(factory)
    accepted = {k: p for k, p in sig.parameters.items()
                if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
    params = dict(params or {})
    unknown = sorted(set(params) - set(accepted))
    if unknown:
        valid = ", ".join(f"{k} ({_type_name(p)}, default {p.default!r})" for k, p in accepted.items()) or "none"
        raise UsageError(f"problem {name!r} has no parameter {', '.join(unknown)}; valid parameters: {valid}")
    typed = {}
    for k, p in accepted.items():
        if k in params and params[k] == "None" and p.default is None:  # a recorded default of None
            typed[k] = None
        elif k in params and not isinstance(params[k], str):  # a typed value, from Python
            typed[k] = params[k]
        elif k in params:
            kind = p.annotation if p.annotation is not inspect.Parameter.empty else type(p.default)
            kind = _resolve(kind)
            typed[k] = parse_value(params[k], kind, f"parameter {k}")
        elif p.default is not inspect.Parameter.empty:
            typed[k] = p.default
    stage(f"building problem {name!r} and checking its functions on the domain")
    try:
        pb = factory(**{k: v for k, v in typed.items() if k in params})
    except CodesignError:
        raise
    except Exception as e:
        raise ProblemDefinitionError(
            f"building problem {name!r} with {params} failed: {type(e).__name__}: {e}"
        ) from None
    if not isinstance(pb, Problem):
        raise ProblemDefinitionError(f"problem() in {spec!r} must return a codesign.Problem, got {type(pb).__name__}")
    return pb, typed, _defaults(module, spec)


def _resolve(kind):
    if isinstance(kind, str):
        return {"int": int, "float": float, "bool": bool, "str": str}.get(kind, kind)
    return kind


def _type_name(p) -> str:
    kind = _resolve(p.annotation) if p.annotation is not inspect.Parameter.empty else type(p.default)
    return getattr(kind, "__name__", str(kind))
