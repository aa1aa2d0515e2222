"""Galerkin cost against degree and dimension: the curse of dimensionality (issue #7).

One inner solve of the stochastic LQR (ball of radius 2, ρ = 1) by the polynomial Galerkin
solver, for d = 1, 2, … and total degree 2, 4, 6, 8. The basis grows like C(d + D, D) and
the product cubature on the ball like order^d, so the work arrays grow exponentially in
d; the solver refuses a system above its work limit, and those cells are reported with
the size they would have had. The baseline in the same run is the closed-form Riccati
solve of the same problem (its time is the ratio's denominator). The value error is
against the exact V = k(ρ)‖x‖² on 4096 samples of ω; V − M is a multiple of the bubble, so
every degree ≥ 2 represents it, and the error measures the quadrature and solve only.

    python benchmarks/galerkin_dimension.py [--dims 1,…,8] [--degrees 2,4,6,8] [--budget 120]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, machine, median_time, save_figure, write  # noqa: E402

import numpy as np  # noqa: E402

from codesign.errors import SolverNotApplicableError  # noqa: E402
from codesign.hjb import GalerkinSolver, RiccatiSolver  # noqa: E402
from codesign.loading import load_problem  # noqa: E402


def one(d: int, degree: int) -> dict:
    pb = load_problem("stochastic_lqr", {"d": str(d), "R": "2"})[0]
    solver = GalerkinSolver(degree=degree)
    row = {"d": d, "degree": degree}
    try:
        nb, nodes = solver._sizes(pb)
    except SolverNotApplicableError as e:
        row.update(status="refused", message=str(e))
        return row
    row.update(basis_size=int(nb), quadrature_nodes=int(nodes))
    t0 = time.perf_counter()
    sol = solver.solve(pb, [1.0])
    row["time_s"] = time.perf_counter() - t0
    X = pb.sample(np.random.default_rng(2024), 4096)
    Ve = pb.V_exact(X, [1.0])
    row["value_rel_l2_error"] = float(np.linalg.norm(sol.value(X) - Ve) / np.linalg.norm(Ve))
    row["status"] = sol.status
    return row


def main(dims, degrees, budget):
    rows = []
    base = {}
    for d in dims:
        pb = load_problem("stochastic_lqr", {"d": str(d), "R": "2"})[0]
        base[d], _ = median_time(lambda: RiccatiSolver().solve(pb, [1.0]), repeats=5)
    for D in degrees:
        slow = False
        for d in dims:
            if slow:
                rows.append({"d": d, "degree": D, "status": "skipped", "message": f"the previous d took > {budget} s"})
                continue
            row = one(d, D)
            if "time_s" in row:
                row["ratio_to_riccati"] = row["time_s"] / base[d]
                slow = row["time_s"] > budget
            rows.append(row)
            print(row, flush=True)
    md = ["| d | degree | basis | cubature nodes | time [s] | × Riccati | V rel. L² error |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        if "time_s" in r:
            md.append(f"| {r['d']} | {r['degree']} | {r['basis_size']} | {r['quadrature_nodes']:.3g} | {r['time_s']:.3f} | "
                      f"{r['ratio_to_riccati']:.3g} | {r['value_rel_l2_error']:.1e} |")
        else:
            md.append(f"| {r['d']} | {r['degree']} | – | – | {r['status']} | – | – |")
    md.append("\nOne Galerkin inner solve of the stochastic LQR (R = 2, ρ = 1) including building the projected "
              "equations; baseline: the closed-form Riccati solve of the same problem in the same run "
              f"({min(base.values()) * 1e3:.2f}–{max(base.values()) * 1e3:.2f} ms). `refused`: above the solver's work "
              "limit; `skipped`: a lower d of that degree took longer than the budget. Command: "
              "`python benchmarks/galerkin_dimension.py`. Plot: `galerkin_dimension.png`.")
    write("galerkin_dimension", {"machine": machine(), "baseline_riccati_s": base, "rows": rows}, "\n".join(md) + "\n")
    plot(rows, RESULTS / "galerkin_dimension.png")


def plot(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for D in sorted({r["degree"] for r in rows}):
        rs = [r for r in rows if r["degree"] == D and "time_s" in r]
        if rs:
            ax[0].semilogy([r["d"] for r in rs], [r["time_s"] for r in rs], "o-", label=f"degree {D}")
            ax[1].semilogy([r["d"] for r in rs], [r["basis_size"] * r["quadrature_nodes"] for r in rs], "o-",
                           label=f"degree {D}")
        refused = [r["d"] for r in rows if r["degree"] == D and r["status"] == "refused"]
        if refused:
            ax[1].axvline(min(refused) - 0.5, color="0.8", lw=0.8)
    ax[0].set(xlabel="state dimension d", ylabel="inner solve time [s]", title="Galerkin solve time")
    ax[1].set(xlabel="state dimension d", ylabel="basis × cubature nodes", title="work array size")
    for a in ax:
        a.legend()
    save_figure(fig, path)


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--dims", default="1,2,3,4,5,6,7,8")
    ap.add_argument("--degrees", default="2,4,6,8")
    ap.add_argument("--budget", type=float, default=120.0)
    a = ap.parse_args()
    main([int(v) for v in a.dims.split(",")], [int(v) for v in a.degrees.split(",")], a.budget)
