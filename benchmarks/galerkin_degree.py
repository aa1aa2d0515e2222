"""Planar co-design time by Galerkin degree, nested and simultaneous.

The baseline in the same run is the closed-form LQR of the linearisation (nested): each
Galerkin time is also given as a ratio to it. The solver is built afresh for each run, so
the times include compiling the projected equations.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import machine, median_time, write  # noqa: E402

from codesign.hjb import GalerkinSolver, RiccatiSolver  # noqa: E402
from codesign.loading import load_problem  # noqa: E402
from codesign.outer import solve_nested, solve_simultaneous  # noqa: E402


def main(degrees=(2, 4, 6, 8, 10), repeats=3):
    pb = load_problem("planar")[0]
    base_t, _ = median_time(lambda: solve_nested(pb, RiccatiSolver(linearize=True)), repeats)
    rows = []
    for D in degrees:
        for name, run in (("nested", solve_nested), ("simultaneous", solve_simultaneous)):
            t, res = median_time(lambda: run(pb, GalerkinSolver(degree=D)), repeats, warmup=0)
            rows.append({"degree": D, "strategy": name, "median_s": t, "ratio_to_lqr": t / base_t,
                         "rho": float(res.rho[0]), "J": float(res.fun), "nit": res.nit,
                         "basis_size": res.solution.info["basis_size"], "status": res.status})
            print(f"degree {D:2d} {name:12s} {t:7.3f} s  ρ* = {res.rho[0]:.4f}  J* = {res.fun:.4f}", flush=True)
    md = ["| degree | basis | strategy | median time [s] | × LQR baseline | ρ* | J* |", "|---|---|---|---|---|---|---|"]
    md += [f"| {r['degree']} | {r['basis_size']} | {r['strategy']} | {r['median_s']:.3f} | {r['ratio_to_lqr']:.0f} | "
           f"{r['rho']:.4f} | {r['J']:.4f} |" for r in rows]
    md.append(f"\nBaseline: LQR of the linearisation, nested, {base_t * 1e3:.1f} ms (median of {repeats}).\n")
    write("galerkin_planar", {"machine": machine(), "baseline_lqr_s": base_t, "rows": rows}, "\n".join(md) + "\n")


if __name__ == "__main__":
    main()
