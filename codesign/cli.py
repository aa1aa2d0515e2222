"""Command line: ``codesign solve`` and ``codesign evaluate``.

    codesign solve PROBLEM --solver lqr|galerkin|pinn|trajopt --strategy nested|simultaneous \\
        [--param NAME=VALUE]... [--option NAME=VALUE]... [--seed N] [--out DIR]
    codesign evaluate PROBLEM --solver S --rho V1[,V2...] [--param ...] [--option ...] [--out DIR]
    codesign simulate RESULT_DIR [--samples N] [--seed N] [--dt DT] [--horizon T]
    codesign compare PROBLEM [--solvers a,b,...] [--strategies nested,simultaneous] [--param ...] [--out DIR]
    codesign sweep PROBLEM --seeds N [--workers W] [--executor process|dask] [--option ...] [--out DIR]

Exit status: 0 on success, 1 when the run finished without success (the status is in
result.json), 2 for bad input (message, no traceback), 3 for an internal error,
130 when interrupted.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import traceback
import typing
from pathlib import Path

import numpy as np

from . import signals
from .arguments import SEED_LIMIT, build_parser
from .diagnostics import check_reference_name
from .heartbeat import Heartbeat
from .errors import CodesignError, UsageError
from .io import read_json, write_json_atomic
from .loading import load_problem_and_defaults, load_problem_file
from .parsing import parse_assignments, parse_list
from .registry import SOLVERS, describe_options, make_solver, parse_options
from .settings import parse_setting
from .runs import STRATEGIES, check_writable, load_run, simulation_record
from .outer import Polish
from .selfcheck import SelfCheck

__all__ = ["main"]


def _parse_rho(text: str, problem) -> list[float]:
    values = parse_list(text, "--rho")
    if len(values) != problem.l:
        raise UsageError(f"--rho {text!r} has {len(values)} value(s) but problem {problem.name!r} has "
                         f"{problem.l} design parameter(s): {', '.join(problem.rho_names)}")
    return values


def _number_or_text(text: str):
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def _solver_options(items) -> dict:
    """``--option`` strings; ``reference`` is a flag of its own (``--reference NAME``)."""
    options = parse_assignments(items, "--option")
    if "reference" in options:
        raise UsageError(f"reference is not a solver option: give --reference {options['reference']} instead")
    return options


def _settings(cls, items, flag):
    """``FLAG NAME=VALUE`` strings as the typed settings dataclass ``cls``."""
    hints = typing.get_type_hints(cls)
    values = {}
    for k, v in parse_assignments(items, flag).items():
        if k not in hints:
            raise UsageError(f"{flag} has no setting {k!r}; choose from {', '.join(hints)}")
        values[k] = parse_setting(v, hints[k], f"{flag} {k}")
    return cls(**values)


def _self_check(items) -> SelfCheck:
    """``--check NAME=VALUE`` strings as the typed :class:`~codesign.selfcheck.SelfCheck`."""
    return _settings(SelfCheck, items, "--check")


def _export(args) -> int:
    """Exit 0 where the exported controller matches the library's (u and V to 1e-9 relative, 1e-5
    for ONNX's float32) and its closed loop realises the same cost; else 1."""
    from .export import export_run

    r = export_run(args.result_dir, args.format, args.out)
    folder = args.out or args.result_dir / f"export-{args.format}"
    check = r["check"]
    print(f"wrote {', '.join(r['files'])} and export.json to {folder} (design "
          + ", ".join(f"{k} = {v:.10g}" for k, v in zip(r["rho_names"], r["rho"])) + ")")
    if "agreement" not in check:
        print(f"not checked: {check['loaded_by']}")
        return 1
    a, c = check["agreement"], check["closed_loop"]
    tol = 1e-5 if args.format == "onnx" else 1e-9
    print(f"against the library at {a['states']} states of ω: u {a['u_max_relative']:.2e}, V {a['V_max_relative']:.2e} "
          f"(largest relative differences); closed loop J {c['J_exported']:.10g} against {c['J_library']:.10g} "
          f"({c['relative_difference']:+.2e})")
    ok = max(a["u_max_relative"], a["V_max_relative"]) <= tol and abs(c["J_exported"] - c["J_library"]) <= max(
        tol * abs(c["J_library"]), c["standard_error"] or 0.0)
    return 0 if ok else 1


