"""The command line's grammar: the argparse parser of ``codesign`` and its commands, and the
types that check each value before any work (a number in range, a seed, a non-empty folder,
a flag given once). :mod:`codesign.cli` carries the commands out."""

from __future__ import annotations

import argparse
from pathlib import Path

from . import __version__
from .errors import UsageError
from .parsing import parse_number
from .registry import SOLVERS

__all__ = ["build_parser", "SEED_LIMIT", "seed", "typed"]


class _Once(argparse._StoreAction):
    """``store`` that refuses a flag given twice (``--solver lqr --solver galerkin``): argparse
    would silently keep the last."""

    def __call__(self, parser, namespace, values, option_string=None):
        seen = namespace.__dict__.setdefault("_given", set())
        if self.dest in seen:
            parser.error(f"{option_string or self.dest} is given twice; give it once")
        seen.add(self.dest)
        super().__call__(parser, namespace, values, option_string)


def _new_parser(**kwargs) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(**kwargs)
    p.register("action", None, _Once)
    p.register("action", "store", _Once)
    return p


def typed(kind, what: str, low=None, *, above: bool = False):
    """An argparse ``type=`` for a finite number ≥ ``low`` (> ``low`` with ``above``)."""

    def convert(text):
        try:
            value = parse_number(text, what, kind)
        except UsageError as e:
            raise argparse.ArgumentTypeError(str(e).removeprefix(f"{what} ")) from None
        if low is not None and (value <= low if above else value < low):
            bound = "positive" if (above and low == 0) else f"{'>' if above else '≥'} {low}"
            raise argparse.ArgumentTypeError(f"must be {bound}, got {text!r}")
        return value

    convert.__name__ = kind.__name__  # argparse names the type in its message
    return convert


def _folder(text: str) -> Path:
    """An ``--out`` folder: never empty (Path('') is the current directory)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("is empty; give a folder name (it is created if missing)")
    return Path(text)


def build_parser() -> argparse.ArgumentParser:
    """The command line's grammar: ``codesign`` and its commands, with typed values checked by argparse."""
    p = _new_parser(prog="codesign", description="Control co-design through HJB solutions.")
    p.add_argument("--version", action="version", version=f"codesign {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_new_parser)
    common = _run_arguments()
    _solve(sub.add_parser("solve", parents=[common], help="optimise the design ρ"))
    _simulate(sub.add_parser("simulate", help="run a result's control law in closed loop and compare J with the "
                                              "prediction"))
    _export(sub.add_parser("export", help="write a result's feedback u(x) and value V(x) as a CasADi function, C "
                                          "code or ONNX, checked against the library and in closed loop"))
    _compare(sub.add_parser("compare", help="run every solver with every strategy on one problem"))
    _sweep(sub.add_parser("sweep", help="repeat a run over seeds in parallel; summary table and ±1 std figures"))
    _evaluate(sub.add_parser("evaluate", parents=[common], help="solve the HJB at fixed designs and report J"))
    return p


def _run_arguments() -> argparse.ArgumentParser:
    """What solve and evaluate share: the problem, the solver and its settings, the seed, the folder."""
    common = _new_parser(add_help=False)
    common.add_argument("problem", help="path to a problem file, or a name in problems/ (planar, stochastic_lqr, ...)")
    common.add_argument("--solver", required=True, choices=sorted(SOLVERS), help="inner HJB solver")
    common.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="problem parameter, e.g. d=10 (repeatable)")
    common.add_argument("--option", action="append", default=[], metavar="NAME=VALUE",
                        help="solver setting, e.g. degree=10 or stop.rho_tol=0.02 (repeatable); "
                             "--option help lists the solver's settings")
    common.add_argument("--seed", type=seed, default=0, help="random seed (default 0)")
    common.add_argument("--reference", default="", metavar="NAME",
                        help="record V's and the control's relative L2 differences at the final design from the "
                             "solution of solver NAME (lqr, galerkin, pinn, trajopt)")
    common.add_argument("--out", type=_folder, default=None, help="output folder (default runs/PROBLEM-SOLVER-STRATEGY)")
    common.add_argument("--verbose", action="store_true", help="print the optimiser's log")
    _debug(common)
    return common


def _debug(p) -> None:
    p.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")


def _solve(s) -> None:
    s.add_argument("--strategy", required=True, choices=["nested", "simultaneous"])
    s.add_argument("--ipopt", action="append", default=[], metavar="NAME=VALUE",
                   help="IPOPT option for the outer NLP, e.g. max_iter=50 (repeatable)")
    s.add_argument("--check", action="append", default=[], metavar="NAME=VALUE",
                   help="self-check setting: samples, tolerance, seed, dt, rtol, horizon, enabled "
                        "(e.g. tolerance=0.05; enabled=false skips it)")
    s.add_argument("--polish", action="append", default=[], metavar="NAME=VALUE",
                   help="polish of Algorithm 1's design on the closed loop's design gradient: steps, trust, xtol, "
                        "rtol, max_seconds (e.g. steps=0 turns it off)")
    s.add_argument("--resume", action="store_true",
                   help="continue an interrupted run from the checkpoint in --out (same options and seed)")


