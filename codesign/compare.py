"""Every solver with every strategy on one problem: ``codesign compare``.

Each applicable (solver, strategy) pair runs with its default options, its result
folder is written as ``codesign solve`` would write it, its control law is simulated
(:func:`codesign.simulation.simulate`), and its V at its own ρ* is set against a
reference V at the same ρ* on a common grid: the problem's exact value where it has
one, else the degree-10 Galerkin solution (n_aug ≤ 3), else none. A pair that does not
apply is listed with the reason. The LQR on a nonlinear problem runs with
``linearize=true`` and is labelled as the linearisation.

Outputs in the comparison folder: ``comparison.md``, ``comparison.csv``,
``comparison.json``, ``comparison.png`` and one folder per pair.
"""

from __future__ import annotations

import csv
import enum
import io
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Optional, Union

import numpy as np

from .diagnostics import agreement, comparison_reference
from .errors import CodesignError
from .heartbeat import stage
from .io import write_json_atomic, write_text_atomic
from .loading import solver_defaults
from .plots import save_figure
from .problem import Problem
from .registry import SOLVERS, solver_from_options, solver_options
from .runs import STRATEGIES, prepare_folder, run, save_run, simulation_record
from .simulation import initial_state_rule, simulate
from .vocabulary import RunStatus, Status

__all__ = ["compare", "ComparisonRow", "RowState", "plot_comparison"]


class RowState(str, enum.Enum):
    """A comparison row that holds no run's status: the pair was not run, or cannot run."""

    NOT_RUN = "not run"
    NOT_APPLICABLE = "not applicable"

    def __str__(self) -> str:
        return self.value

    def __format__(self, spec: str) -> str:
        return format(self.value, spec)

#: Seed of the samples of ω on which V is compared where there is no Gauss rule (n_aug > 4).
GRID_SAMPLES_SEED = 5


@dataclass
class ComparisonRow:
    solver: str
    strategy: str
    label: str
    status: Union[Status, RowState]  #: the run's status, or why there is none
    success: bool = False
    rho: Optional[list] = None
    J: Optional[float] = None
    J_sim: Optional[float] = None
    J_sim_ci95: Optional[list] = None
    wall_time_s: Optional[float] = None
    inner_evaluations: Optional[int] = None
    V_rel_diff: Optional[float] = None
    note: str = ""


def _grid(problem: Problem):
    rule = initial_state_rule(problem, max_nodes=1000)
    return rule if rule is not None else (problem.sample(np.random.default_rng(GRID_SAMPLES_SEED), 4096), None)


def compare(problem: Problem, spec: str, out, *, solvers=None, strategies=STRATEGIES, params=None, seed: int = 0,
            simulate_samples: int = 2000, defaults: dict | None = None, log=print) -> list[ComparisonRow]:
    """Run every (solver, strategy) pair; write the tables and the figure into ``out``.

    ``defaults`` are the problem file's ``SOLVER_DEFAULTS`` (read from ``spec`` when None).
    """
    out = Path(out)
    solvers = list(solvers or SOLVERS)
    params = params or {}
    defaults = solver_defaults(spec) if defaults is None else defaults
    ref = comparison_reference(problem)
    Xg, _ = _grid(problem)
    rows: list[ComparisonRow] = []
    for name in solvers:
        options = dict(defaults.get(name, {}))
        label = name
        if name == "lqr" and not problem.is_linear_quadratic:
            options, label = {**options, "linearize": True}, "lqr (linearisation)"
        for strategy in strategies:
            row = ComparisonRow(name, strategy, label, RowState.NOT_RUN)
            rows.append(row)
            try:
                solver = solver_from_options(name, options, where_known={"seed": seed})
                solver.check_applicable(problem)
            except CodesignError as e:
                row.status, row.note = RowState.NOT_APPLICABLE, str(e)
                log(f"{label:>22} {strategy:<12} not applicable: {e}")
                continue
            t0 = time.perf_counter()
            stage(f"compare: {label} {strategy}")
            try:
                res = run(problem, solver, strategy)
            except CodesignError as e:
                row.status, row.note = RunStatus.FAILED, str(e)
                log(f"{label:>22} {strategy:<12} failed: {e}")
                continue
            if res.status == RunStatus.INTERRUPTED:  # the run stopped at its safe point: so does compare
                log(f"{label:>22} {strategy:<12} interrupted")
                raise KeyboardInterrupt
            row.wall_time_s = time.perf_counter() - t0
            row.status, row.rho, row.J = res.status, [float(v) for v in res.rho], _f(res.fun)
            row.success = bool(res.success)
            row.inner_evaluations = int(res.nfev)
            folder = prepare_folder(out / f"{name}-{strategy}")
            save_run(folder, res, problem, params, solver_options(solver), seed, spec, name)
            sol = res.solution
            if sol is not None and sol.value_function is not None and np.isfinite(res.fun):
                try:
                    sim = simulate(problem, res.rho, sol.value_function, J_predicted=res.fun,
                                   samples=simulate_samples, seed=seed)
                    row.J_sim, row.J_sim_ci95 = _f(sim.J_sim), [_f(v) for v in sim.J_sim_ci95]
                    write_json_atomic(folder / "simulation.json", simulation_record(folder, sim.to_dict()))
                except (CodesignError, ValueError, np.linalg.LinAlgError) as e:
                    row.note = f"simulation failed: {e}"
                row.V_rel_diff = agreement(ref, sol.value_function, res.rho, Xg)
            if not res.success:
                row.note = (row.note + "; " if row.note else "") + res.message
            log(f"{label:>22} {strategy:<12} {row.status}: ρ = {np.round(res.rho, 5).tolist()}, J = {res.fun:.6g}, "
                f"J_sim = {row.J_sim if row.J_sim is None else round(row.J_sim, 6)}, {row.wall_time_s:.1f} s")
    write_tables(rows, out, problem, ref[0] if ref else None)
    plot_comparison(rows, out / "comparison.png", problem)
    return rows