def _simulate(args) -> int:
    from .front import simulate
    from .plots import plot_simulation

    problem, record, vf = load_run(args.result_dir)  # simulate() checks --samples and --dt
    check_writable(args.result_dir, "simulate writes simulation.json and trajectories.png there: make the "
                   "folder writable, or copy it")
    rho = np.asarray(record["rho"], float)
    res = simulate(problem, vf, rho=rho, J_predicted=record.get("J"), samples=args.samples, seed=args.seed,
                   dt=args.dt, horizon=args.horizon, max_seconds=args.max_seconds)
    out = dict(res.to_dict(), problem=record["problem"], solver=record["solver"], strategy=record["strategy"],
               rho=rho.tolist(), seed=args.seed, samples=args.samples)
    write_json_atomic(args.result_dir / "simulation.json", simulation_record(args.result_dir, out))
    plot_simulation(problem, rho, vf, res, args.result_dir / "trajectories.png")
    print(res.summary())
    print(f"wrote {args.result_dir / 'simulation.json'} and trajectories.png")
    biased = (res.details.get("time_step") or {}).get("significant", False)
    return 0 if res.fraction_diverged == 0 and not biased else 1


def _sweep(args) -> int:
    from .sweep import FINISHED, sweep

    if args.seeds < 1:
        raise UsageError(f"--seeds must be ≥ 1, got {args.seeds}")
    if args.first_seed + args.seeds > SEED_LIMIT:
        raise UsageError(f"--first-seed + --seeds must be ≤ {SEED_LIMIT} (seeds are 0 … {SEED_LIMIT - 1})")
    params = parse_assignments(args.param, "--param")
    options = _solver_options(args.option)
    problem, _, all_defaults = load_problem_and_defaults(args.problem, params)
    defaults = all_defaults.get(args.solver) or {}
    _, typed = make_solver(args.solver, options, defaults=defaults)  # parsed once, here; the workers get typed values
    typed = {k: v for k, v in typed.items() if k in options or k in defaults}
    out = args.out or Path("runs") / f"{problem.name}-{args.solver}-{args.strategy}-sweep"
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    rows = sweep(args.problem, seeds, out, solver=args.solver, strategy=args.strategy, options=typed,
                 params=params, workers=args.workers, executor=args.executor, scheduler=args.scheduler,
                 simulate=not args.no_simulate, samples=args.samples, check=dataclasses.asdict(_self_check(args.check)),
                 polish=dataclasses.asdict(_settings(Polish, args.polish, "--polish")))
    print((out / "summary.md").read_text())
    figures = read_json(out / "summary.json").get("figures") or []
    print(f"wrote {out / 'summary.md'}, summary.csv" + (f" and {' and '.join(figures)}" if figures else
                                                       "; no band figures (no seed finished with a history)"))
    return 0 if all(r["status"] in FINISHED for r in rows) else 1


def _compare(args) -> int:
    from .compare import compare

    names = [v.strip() for v in args.solvers.split(",") if v.strip()]
    strategies = [v.strip() for v in args.strategies.split(",") if v.strip()]
    bad = [v for v in names if v not in SOLVERS]
    if bad or not names:
        raise UsageError(f"--solvers: unknown {', '.join(bad) or '(none given)'}; choose from {sorted(SOLVERS)}")
    bad = [v for v in strategies if v not in STRATEGIES]
    if bad or not strategies:
        raise UsageError(f"--strategies: unknown {', '.join(bad) or '(none given)'}; choose from {list(STRATEGIES)}")
    problem, params, defaults = load_problem_and_defaults(args.problem, parse_assignments(args.param, "--param"))
    out = args.out or Path("runs") / f"{problem.name}-compare"
    rows = compare(problem, args.problem, out, solvers=names, strategies=strategies, params=params, seed=args.seed,
                   defaults=defaults)
    print((out / "comparison.md").read_text())
    print(f"wrote {out / 'comparison.md'}, comparison.csv and comparison.png")
    ran = [r for r in rows if r.status != "not applicable"]
    return 0 if ran and all(r.success for r in ran) else 1


