"""The solver registry: the only place where solver names are strings.

Solver settings come from ``--option NAME=VALUE`` strings, parsed once here against the
solver dataclass's typed fields (:func:`make_solver`); a result folder records the typed
values, which :func:`solver_from_options` turns back into the same solver without parsing.
"""

from __future__ import annotations

import typing

from .errors import UsageError
from pathlib import Path

import numpy as np

from .hjb.base import HJBSolver, ValueFunction
from .hjb.galerkin.solver import GalerkinSolver, GalerkinValue
from .hjb.pinn import PINNSolver, PINNValue
from .hjb.lqr.riccati import QuadraticValue, RiccatiSolver
from .hjb.trajopt.solver import OpenLoopValue, TrajoptSolver
from .problem import Problem
from .settings import dotted_fields, flatten, from_dotted, parse_setting

__all__ = ["SOLVERS", "value_function_from_dict", "parse_options", "make_solver", "build_solver", "solver_class", "solver_from_options", "solver_options", "describe_options"]

SOLVERS: dict[str, type[HJBSolver]] = {"lqr": RiccatiSolver, "galerkin": GalerkinSolver, "pinn": PINNSolver,
                                       "trajopt": TrajoptSolver}

def solver_class(name: str) -> type[HJBSolver]:
    if name in SOLVERS:
        return SOLVERS[name]
    raise UsageError(f"unknown solver {name!r}; choose one of {', '.join(sorted(SOLVERS))}")


def parse_options(name: str, options: dict[str, str]) -> dict:
    """String options (``NAME=VALUE`` of the command line, a group's field by its dotted name,
    ``stop.rho_tol``) typed by the solver's fields; ``none`` (or ``auto``) for an optional one is None."""
    cls = solver_class(name)
    _check_names(name, cls, options)
    leaves = dotted_fields(cls)
    return {k: parse_setting(v, leaves[k][0], f"option {k}") for k, v in options.items()}


def make_solver(name: str, options: dict[str, str], seed: int | None = None,
                defaults: dict | None = None) -> tuple[HJBSolver, dict]:
    """Build a solver from string options (``--option NAME=VALUE``) over typed ``defaults`` (a
    problem's ``SOLVER_DEFAULTS`` for this solver); returns it and the typed options used."""
    solver = build_solver(name, parse_options(name, options), seed=seed, defaults=defaults)
    return solver, solver_options(solver)


def build_solver(name: str, options: dict, seed: int | None = None, defaults: dict | None = None) -> HJBSolver:
    """The solver ``name`` with typed ``options`` (by dotted name) over typed ``defaults`` (a
    problem's ``SOLVER_DEFAULTS`` for it) and ``seed`` where it takes one; UsageError names an
    unknown solver or option and a value the solver refuses."""
    cls = solver_class(name)
    _check_names(name, cls, options)
    try:
        _check_names(name, cls, defaults or {})
    except UsageError as e:
        raise UsageError(f"the problem's SOLVER_DEFAULTS: {e}") from None
    typed = {**(defaults or {}), **options}
    if seed is not None and "seed" in dotted_fields(cls) and "seed" not in typed:
        typed["seed"] = seed
    return _build(name, cls, typed)


def _check_names(name, cls, options):
    leaves = dotted_fields(cls)
    groups = {k.split(".")[0] for k in leaves if "." in k}
    unknown = sorted(k for k in options if k not in leaves and k not in groups)
    if not unknown:
        return
    renamed = getattr(cls, "RENAMED", {})
    moved = [f"{k} is now {renamed[k]}" for k in unknown if k in renamed]
    if moved:
        raise UsageError(f"solver {name!r}: option {'; '.join(moved)} (renamed in version 0.6)")
    valid = ", ".join(f"{k} ({_name(h)}, default {d!r})" for k, (h, d) in leaves.items()) or "none"
    raise UsageError(f"solver {name!r} has no option {', '.join(unknown)}; valid options: {valid}")


def solver_options(solver: HJBSolver) -> dict:
    """Every setting of a solver by dotted name, typed (what ``result.json`` records as ``options``)."""
    return flatten(solver)


