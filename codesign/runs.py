"""The one run path: run a solver with a strategy, and write, read and resume result folders.

``codesign solve``, ``codesign sweep`` and ``codesign compare`` all come through here:

* :func:`run`: the nested or simultaneous strategy, with the checkpoint or journal of a
  resumable solver inside the result folder (:data:`CHECKPOINT`);
* :func:`save_run`: ``result.json``, ``solution.json`` (with the value function's own
  files, e.g. ``model.pt``) and the training figures, every file written atomically;
* :func:`load_run`: the problem, the record and the value function back from a folder,
  the solver options rebuilt from their recorded typed values (no string parsing).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import uuid
from pathlib import Path
from typing import Optional

import numpy as np

from .diagnostics import reference_differences
from .errors import UsageError
from .hjb.base import HJBSolver, JointTrainingSolver, JournalledSolver, ValueFunction
from .io import read_json, to_jsonable, write_json_atomic
from .loading import load_problem
from .outer import CoDesignResult, Polish, evaluate_design, solve_nested, solve_simultaneous
from .plots import plot_training_history
from .problem import Problem
from .registry import value_function_from_dict
from .selfcheck import SelfCheck

__all__ = ["CHECKPOINT", "STRATEGIES", "RESULT_FILES", "resumable", "check_resumable", "run", "evaluate", "prepare_folder", "check_writable", "save_run",
           "load_run", "check_run_files", "simulation_record", "result_record"]

#: The files a run writes into its folder (and a fresh run in the same folder removes first).
RESULT_FILES = ("result.json", "solution.json", "model.pt", "simulation.json", "rho.png", "loss.png",
                "trajectories.png")

STRATEGIES = ("nested", "simultaneous")
#: Checkpoint names inside the result folder, by strategy.
CHECKPOINT = {"simultaneous": "checkpoint.pt", "nested": "inner_solves"}


def resumable(solver: HJBSolver, strategy: str) -> bool:
    """Whether runs of this solver and strategy write checkpoints and accept ``resume``."""
    if strategy == "simultaneous":
        return isinstance(solver, JointTrainingSolver)
    return isinstance(solver, JournalledSolver)


def check_resumable(out, solver: HJBSolver, strategy: str, run: Optional[dict] = None) -> None:
    """Refuse a resume that has nothing to continue or continues another run: a solver and
    strategy that do not checkpoint, a folder without the checkpoint (or journal) of an
    interrupted run, or one whose result.json records a different ``run`` (problem, params,
    solver, strategy, seed). The checkpoint itself is matched to the options when it is read."""
    if not resumable(solver, strategy):
        raise UsageError(f"resume: the {solver.name} solver's {strategy} runs are not checkpointed "
                         "(they are short); run without resuming")
    path = Path(out) / CHECKPOINT[strategy]
    if not path.exists():
        raise UsageError(f"resume: {path} does not exist, so there is nothing to resume in {out}; give the "
                         "result folder of an interrupted run, or start afresh without resuming")
    if run and (Path(out) / "result.json").is_file():
        record = _read(Path(out) / "result.json")
        for key, value in run.items():
            if to_jsonable(record.get(key)) != to_jsonable(value):
                raise UsageError(f"resume: {out}/result.json is of another run ({key} {record.get(key)!r}, this "
                                 f"run's {value!r}): the folder mixes runs; resume with that run's settings, or "
                                 "start afresh without resuming")


def run(problem: Problem, solver: HJBSolver, strategy: str, out=None, *, resume: bool = False,
        ipopt_options: Optional[dict] = None, verbose: bool = False, reference: str = "",
        check: Optional[SelfCheck] = SelfCheck(), polish: Optional[Polish] = Polish()) -> CoDesignResult:
    """Co-design ``problem`` with ``solver`` by ``strategy`` (``nested`` or ``simultaneous``).

    With a result folder ``out``, a resumable solver checkpoints into it and ``resume``
    continues from there. ``reference`` names a solver whose solution at the final design
    V is compared with (``result.reference``); ``check`` is the self-check of the final design.
    """
    if strategy not in STRATEGIES:
        raise UsageError(f"strategy must be one of {STRATEGIES}, got {strategy!r}")
    kwargs = {}
    if resumable(solver, strategy) and out is not None:
        kwargs = {"checkpoint": Path(out) / CHECKPOINT[strategy], "resume": resume}
    elif resume:
        raise UsageError(f"resume: the {solver.name} solver's {strategy} runs are not checkpointed "
                         "(they are short); run without resuming")
    kwargs["polish"] = polish
    strategy_fn = solve_nested if strategy == "nested" else solve_simultaneous
    result = strategy_fn(problem, solver, verbose=verbose, ipopt_options=ipopt_options, check=check, **kwargs)
    return _with_reference(problem, result, reference)


def evaluate(problem: Problem, solver: HJBSolver, rho, reference: str = "") -> CoDesignResult:
    """J at a fixed design (:func:`~codesign.outer.fixed_design.evaluate_design`), with the reference differences."""
    return _with_reference(problem, evaluate_design(problem, solver, rho), reference)


def _with_reference(problem, result: CoDesignResult, reference: str) -> CoDesignResult:
    sol = result.solution
    if reference and sol is not None and sol.value_function is not None:
        return dataclasses.replace(result, reference=reference_differences(problem, result.rho, sol.value_function,
                                                                             reference))
    return result


def prepare_folder(out, resume: bool = False) -> Path:
    """Own the result folder before any work starts: create it, check that it is a writable
    folder (a clear error otherwise), and, unless resuming, remove a previous run's files so
    that a failure can never leave one run's result beside another's solution."""
    out = Path(out)
    if not str(out).strip():
        raise UsageError("the result folder is empty; give a folder name (it is created if missing)")
    if out.exists() and not out.is_dir():
        raise UsageError(f"the result folder {out} is a file: give a folder (it is created if missing)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"cannot create the result folder {out} ({e.strerror or e}); choose another result folder") from None
    check_writable(out, "choose another result folder")
    if not resume:
        for name in RESULT_FILES + (CHECKPOINT["simultaneous"],):
            (out / name).unlink(missing_ok=True)
        journal = out / CHECKPOINT["nested"]
        if journal.is_dir():
            shutil.rmtree(journal)
    return out


def check_writable(folder, fix: str) -> None:
    """Refuse, before any work, a folder that files cannot be written into."""
    try:
        probe = Path(folder) / ".codesign-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise UsageError(f"cannot write into the result folder {folder} ({e.strerror or e}); {fix}") from None


def result_record(result: CoDesignResult, *, problem_name: str, params: dict, options: dict, seed) -> dict:
    """The ``result.json`` record of a :class:`~codesign.outer.result.CoDesignResult`."""
    sol = result.solution
    pb = sol.problem if sol is not None else None
    rec = {
        "problem": problem_name,
        "params": params,
        "solver": result.solver,
        "strategy": result.strategy,
        "options": options,
        "seed": seed,
        "rho": [float(v) for v in np.atleast_1d(result.rho)],
        "rho_names": list(pb.rho_names) if pb is not None else None,
        "J": result.fun,
        "integral_V": result.integral_V,
        "design_cost": result.design_cost,
        "grad_J": result.jac,
        "success": result.success,
        "status": result.status,
        "message": result.message,
        "nit": result.nit,
        "nfev": result.nfev,
        "wall_time_s": result.wall_time,
        "history": [h.to_dict() for h in result.history],
    }
    if sol is not None:
        rec["inner"] = {"exact": sol.exact, "status": sol.status, "message": sol.message,
                        "residual_rms": sol.residual, "info": _compact(sol.info)}
    rec.update(result.extra)
    return rec


#: result.json keeps an inner solver's array-valued info (Riccati's P and K) up to this many
#: numbers; a larger one (d = 200: 40000 each, 1.2 MB) is named with its shape only, as the
#: solution itself is in solution.json.
INFO_ARRAY_LIMIT = 1024


def _compact(info: dict) -> dict:
    out = {}
    for key, value in (info or {}).items():
        size = np.size(value) if isinstance(value, (list, tuple, np.ndarray)) else 0
        if size > INFO_ARRAY_LIMIT:
            value = f"array of shape {list(np.shape(value))}: see solution.json"
        out[key] = value
    return out


def save_run(out, result: CoDesignResult, problem: Problem, params: dict, options: dict, seed, spec: str,
             solver_name: str, evaluations=None) -> Path:
    """Write a run's folder: result.json, solution.json (+ the value function's files), rho.png and loss.png."""
    out = Path(out)
    record = result_record(result, problem_name=problem.name, params=params, options=options, seed=seed)
    spec_path = Path(spec)
    record["problem_spec"] = str(spec_path.resolve()) if spec_path.is_file() else spec
    if evaluations:
        record["evaluations"] = [
            {"rho": r.rho.tolist(), "J": r.fun, "integral_V": r.integral_V, "status": r.status} for r in evaluations
        ]
    record["run_id"] = run_id = _run_id(record)
    files = []
    if result.solution is not None and result.solution.value_function is not None:
        vf = result.solution.value_function
        write_json_atomic(out / "solution.json", {
            "problem": problem.name, "params": params, "solver": solver_name, "rho": result.rho.tolist(),
            "run_id": run_id, "value_function": vf.to_dict(),
        })
        vf.save(out)
        files = ["solution.json", *vf.files]
    # result.json last, with the digest of every file it belongs with: a folder whose files come
    # from two runs (or a run cut off between them) is refused by every reader
    record["files"] = {name: _digest(out / name) for name in files}
    write_json_atomic(out / "result.json", record)
    if any(h.epoch is not None for h in result.history):
        plot_training_history([h.to_dict() for h in result.history], out, problem.rho_names,
                              bounds=(problem.rho_lower, problem.rho_upper))
    return out


def _run_id(record: dict) -> str:
    """The run's identity: a hash of what defines it (problem, parameters, solver, options, seed,
    strategy, design) and a random nonce, so that two runs never share one."""
    keys = ("problem", "problem_spec", "params", "solver", "strategy", "options", "seed", "rho", "J")
    text = json.dumps({k: record.get(k) for k in keys}, sort_keys=True, default=str) + uuid.uuid4().hex
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def check_run_files(folder: Path, record: dict) -> None:
    """Refuse a folder whose files are not the ones its result.json was written with."""
    files = record.get("files")
    if not isinstance(files, dict):
        if (folder / "solution.json").is_file() and "run_id" in _read(folder / "solution.json"):
            raise UsageError(f"{folder}: result.json does not list its files, but solution.json carries a run "
                             "identity: the files are from different runs; solve again into an empty folder")
        return  # a folder written before result.json listed its files
    for name, digest in files.items():
        path = folder / name
        if not path.is_file():
            raise UsageError(f"{folder}: {name} is missing, though result.json lists it: the folder is "
                             "incomplete; solve again")
        if _digest(path) != digest:
            raise UsageError(f"{folder}: {name} is not the file this run wrote (its content differs from the "
                             f"digest in result.json, run {record.get('run_id')}): the folder mixes files of "
                             "different runs; solve again into an empty folder")


def simulation_record(folder, data: dict) -> dict:
    """``simulation.json``'s content, tied to the run in ``folder`` (its run identity)."""
    try:
        run_id = read_json(Path(folder) / "result.json").get("run_id")
    except (OSError, ValueError):
        run_id = None
    return dict(data, run_id=run_id)