def _simulate(m) -> None:
    m.add_argument("result_dir", type=Path, help="the --out folder of a codesign solve run")
    m.add_argument("--samples", type=typed(int, "--samples", 2), default=2000,
                   help="Monte Carlo paths for stochastic problems (default 2000)")
    m.add_argument("--seed", type=seed, default=0, help="seed of the initial states and the noise (default 0)")
    m.add_argument("--dt", type=typed(float, "--dt", 0, above=True), default=1e-3,
                   help="Euler–Maruyama step for stochastic problems (default 1e-3)")
    m.add_argument("--horizon", type=typed(float, "--horizon", 0, above=True), default=None,
                   help="final time (default: see codesign.simulate)")
    m.add_argument("--max-seconds", type=typed(float, "--max-seconds", 0, above=True), default=900.0,
                   help="wall-clock budget; the simulation stops with an error past it (default 900)")
    _debug(m)


def _export(x) -> None:
    x.add_argument("result_dir", type=Path, help="the --out folder of a codesign solve run")
    x.add_argument("--format", required=True, choices=["casadi", "c", "onnx"],
                   help="the artefact to write (onnx: a network only, needs the [onnx] extra)")
    x.add_argument("--out", type=_folder, default=None, help="output folder (default RESULT_DIR/export-FORMAT)")
    _debug(x)


def _compare(c) -> None:
    c.add_argument("problem", help="path to a problem file, or a name in problems/")
    everything = ",".join(SOLVERS)
    c.add_argument("--solvers", default=everything, help=f"comma-separated (default {everything})")
    c.add_argument("--strategies", default="nested,simultaneous", help="comma-separated (default both)")
    c.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", help="problem parameter")
    c.add_argument("--seed", type=seed, default=0, help="random seed (default 0)")
    c.add_argument("--out", type=_folder, default=None, help="output folder (default runs/PROBLEM-compare)")
    _debug(c)


def _sweep(w) -> None:
    w.add_argument("problem", help="path to a problem file, or a name in problems/")
    w.add_argument("--seeds", type=typed(int, "--seeds", 1), required=True, help="number of seeds (runs seeds 0 … N−1)")
    w.add_argument("--first-seed", type=seed, default=0, help="first seed (default 0)")
    w.add_argument("--workers", type=typed(int, "--workers", 1), default=2,
                   help="parallel runs (default 2); each gets cores/workers threads")
    w.add_argument("--executor", choices=["process", "dask"], default="process", help="process pool or Dask")
    w.add_argument("--scheduler", default=None, help="address of a running Dask scheduler (default: a LocalCluster)")
    w.add_argument("--solver", default="pinn", choices=sorted(SOLVERS), help="inner solver (default pinn)")
    w.add_argument("--strategy", default="simultaneous", choices=["nested", "simultaneous"])
    w.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", help="problem parameter")
    w.add_argument("--option", action="append", default=[], metavar="NAME=VALUE", help="solver setting")
    w.add_argument("--no-simulate", action="store_true", help="skip the closed-loop simulation of each seed")
    w.add_argument("--check", action="append", default=[], metavar="NAME=VALUE",
                   help="self-check setting of every seed (as for solve)")
    w.add_argument("--polish", action="append", default=[], metavar="NAME=VALUE",
                   help="polish setting of every seed (as for solve)")
    w.add_argument("--samples", type=typed(int, "--samples", 2), default=2000,
                   help="simulation paths for stochastic problems")
    w.add_argument("--out", type=_folder, default=None, help="output folder (default runs/PROBLEM-SOLVER-STRATEGY-sweep)")
    _debug(w)


def _evaluate(e) -> None:
    e.add_argument("--rho", action="append", required=True, metavar="V1[,V2...]",
                   help="a design: its components separated by commas (repeatable for several designs)")
    e.add_argument("--allow-outside-bounds", action="store_true",
                   help="evaluate designs outside the problem's bounds (the result says so)")


#: Seeds are 0 … 2³² − 1 (NumPy refuses negative seeds; torch's generators, offsets added, need < 2⁶⁴).
SEED_LIMIT = 2 ** 32


def seed(text: str) -> int:
    """A ``--seed`` value, or argparse's exit 2 with what a seed may be."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a seed is a whole number 0 … {SEED_LIMIT - 1}, got {text!r}") from None
    if not 0 <= value < SEED_LIMIT:
        raise argparse.ArgumentTypeError(f"a seed is a whole number 0 … {SEED_LIMIT - 1}, got {value}")
    return value