def solver_from_options(name: str, options: dict, where_known: dict | None = None) -> HJBSolver:
    """The solver of typed ``options`` (a result folder's record: JSON lists back to tuples; a
    record of version 0.5, with the flat names of :attr:`RENAMED`, is read too);
    ``where_known`` settings (a run's seed, a worker's ``runtime.threads``) are applied to the
    solvers that have such an option and ignored by the others."""
    cls = solver_class(name)
    leaves = dotted_fields(cls)
    renamed = getattr(cls, "RENAMED", {})
    typed = {}
    for k, v in options.items():
        if k not in leaves and k in renamed:
            k, v = cls.renamed(k, v)
        typed[k] = tuple(v) if isinstance(v, list) else v
    unknown = sorted(set(typed) - set(leaves))
    if unknown:
        raise UsageError(f"solver {name!r} has no option {', '.join(unknown)} (recorded by another version?)")
    typed.update({k: v for k, v in (where_known or {}).items() if k in leaves})
    return _build(name, cls, typed)


def _build(name, cls, typed: dict) -> HJBSolver:
    try:
        return cls(**from_dotted(cls, typed))
    except KeyError as e:
        raise UsageError(f"solver {name!r} has no option {e.args[0]}") from None
    except (TypeError, ValueError) as e:
        raise UsageError(f"solver {name!r}: {e}") from None


def describe_options(name: str) -> str:
    """Every setting of solver ``name`` by its command-line name, with its type and default,
    one a line (``--option help``)."""
    leaves = dotted_fields(solver_class(name))
    width = max(map(len, leaves), default=0)
    lines = [f"{k.ljust(width)}  {_name(h)}, default {'none' if d is None else repr(d)}" for k, (h, d) in leaves.items()]
    return f"settings of solver {name!r} (--option NAME=VALUE; none sets an optional one automatic):\n" + "\n".join(lines)


def _name(hint) -> str:
    """How the command line's messages name a setting's type: ``int``, ``auto|on|off``, ``int or None``."""
    origin = typing.get_origin(hint)
    if origin is typing.Literal:
        return "|".join(map(str, typing.get_args(hint)))
    if origin is typing.Union:
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return " or ".join(_name(a) for a in args) + (" or None" if len(args) < len(typing.get_args(hint)) else "")
    if origin is tuple:
        return "comma-separated " + _name(typing.get_args(hint)[0]) + "s"
    return getattr(hint, "__name__", str(hint))


def value_function_from_dict(d: dict, problem: Problem, folder=None, record=None) -> ValueFunction:
    """The inverse of ``ValueFunction.to_dict`` for every solver's value function, by its
    ``kind`` (each class's ``KIND``); ``folder`` holds a network's weights, and ``record``
    (``result.json``) the design and the options that rebuild a Riccati solution at any φ."""
    kind = d.get("kind")
    if kind == PINNValue.KIND:
        vf = PINNValue.load(Path(folder) / d.get("weights_file", "model.pt"), problem)
        if record is not None and vf.rho.tolist() != [float(v) for v in record["rho"]]:
            raise UsageError(f"{folder}: model.pt was trained at rho = {vf.rho.tolist()}, but result.json is at "
                             f"{record['rho']}: the files are from different runs; solve again into an empty folder")
        return vf
    if kind == GalerkinValue.KIND:
        return GalerkinValue.from_dict(d, problem)
    if kind == QuadraticValue.KIND:
        solve_node = None
        if record is not None:
            rho = np.asarray(record["rho"], float)
            solver = solver_from_options("lqr", record.get("options") or {})
            assert isinstance(solver, RiccatiSolver)
            solve_node = lambda phi: solver.P_and_c(problem, rho, phi)  # noqa: E731
        return QuadraticValue.from_dict(d, solve_node)
    if kind == OpenLoopValue.KIND:
        return OpenLoopValue.from_dict(d)
    raise UsageError(f"unknown value-function kind {kind!r} in solution.json")
