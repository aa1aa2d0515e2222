"""Actuator sizing: where the optimal motor force F_max of ``load_positioning_sized`` lies, by a
converged open-loop reference, against nested Galerkin and Algorithm 1.

J is flat in F_max near its optimum (curvature about 0.09 per unit²), so placing F_max within 1%
needs dJ/dF_max to about 0.03: ∫ωV's F_max-derivative to about 3%. The reference is therefore a
derivative, not a scan of J:

* **the reference** (``trajopt``): the structure fixed at (1, 15, 10, 10, 1), where every solver
  puts it, and at each F_max of ``--reference-F`` one NLP from the nodes of ω's tensor Gauss rule
  (``--order`` per dimension, with the rule's weights) on ``--intervals`` Hermite–Simpson
  intervals. On a deterministic problem the open-loop optimum from x₀ is V(x₀), and the NLP's
  parameter multiplier is the envelope derivative d∫ωV/dF_max. F_max* is the root of dJ/dF_max
  = β + d∫ωV/dF_max, interpolated through the F_max values (linear through two, quadratic
  through three or more);
* **nested Galerkin** (the problem's ``SOLVER_DEFAULTS``), all six parameters free;
* **Algorithm 1** (the PINN's defaults), one run per ``--seeds`` value, all six free;
* trajopt's J at Galerkin's design, by the same rule.

Time it alone (about 8 minutes per reference F_max at order 5, 10 for nested Galerkin and 5 per
PINN seed on a 2-core machine)::

    python benchmarks/actuator_sizing.py [--reference-F 30,31.5,34] [--order 5] [--seeds 0]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

from _common import machine, write  # noqa: E402

import codesign  # noqa: E402
from codesign.domains import gauss_legendre_box  # noqa: E402
from codesign.loading import load_problem_file  # noqa: E402

STRUCTURE = [1.0, 15.0, 10.0, 10.0, 1.0]


def open_loop(problem, rho, order: int, intervals: int) -> dict:
    """∫ωV and its ρ-gradient by trajopt from the Gauss rule's nodes at a fixed design."""
    nodes, w = gauss_legendre_box(problem.domain.lower, problem.domain.upper, order)
    solver = codesign.TrajoptSolver(states=tuple(map(tuple, nodes)), weights=tuple(w), intervals=intervals)
    t0 = time.perf_counter()
    sol = solver.solve(problem, np.asarray(rho, float))
    if not sol.success:
        raise RuntimeError(f"the open-loop reference at ρ = {list(rho)} failed: {sol.message}")
    J = problem.objective(rho, sol.integral_V)
    return {"rho": list(map(float, rho)), "integral_V": sol.integral_V,
            "grad_integral_V": sol.grad_integral_V.tolist(), "J": J, "seconds": time.perf_counter() - t0}


def root_of_slopes(F, slope) -> float:
    """The root of dJ/dF_max interpolated through its values (linear or quadratic)."""
    deg = min(len(F) - 1, 2)
    roots = np.roots(np.polyfit(F, slope, deg))
    real = [r.real for r in roots if abs(r.imag) < 1e-12 and min(F) - 5 <= r.real <= max(F) + 5]
    if not real:
        raise RuntimeError(f"dJ/dF_max has no root near the reference's F_max: {dict(zip(F, slope))}")
    return float(min(real, key=lambda r: abs(r - np.mean(F))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference-F", default="30,31.5,34")
    ap.add_argument("--order", type=int, default=5)
    ap.add_argument("--intervals", type=int, default=100)
    ap.add_argument("--seeds", default="0")
    args = ap.parse_args()
    loaded = load_problem_file("load_positioning_sized")
    problem, beta = loaded.problem, float(loaded.params["beta"])
    record = {"machine": machine(), "order": args.order, "intervals": args.intervals, "reference": []}

    for F in (float(v) for v in args.reference_F.split(",")):
        r = open_loop(problem, STRUCTURE + [F], args.order, args.intervals)
        r["dJ_dF"] = problem.w_p * beta + problem.w_c * r["grad_integral_V"][5]
        record["reference"].append(r)
        print(f"reference F_max = {F:g}: ∫ωV = {r['integral_V']:.4f}, dJ/dF_max = {r['dJ_dF']:+.4f} "
              f"({r['seconds']:.0f} s)", flush=True)
    F_ref = root_of_slopes([r["rho"][5] for r in record["reference"]], [r["dJ_dF"] for r in record["reference"]])
    record["F_reference"] = F_ref

    t0 = time.perf_counter()
    gal = codesign.solve(loaded, "galerkin", "nested")
    record["galerkin"] = {"rho": gal.rho.tolist(), "J": gal.fun, "status": str(gal.status),
                          "seconds": time.perf_counter() - t0}
    at_gal = open_loop(problem, gal.rho, args.order, args.intervals)
    record["trajopt_at_galerkin"] = at_gal
    J_ol = at_gal["J"]
    record["galerkin"]["J_trajopt"] = J_ol

    record["pinn"] = []
    for seed in (int(s) for s in args.seeds.split(",")):
        t0 = time.perf_counter()
        res = codesign.solve(loaded, "pinn", "simultaneous", seed=seed)
        record["pinn"].append({"seed": seed, "rho": res.rho.tolist(), "J": res.fun, "status": str(res.status),
                               "seconds": time.perf_counter() - t0})

    rows = [f"| trajopt reference (structure fixed), Gauss {args.order}⁴, {args.intervals} intervals | "
            f"{F_ref:.3f} | – | – | – |",
            f"| nested Galerkin | {gal.rho[5]:.3f} | {100 * (gal.rho[5] / F_ref - 1):+.2f}% | {gal.fun:.3f} "
            f"(trajopt {J_ol:.3f}, {100 * (gal.fun / J_ol - 1):+.3f}%) | {gal.status} |"]
    for p in record["pinn"]:
        F = p["rho"][5]
        rows.append(f"| Algorithm 1, seed {p['seed']} | {F:.3f} | {100 * (F / F_ref - 1):+.2f}% "
                    f"(Galerkin {100 * (F / gal.rho[5] - 1):+.2f}%) | {p['J']:.3f} | {p['status']} |")
    table = ("| solver | F_max* | against the reference | J | status |\n|---|---|---|---|---|\n"
             + "\n".join(rows) + "\n")
    print(table)
    write("actuator_sizing", record, table)


if __name__ == "__main__":
    main()