def load_run(result_dir) -> tuple[Problem, dict, ValueFunction]:
    """Rebuild (problem, record, value function) from a ``codesign solve`` result folder.

    Examples
    --------
    >>> import tempfile, codesign
    >>> out = tempfile.mkdtemp()
    >>> res = codesign.solve("planar", codesign.GalerkinSolver(degree=6), out=out, check=None)
    >>> problem, record, V = codesign.load_run(out)
    >>> record["rho"] == res.rho.tolist(), record["solver"]
    (True, 'galerkin')
    """
    folder = Path(result_dir)
    if not (folder / "result.json").is_file():
        raise UsageError(f"{folder} has no result.json: give the result folder of a codesign solve run")
    record = _read(folder / "result.json")
    if not (folder / "solution.json").is_file():
        raise UsageError(f"{folder} has no solution.json (the run did not produce a solution: status "
                         f"{record.get('status')!r}); nothing to simulate")
    check_run_files(folder, record)
    solution = _read(folder / "solution.json")
    for key in ("problem", "params", "solver", "rho", "run_id"):
        if solution.get(key) != record.get(key):
            raise UsageError(f"{folder}: result.json and solution.json are from different runs ({key} "
                             f"{record.get(key)!r} against {solution.get(key)!r}); solve again into an empty folder")
    spec = record.get("problem_spec") or record["problem"]
    params = {k: str(v) for k, v in (record.get("params") or {}).items()}
    problem, _ = load_problem(spec, params)
    vf = value_function_from_dict(solution["value_function"], problem, folder, record)
    return problem, record, vf


def _read(path: Path) -> dict:
    try:
        data = read_json(path)
    except (OSError, ValueError) as e:
        raise UsageError(f"cannot read {path} ({type(e).__name__}: {e}); it is truncated or not a codesign "
                         "result: solve again") from None
    if not isinstance(data, dict):
        raise UsageError(f"{path} is not a codesign result (not a JSON object)")
    return data
