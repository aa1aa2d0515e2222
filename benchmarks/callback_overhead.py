"""Outer-loop overhead: the CasADi Callback's cost per call against the inner solve.

For each inner solver, in the same run:

* ``direct``: ``solver.solve(problem, ρ_j)`` called from Python at a sequence of distinct
  designs (each warm-started from the previous one, as the Callback does);
* ``callback``: the same designs through a CasADi function of ρ returning ∫ωV and its
  Jacobian, i.e. through :class:`~codesign.outer.callback.InnerSolveCallback` and its
  Jacobian Callback, one inner solve per design (the value and gradient share it);
* ``cache hit``: the same CasADi call again at a design already solved: the pure cost of
  the round trip CasADi → Python → cache;
* a complete nested IPOPT run: its wall time against the sum of its inner solves.

    python benchmarks/callback_overhead.py
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import machine, write  # noqa: E402

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402

from codesign.hjb import GalerkinSolver, PINNSolver, RiccatiSolver  # noqa: E402
from codesign.loading import load_problem  # noqa: E402
from codesign.outer import solve_nested  # noqa: E402
from codesign.outer.callback import InnerSolveCallback  # noqa: E402

CASES = [
    ("planar", {}, "riccati (linearised)", lambda: RiccatiSolver(linearize=True), 40),
    ("stochastic_lqr", {"d": "5", "R": "2"}, "riccati", lambda: RiccatiSolver(), 40),
    ("planar", {}, "galerkin degree 6", lambda: GalerkinSolver(degree=6), 20),
    ("planar", {}, "galerkin degree 10", lambda: GalerkinSolver(degree=10), 10),
    ("planar", {}, "pinn (300/100 epochs)", lambda: PINNSolver(inner={"epochs": 300, "warm_epochs": 100}, runtime={"threads": 2}), 4),
]


def case(problem, params, label, make, count):
    pb = load_problem(problem, params)[0]
    designs = [np.array(pb.rho0, float) * (1.0 + 0.2 * j / count) for j in range(count)]
    solver = make()
    solver.solve(pb, designs[0])  # warm-up: builds and caches what a solver compiles once
    warm, direct = None, []
    for rho in designs:
        t0 = time.perf_counter()
        warm = solver.solve(pb, rho, warm_start=warm)
        direct.append(time.perf_counter() - t0)
    cb = InnerSolveCallback(pb, solver, cache_size=2 * count)
    r = ca.MX.sym("rho", pb.l)
    out = cb(r)
    f = ca.Function("f", [r], [out, ca.jacobian(out, r)])
    via, hit = [], []
    for rho in designs:
        rho = rho * (1 + 1e-9)  # not the designs solved above: a fresh inner solve
        t0 = time.perf_counter()
        f(rho)
        via.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        f(rho)
        hit.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    res = solve_nested(pb, make())
    wall = time.perf_counter() - t0
    inner = sum(h["wall_time_s"] for h in res.history)
    row = {"problem": problem, "params": params, "solver": label, "calls": count,
           "direct_median_s": statistics.median(direct), "callback_median_s": statistics.median(via),
           "cache_hit_median_s": statistics.median(hit),
           "overhead_per_call_s": statistics.median(via) - statistics.median(direct),
           "nested_wall_s": wall, "nested_inner_s": inner, "nested_inner_solves": len(res.history),
           "nested_outside_fraction": 1 - inner / wall, "rho": res.rho.tolist()}
    print(row, flush=True)
    return row


def main():
    report([case(*c) for c in CASES])


def report(rows):
    md = ["| problem | inner solver | inner solve [ms] | through Callback [ms] | overhead / call [ms] | cache hit [ms] | "
          "nested run: wall [s] / inner solves [s] (count) | outside the inner solves |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        name = r["problem"] + (" d = " + r["params"]["d"] if "d" in r["params"] else "")
        md.append(f"| {name} | {r['solver']} | {r['direct_median_s'] * 1e3:.3f} | {r['callback_median_s'] * 1e3:.3f} | "
                  f"{r['overhead_per_call_s'] * 1e3:+.3f} | {r['cache_hit_median_s'] * 1e3:.3f} | "
                  f"{r['nested_wall_s']:.3f} / {r['nested_inner_s']:.3f} ({r['nested_inner_solves']}) | "
                  f"{100 * r['nested_outside_fraction']:.1f}% |")
    md.append("\nMedians over the designs of each row (`callback_overhead.json`); value and Jacobian requested "
              "together (one inner solve). Command: `python benchmarks/callback_overhead.py`.")
    write("callback_overhead", {"machine": machine(), "rows": rows}, "\n".join(md) + "\n")


if __name__ == "__main__":
    main()
