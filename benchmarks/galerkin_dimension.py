"""Galerkin cost against degree and dimension: the curse of dimensionality and what lifts it.

Table 1, the stochastic LQR (ball of radius 2, ρ = 1), one inner solve for d = 1 … 14 and total
degree 2, 4, 6, 8: with exact integration (monomial moments, the default for polynomial
problems) and, where it fits, the tensor cubature it replaced (order^d nodes), timed in the
same run. The baseline is the closed-form Riccati solve of the same problem. V − M is a multiple
of the bubble, so every degree represents V exactly and the error measures integration and solve.

Table 2, the nonlinear regulator ``problems/mixed_quartic.py`` (V* = W(Qx)/ρ, quartic and
coupled, ρ = 1.3), degree 4 with the total-degree and the hyperbolic-cross basis, against the
closed form; beside it the PINN's inner solve at the same d and ρ (defaults, ``nested_epochs``
epochs), measured in the same run.

    python benchmarks/galerkin_dimension.py [--dims 1,…,14] [--degrees 2,4,6,8] [--quartic-dims 2,…,14]
                                            [--pinn-dims 2,4,6,8,10] [--budget 120]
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
from codesign.hjb import GalerkinSolver, PINNSolver, RiccatiSolver  # noqa: E402
from codesign.loading import load_problem  # noqa: E402

QUARTIC = str(Path(__file__).resolve().parents[1] / "problems" / "mixed_quartic.py")


def _errors(pb, sol, rho):
    X = pb.sample(np.random.default_rng(2024), 4096)
    Ve = pb.V_exact(X, rho)
    return float(np.linalg.norm(sol.value(X) - Ve) / np.linalg.norm(Ve))


def galerkin_cell(pb, rho, **options) -> dict:
    solver = GalerkinSolver(**options)
    row = dict(options)
    t0 = time.perf_counter()  # the plan (for exact: the polynomial expansion) is part of the solve
    try:
        plan = solver._plan(pb)
    except SolverNotApplicableError as e:
        row.update(status="refused", message=str(e))
        return row
    row.update(basis_size=plan.basis_size, integration=plan.integration, nodes=plan.nodes,
               monomials=plan.monomials, memory_estimate_GB=plan.memory / 1e9)
    sol = solver.solve(pb, rho)
    row["time_s"] = time.perf_counter() - t0
    row["status"] = sol.status
    if sol.success:
        row["value_rel_l2_error"] = _errors(pb, sol, rho)
        row["integral_V"] = sol.integral_V
    return row


def table_lqr(dims, degrees, budget, tensor_max_dim):
    rows, base = [], {}
    for d in dims:
        pb = load_problem("stochastic_lqr", {"d": str(d), "R": "2"})[0]
        base[d], _ = median_time(lambda: RiccatiSolver().solve(pb, [1.0]), repeats=5)
    for D in degrees:
        slow = {"exact": False, "tensor": False}
        for d in dims:
            pb = load_problem("stochastic_lqr", {"d": str(d), "R": "2"})[0]
            row = {"d": d, "degree": D}
            for integ in ("exact", "tensor"):
                if slow[integ] or (integ == "tensor" and d > tensor_max_dim):
                    row[integ] = {"status": "skipped"}
                    continue
                cell = galerkin_cell(pb, [1.0], degree=D, integration=integ)
                if "time_s" in cell:
                    cell["ratio_to_riccati"] = cell["time_s"] / base[d]
                    slow[integ] = cell["time_s"] > budget
                row[integ] = cell
            rows.append(row)
            print(row, flush=True)
    return rows, base


def pinn_cell(pb, rho) -> dict:
    t0 = time.perf_counter()
    sol = PINNSolver(runtime={"progress": False}).solve(pb, rho)
    row = {"time_s": time.perf_counter() - t0, "status": sol.status}
    if sol.value_function is not None:
        row["value_rel_l2_error"] = _errors(pb, sol, rho)
        row["integral_V"] = sol.integral_V
    return row


def quartic(dims, pinn_dims, budget):
    import importlib.util

    spec = importlib.util.spec_from_file_location("mixed_quartic", QUARTIC)
    mq = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mq)
    rows, slow = [], {"total": False, "hyperbolic": False}
    for d in dims:
        pb = load_problem(QUARTIC, {"d": str(d)})[0]
        exact_I = mq.constant(d) / 1.3
        row = {"d": d, "exact_integral_V": exact_I}
        for index_set in ("total", "hyperbolic"):
            if slow[index_set]:
                row[index_set] = {"status": "skipped"}
                continue
            cell = galerkin_cell(pb, [1.3], degree=4, index_set=index_set)
            slow[index_set] = cell.get("time_s", 0) > budget
            row[index_set] = cell
        if d in pinn_dims:
            row["pinn"] = pinn_cell(pb, [1.3])
        rows.append(row)
        print(row, flush=True)
    return rows


def _fmt_cell(c, what="time_s"):
    return f"{c[what]:.3g}" if what in c else c.get("status", "–")


def markdown(lqr_rows, base, q_rows) -> str:
    md = ["| d | degree | basis | monomials (exact) | exact [s] | × Riccati | V rel. L² error | tensor nodes | tensor [s] |",
          "|---|---|---|---|---|---|---|---|---|"]
    for r in lqr_rows:
        e, t = r["exact"], r["tensor"]
        md.append(f"| {r['d']} | {r['degree']} | {e.get('basis_size', '–')} | {e.get('monomials', '–')} | "
                  f"{_fmt_cell(e)} | {e['ratio_to_riccati']:.3g} | {e.get('value_rel_l2_error', float('nan')):.1e} | "
                  f"{t.get('nodes', '–') if 'time_s' in t else '–'} | {_fmt_cell(t)} |" if "time_s" in e else
                  f"| {r['d']} | {r['degree']} | – | – | {e.get('status')} | – | – | – | {_fmt_cell(t)} |")
    md.append("\nOne Galerkin inner solve of the stochastic LQR (R = 2, ρ = 1), building the projected equations "
              "included; exact: closed-form monomial moments; tensor: the product cubature on the ball (order^d "
              f"nodes). Baseline: the closed-form Riccati solve of the same problem in the same run "
              f"({min(base.values()) * 1e3:.2f}–{max(base.values()) * 1e3:.2f} ms). `refused`: above the solver's "
              "work or memory limit; `skipped`: a lower d took longer than the budget (or, tensor, d > 6).\n")
    md += ["| d | basis (total) | monomials | Galerkin total [s] | V error | basis (hyp. cross) | hyp. cross [s] | "
           "V error | PINN [s] | PINN V error |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in q_rows:
        t, h, p = r["total"], r["hyperbolic"], r.get("pinn", {})
        md.append(f"| {r['d']} | {t.get('basis_size', '–')} | {t.get('monomials', '–')} | {_fmt_cell(t)} | "
                  f"{t.get('value_rel_l2_error', float('nan')):.1e} | {h.get('basis_size', '–')} | {_fmt_cell(h)} | "
                  f"{h.get('value_rel_l2_error', float('nan')):.1e} | {_fmt_cell(p) if p else '–'} | "
                  f"{p.get('value_rel_l2_error', float('nan')):.1e} |")
    md.append("\n`problems/mixed_quartic.py` at ρ = 1.3, degree 4 (total degree: V* is in the basis; hyperbolic "
              "cross Π(1 + e_i) ≤ 5: it is not), V against the closed form on 4096 samples of ω; PINN: one inner "
              "solve with the defaults, in the same run. Command: `python benchmarks/galerkin_dimension.py`. "
              "Plot: `galerkin_dimension.png`.")
    return "\n".join(md) + "\n"


def plot(lqr_rows, q_rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for D in sorted({r["degree"] for r in lqr_rows}):
        for integ, style in (("exact", "o-"), ("tensor", "s--")):
            rs = [r for r in lqr_rows if r["degree"] == D and "time_s" in r[integ]]
            if rs:
                ax[0].semilogy([r["d"] for r in rs], [r[integ]["time_s"] for r in rs], style,
                               label=f"degree {D}, {integ}")
    ax[0].set(xlabel="state dimension d", ylabel="inner solve [s]", title="stochastic LQR: Galerkin")
    for key, style, label in (("total", "o-", "Galerkin degree 4, total"), ("hyperbolic", "^-", "Galerkin degree 4, hyp. cross"),
                              ("pinn", "k*-", "PINN (defaults)")):
        rs = [r for r in q_rows if "time_s" in r.get(key, {})]
        if rs:
            ax[1].semilogy([r["d"] for r in rs], [r[key]["time_s"] for r in rs], style, label=label)
    ax[1].set(xlabel="state dimension d", ylabel="inner solve [s]", title="mixed quartic regulator")
    for a in ax:
        a.legend(fontsize=7)
    save_figure(fig, path)


def main(dims, degrees, qdims, pinn_dims, budget, tensor_max_dim, reuse_lqr=False):
    if reuse_lqr:  # keep table 1 from the last run (its JSON), rerun table 2 only
        import json
        old = json.loads((RESULTS / "galerkin_dimension.json").read_text())
        lqr_rows, base = old["lqr"], {int(k): v for k, v in old["baseline_riccati_s"].items()}
    else:
        lqr_rows, base = table_lqr(dims, degrees, budget, tensor_max_dim)
    q_rows = quartic(qdims, pinn_dims, budget)
    write("galerkin_dimension", {"machine": machine(), "baseline_riccati_s": base, "lqr": lqr_rows,
                                 "mixed_quartic": q_rows}, markdown(lqr_rows, base, q_rows))
    plot(lqr_rows, q_rows, RESULTS / "galerkin_dimension.png")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--dims", default="1,2,3,4,5,6,8,10,12,14")
    ap.add_argument("--degrees", default="2,4,6,8")
    ap.add_argument("--quartic-dims", default="2,4,6,8,10,12,14")
    ap.add_argument("--pinn-dims", default="2,4,6,8,10")
    ap.add_argument("--budget", type=float, default=120.0)
    ap.add_argument("--tensor-max-dim", type=int, default=6,
                    help="largest d for the tensor rule (d = 8 at degree 2 would build 3.4e6 nodes, about 18 GB)")
    ap.add_argument("--reuse-lqr", action="store_true", help="keep table 1 from the last run's JSON")
    a = ap.parse_args()
    ints = lambda s: [int(v) for v in s.split(",") if v]  # noqa: E731
    main(ints(a.dims), ints(a.degrees), ints(a.quartic_dims), ints(a.pinn_dims), a.budget, a.tensor_max_dim, a.reuse_lqr)
