"""Time to ρ*: planar and the stochastic LQR at d = 5 and 10, every strategy.

For each problem the reference ρ* is independent of the runs timed: the closed form for the
stochastic LQR (Riccati, which is also the baseline timed in the same run), and the
degree-10 Galerkin nested optimum for planar (no closed form exists; its own time is the
baseline there). Rows:

* IPOPT-driven runs (Riccati, Galerkin, trajopt; nested and simultaneous): total wall time;
* the PINN's Algorithm 1 with the defaults: total wall time, and the time to ρ within 1%
  (and 2%) of ρ*, read from the run's history (the first record after which ρ stays
  inside the band), since a user can stop there.

    python benchmarks/time_to_rho.py [--threads 2] [--only planar,slqr5,slqr10]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import machine, write  # noqa: E402

from codesign.hjb import GalerkinSolver, PINNSolver, RiccatiSolver, TrajoptSolver  # noqa: E402
from codesign.loading import load_problem  # noqa: E402
from codesign.outer import solve_nested, solve_simultaneous  # noqa: E402

PROBLEMS = {
    "planar": ("planar", {}),
    "slqr5": ("stochastic_lqr", {"d": "5", "R": "2"}),
    "slqr10": ("stochastic_lqr", {"d": "10", "R": "4"}),
}


def time_within(history, rho_star, band):
    """Wall time of the first history record after which |ρ/ρ* − 1| ≤ band holds to the end."""
    t = None
    for h in history:
        inside = all(abs(r / s - 1) <= band for r, s in zip(h["rho"], rho_star))
        if inside and t is None:
            t = h["wall_time_s"]
        elif not inside:
            t = None
    return t


def run(label, fn, rho_star):
    t0 = time.perf_counter()
    res = fn()
    wall = time.perf_counter() - t0
    row = {"run": label, "wall_s": wall, "rho": res.rho.tolist(), "J": float(res.fun), "status": res.status,
           "rho_rel_error": float(abs(res.rho[0] / rho_star[0] - 1))}
    if res.strategy == "simultaneous" and res.solver == "pinn":
        row["time_to_1pct_s"] = time_within(res.history, rho_star, 0.01)
        row["time_to_2pct_s"] = time_within(res.history, rho_star, 0.02)
    print(row, flush=True)
    return row


def main(only, threads):
    out = {}
    for key in only:
        name, params = PROBLEMS[key]
        pb = load_problem(name, params)[0]
        rows = []
        if name == "planar":
            ref = solve_nested(pb, GalerkinSolver(degree=10))
            rho_star, ref_label = ref.rho.tolist(), "galerkin-10 nested (reference)"
            rows.append(run(ref_label, lambda: solve_nested(pb, GalerkinSolver(degree=10)), rho_star))
            rows.append(run("galerkin-10 simultaneous", lambda: solve_simultaneous(pb, GalerkinSolver(degree=10)),
                            rho_star))
            rows.append(run("galerkin-6 nested", lambda: solve_nested(pb, GalerkinSolver(degree=6)), rho_star))
            rows.append(run("trajopt simultaneous", lambda: solve_simultaneous(pb, TrajoptSolver()), rho_star))
            rows.append(run("lqr of the linearisation, nested", lambda: solve_nested(pb, RiccatiSolver(linearize=True)),
                            rho_star))
        else:
            ref = solve_nested(pb, RiccatiSolver())
            rho_star, ref_label = ref.rho.tolist(), "riccati nested (closed form, reference)"
            rows.append(run(ref_label, lambda: solve_nested(pb, RiccatiSolver()), rho_star))
            rows.append(run("riccati simultaneous", lambda: solve_simultaneous(pb, RiccatiSolver()), rho_star))
            if params["d"] == "5":
                rows.append(run("galerkin-2 nested", lambda: solve_nested(pb, GalerkinSolver(degree=2)), rho_star))
        rows.append(run("pinn simultaneous (Algorithm 1, defaults)",
                        lambda: solve_simultaneous(pb, PINNSolver(runtime={"threads": threads})), rho_star))
        base = rows[0]["wall_s"]
        for r in rows:
            r["ratio_to_reference"] = r["wall_s"] / base
        out[key] = {"problem": name, "params": params, "rho_star": rho_star, "reference": ref_label, "rows": rows}
    md = []
    for key, rec in out.items():
        md += [f"\n**{rec['problem']}** {rec['params'] or ''}: ρ* = {rec['rho_star'][0]:.5f} ({rec['reference']})\n",
               "| run | wall time [s] | × reference | ρ | |ρ/ρ* − 1| | time to 2% [s] | time to 1% [s] |",
               "|---|---|---|---|---|---|---|"]
        for r in rec["rows"]:
            f = (lambda v: "–" if v is None else f"{v:.1f}")
            md.append(f"| {r['run']} | {r['wall_s']:.2f} | {r['ratio_to_reference']:.3g} | {r['rho'][0]:.5f} | "
                      f"{r['rho_rel_error']:.2%} | {f(r.get('time_to_2pct_s'))} | {f(r.get('time_to_1pct_s'))} |")
    md.append(f"\nPINN runs with {threads} torch threads. Command: `python benchmarks/time_to_rho.py`.")
    write("time_to_rho", {"machine": machine(), "threads": threads, "problems": out}, "\n".join(md).lstrip() + "\n")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--only", default="planar,slqr5,slqr10")
    a = ap.parse_args()
    main(a.only.split(","), a.threads)
