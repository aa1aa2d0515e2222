"""Co-design of the coupled quartic regulator against its closed form, by dimension.

``problems/mixed_quartic.py``: V* = W(Qx)/ρ (quartic, every coordinate coupled through the DCT
matrix Q), ρ* = (C/w_p)^{1/2}. Galerkin degree 4 (exact integration; V* is in the basis)
nested and simultaneous, and the PINN's Algorithm 1 with the defaults, each against ρ* and V*.

    python benchmarks/mixed_quartic.py [--galerkin-dims 6,8,10] [--pinn-dims 6,8] [--seed 0]
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import machine, write  # noqa: E402

import numpy as np  # noqa: E402

from codesign.hjb import GalerkinSolver, PINNSolver  # noqa: E402
from codesign.loading import load_problem  # noqa: E402
from codesign.outer import solve_nested, solve_simultaneous  # noqa: E402

SPEC = str(Path(__file__).resolve().parents[1] / "problems" / "mixed_quartic.py")
_s = importlib.util.spec_from_file_location("mixed_quartic", SPEC)
mq = importlib.util.module_from_spec(_s)
_s.loader.exec_module(mq)


def run(d, label, strategy, solver) -> dict:
    pb = load_problem(SPEC, {"d": str(d)})[0]
    t0 = time.perf_counter()
    res = strategy(pb, solver, check=None)
    wall = time.perf_counter() - t0
    rho_star, J_star = mq.optimum(d)
    X = pb.sample(np.random.default_rng(2024), 4096)
    Ve = pb.V_exact(X, res.rho)
    row = {"d": d, "method": label, "rho": float(res.rho[0]), "rho_star": rho_star,
           "rho_rel_error": float(res.rho[0] / rho_star - 1), "J": float(res.fun), "J_star": J_star,
           "V_rel_l2_error": float(np.linalg.norm(res.solution.value(X) - Ve) / np.linalg.norm(Ve)),
           "status": str(res.status), "iterations": int(res.nit), "wall_s": wall,
           "unknowns": res.extra.get("n_inner_unknowns")}
    print(row, flush=True)
    return row


def main(gdims, pdims, seed):
    rows = []
    for d in gdims:
        rows.append(run(d, "galerkin 4, nested", solve_nested, GalerkinSolver(degree=4)))
        rows.append(run(d, "galerkin 4, simultaneous", solve_simultaneous, GalerkinSolver(degree=4)))
    for d in pdims:
        rows.append(run(d, f"pinn, Algorithm 1 (seed {seed})", solve_simultaneous,
                        PINNSolver(seed=seed, runtime={"progress": False})))
    md = ["| d | method | ρ | ρ* | ρ/ρ* − 1 | V rel. L² error | status | iterations | NLP unknowns | wall [s] |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['d']} | {r['method']} | {r['rho']:.6f} | {r['rho_star']:.6f} | {r['rho_rel_error']:+.1e} | "
                  f"{r['V_rel_l2_error']:.1e} | {r['status']} | {r['iterations']} | {r['unknowns'] or '–'} | "
                  f"{r['wall_s']:.1f} |")
    md.append("\n`problems/mixed_quartic.py` (w_p = d/8), V against V*(ρ) at the method's ρ on 4096 samples of ω. "
              "Iterations: IPOPT's (Galerkin) or epochs (PINN, defaults with the convergence stop). "
              "Command: `python benchmarks/mixed_quartic.py`.")
    write("mixed_quartic", {"machine": machine(), "rows": rows}, "\n".join(md) + "\n")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--galerkin-dims", default="6,8,10")
    ap.add_argument("--pinn-dims", default="6,8")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    ints = lambda s: [int(v) for v in s.split(",") if v]  # noqa: E731
    main(ints(a.galerkin_dims), ints(a.pinn_dims), a.seed)