def _run(args) -> int:
    if args.command == "simulate":
        return _simulate(args)
    if args.command == "compare":
        return _compare(args)
    if args.command == "sweep":
        return _sweep(args)
    if args.command == "export":
        return _export(args)
    from .front import evaluate, solve

    loaded = load_problem_file(args.problem, parse_assignments(args.param, "--param"))
    check_reference_name(args.reference)
    if "help" in args.option:
        print(describe_options(args.solver))
        return 0
    options = parse_options(args.solver, _solver_options(args.option))
    strategy = args.strategy if args.command == "solve" else "evaluate"
    out = args.out or Path("runs") / f"{loaded.problem.name}-{args.solver}-{strategy}"
    common = dict(options=options, seed=args.seed, out=out, reference=args.reference)
    if args.command == "solve":  # every setting parsed and checked before the folder is touched
        ipopt = {k: _number_or_text(v) for k, v in parse_assignments(args.ipopt, "--ipopt").items()}
        check, polish = _self_check(args.check), _settings(Polish, args.polish, "--polish")
        results = [solve(loaded, args.solver, strategy, check=check, polish=polish, ipopt_options=ipopt,
                         resume=args.resume, verbose=args.verbose, **common)]
    else:
        designs = [_parse_rho(t, loaded.problem) for t in args.rho]
        for rho in designs:
            _outside_bounds(loaded.problem, rho, args.allow_outside_bounds)
        results = evaluate(loaded, designs, args.solver, allow_outside_bounds=True, **common)
    for r in results:
        print(r.summary())
        if r.outside_bounds:
            print(f"note: {r.outside_bounds}")
    print(f"wrote {out / 'result.json'}")
    if any(r.status == "interrupted" for r in results):
        return 130
    return 0 if all(r.success for r in results) else 1


def _outside_bounds(problem, rho, allowed: bool) -> None:
    """A UsageError in the command line's terms for a design outside the problem's bounds, unless ``allowed``."""
    rho = np.asarray(rho, float)
    out = problem.bounds_violations(rho)
    if out and not allowed:
        raise UsageError(f"--rho {','.join(f'{v:g}' for v in rho)} is outside the bounds of problem "
                         f"{problem.name!r}: {'; '.join(out)}. Give a design within them, or add "
                         "--allow-outside-bounds to evaluate it anyway")


def _joined_rho(argv):
    """``--rho -1e-3`` as ``--rho=-1e-3``: argparse would take a value that starts with '-'
    (and is not a plain negative number like -1 or -.5) for an option."""
    out, items = [], list(argv)
    for i, a in enumerate(items):
        if i and items[i - 1] == "--rho" and a.startswith("-") and out and out[-1] == "--rho":
            out[-1] = f"--rho={a}"
        else:
            out.append(a)
    return out


def main(argv=None) -> int:
    """Run one command; the exit status (0 success, 1 finished without success, 2 a user's
    mistake, 3 an internal error, 130 interrupted)."""
    previous = signals.install()  # (again, for callers that come here directly): SIGINT and SIGTERM interrupt
    try:
        return _main(argv)
    finally:
        signals.restore(previous)


def _main(argv) -> int:
    signals.signalled.clear()
    parser = build_parser()
    try:
        args = parser.parse_args(_joined_rho(sys.argv[1:] if argv is None else argv))
    except SystemExit as e:  # argparse's usage errors (2, message printed) and --help (0)
        return e.code if isinstance(e.code, int) else 2
    try:
        with Heartbeat(f"{args.command} {getattr(args, 'problem', None) or getattr(args, 'result_dir', '')}"):
            return _run(args)
    except CodesignError as e:
        if signals.signalled.is_set():  # an error raised while a signal unwound the work
            return signals.interrupted()
        print(f"codesign: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return signals.interrupted()
    except BrokenPipeError:  # output piped into a command that stopped reading (head)
        sys.stderr = open(os.devnull, "w")  # noqa: SIM115
        return 0
    except Exception as e:  # an internal error: say so, without the traceback unless asked
        if signals.signalled.is_set():  # e.g. CasADi's SystemError around an interrupted callback
            return signals.interrupted()
        if args.debug:
            traceback.print_exc()
        print(f"codesign: internal error: {type(e).__name__}: {e}\n"
              "(this is a bug; rerun with --debug for the traceback)", file=sys.stderr)
        return 3


if __name__ == "__main__":
    sys.exit(main())
