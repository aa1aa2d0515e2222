"""Planar Algorithm 1: wall time, ρ and ∫V̂ against Galerkin, by seed and formulation.

Baseline in the same run: the degree-10 Galerkin nested co-design (the reference answer).
Rows: the default PINN (policy iteration, quadratic head) for each seed, and the paper's
formulation (direct residual, softplus output, origin penalty) for comparison.

    python benchmarks/pinn_planar.py [--seeds 0 1 2] [--threads 2]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import machine, median_time, write  # noqa: E402

from codesign.hjb import GalerkinSolver, PINNSolver  # noqa: E402
from codesign.loading import load_problem  # noqa: E402
from codesign.outer import solve_nested, solve_simultaneous  # noqa: E402

PAPER = dict(loss={"formulation": "residual", "origin_weight": 0.0}, network={"output": "softplus"})


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    pb = load_problem("planar")[0]
    t_ref, ref = median_time(lambda: solve_nested(pb, GalerkinSolver(degree=10)), repeats=1, warmup=0)
    rows = []
    for label, extra in (("default", {}), ("paper formulation", PAPER)):
        for seed in args.seeds if label == "default" else args.seeds[:1]:
            res = solve_simultaneous(pb, PINNSolver(seed=seed, **extra, runtime={"threads": args.threads}))
            g = GalerkinSolver(degree=10).solve(pb, res.rho)
            rows.append({"variant": label, "seed": seed, "wall_s": res.wall_time, "ratio_to_galerkin": res.wall_time / t_ref,
                         "rho": float(res.rho[0]), "rho_error": float(res.rho[0] - ref.rho[0]),
                         "integral_error": float(res.integral_V / g.integral_V - 1)})
            r = rows[-1]
            print(f"{label:18s} seed {seed}: {r['wall_s']:6.1f} s  ρ = {r['rho']:.4f} ({r['rho_error']:+.4f})  "
                  f"∫V̂/∫V − 1 = {r['integral_error']:+.4f}", flush=True)
    md = ["| variant | seed | wall time [s] | × Galerkin-10 nested | ρ | ρ − ρ*(Galerkin 10) | ∫V̂/∫V − 1 |",
          "|---|---|---|---|---|---|---|"]
    md += [f"| {r['variant']} | {r['seed']} | {r['wall_s']:.1f} | {r['ratio_to_galerkin']:.0f} | {r['rho']:.4f} | "
           f"{r['rho_error']:+.4f} | {r['integral_error']:+.4f} |" for r in rows]
    md.append(f"\nReference: Galerkin degree 10, nested: ρ* = {ref.rho[0]:.4f}, {t_ref:.2f} s.\n")
    write("pinn_planar", {"machine": machine(), "galerkin_s": t_ref, "galerkin_rho": float(ref.rho[0]), "rows": rows},
          "\n".join(md) + "\n")


if __name__ == "__main__":
    main()