def _f(v):
    v = float(v)
    return v if math.isfinite(v) else None


def write_tables(rows, out, problem, reference_name) -> None:
    out = Path(out)
    head = ["solver", "strategy", "status", "rho*", "J*", "J_sim", "J_sim 95% interval", "wall time [s]",
            "inner evaluations", f"V rel. L2 diff. vs {reference_name or 'reference'}", "note"]

    def cells(r):
        fmt = (lambda v, p=6: "" if v is None else f"{v:.{p}g}")
        return [r.label, r.strategy, r.status, "" if r.rho is None else ", ".join(f"{v:.6g}" for v in r.rho),
                fmt(r.J, 7), fmt(r.J_sim, 7),
                "" if not r.J_sim_ci95 or None in r.J_sim_ci95 else f"[{r.J_sim_ci95[0]:.6g}, {r.J_sim_ci95[1]:.6g}]",
                fmt(r.wall_time_s, 3), "" if r.inner_evaluations is None else str(r.inner_evaluations),
                "" if r.V_rel_diff is None else f"{r.V_rel_diff:.2e}", r.note.replace("|", "/").replace("\n", " ")]

    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(head)
    for r in rows:
        w.writerow(cells(r))
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "comparison.csv", buf.getvalue())
    md = [f"# {problem.name}: every solver with every strategy", "",
          "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    md += ["| " + " | ".join(cells(r)) + " |" for r in rows]
    md += ["", "J_sim: the control law run in closed loop (trajopt: its open-loop controls replayed), see "
           "`codesign simulate`. Wall time includes the solve only."]
    write_text_atomic(out / "comparison.md", "\n".join(md) + "\n")
    write_json_atomic(out / "comparison.json", {"problem": problem.name, "reference": reference_name,
                                                "rows": [asdict(r) for r in rows]})


def plot_comparison(rows, path, problem):
    """ρ* and J (predicted, simulated) by pair; saved to ``path`` when given; returns the Figure."""
    from matplotlib.figure import Figure

    done = [r for r in rows if r.rho is not None and r.J is not None]
    fig = Figure(figsize=(10, 3.8))
    (a1, a2) = fig.subplots(1, 2)
    labels = [f"{r.label}\n{r.strategy}" for r in done]
    x = np.arange(len(done))
    for i in range(problem.l):
        a1.plot(x, [r.rho[i] for r in done], "o", label=problem.rho_names[i])
    a1.set_xticks(x, labels, rotation=60, ha="right", fontsize=7)
    a1.set_ylabel("optimal design ρ* (design units)")
    a1.set_title("ρ* by solver and strategy", fontsize=9)
    a1.legend(fontsize=7)
    a1.grid(alpha=0.3)
    a2.plot(x - 0.1, [r.J for r in done], "o", label="J* predicted by the solver")
    js = [r.J_sim if r.J_sim is not None else np.nan for r in done]
    err = np.array([[r.J_sim - r.J_sim_ci95[0], r.J_sim_ci95[1] - r.J_sim] if r.J_sim is not None and r.J_sim_ci95
                    and None not in r.J_sim_ci95 else [np.nan, np.nan] for r in done]).T
    a2.errorbar(x + 0.1, js, yerr=err if len(done) else None, fmt="s", capsize=3,
                label="J simulated (95% interval)")
    a2.set_xticks(x, labels, rotation=60, ha="right", fontsize=7)
    a2.set_ylabel("co-design objective J (cost units)")
    a2.set_title("predicted and realised J", fontsize=9)
    a2.legend(fontsize=7)
    a2.grid(alpha=0.3)
    fig.suptitle(f"{problem.name}: nested and simultaneous strategies", fontsize=10)
    if path is not None:
        save_figure(fig, Path(path))
    return fig
