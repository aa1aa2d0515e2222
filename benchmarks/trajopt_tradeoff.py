"""The open-loop baseline's accuracy and cost against the number of initial states and the horizon.

Planar problem, nested strategy. The reference is the converged open-loop optimum (the
largest setting, which for a deterministic problem is the optimal feedback cost); the
Galerkin degree-10 solve is timed in the same run as the baseline for the ratios.
The stochastic LQR (d = 5, R = 2) shows the open-loop weakness the paper points out:
the sample-average V_ol over S noise scenarios per initial state against the cost its
controls realise under fresh noise (``codesign.simulate``), against the exact optimum.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import machine, median_time, write  # noqa: E402

from codesign.hjb import GalerkinSolver, RiccatiSolver, TrajoptSolver  # noqa: E402
from codesign.loading import load_problem  # noqa: E402
from codesign.outer import solve_nested  # noqa: E402
from codesign.simulation import simulate  # noqa: E402


def main():
    pb = load_problem("planar")[0]
    base_t, g10 = median_time(lambda: solve_nested(pb, GalerkinSolver(degree=10)), repeats=3)
    rows = []
    settings = [(q, 10.0, 50) for q in (2, 3, 4, 6, 8, 10)] + [(8, T, 50) for T in (1.0, 2.0, 4.0, 6.0)]
    for q, T, K in settings:
        t0 = time.perf_counter()
        res = solve_nested(pb, TrajoptSolver(nodes_per_dim=q, horizon=T, intervals=K))
        t = time.perf_counter() - t0
        rows.append({"initial_states": q * q, "horizon": T, "intervals": K, "rho": float(res.rho[0]),
                     "J": float(res.fun), "wall_s": t, "ratio_to_galerkin10": t / base_t, "status": res.status})
        print(rows[-1], flush=True)
    ref = next(r for r in rows if r["initial_states"] == 100)
    md = ["| initial states N | horizon T | ρ* | J* | |ρ* − ρ*_ref| | |J* − J*_ref| | wall [s] | × Galerkin-10 |",
          "|---|---|---|---|---|---|---|---|"]
    md += [f"| {r['initial_states']} | {r['horizon']:g} | {r['rho']:.5f} | {r['J']:.5f} | "
           f"{abs(r['rho'] - ref['rho']):.1e} | {abs(r['J'] - ref['J']):.1e} | {r['wall_s']:.2f} | "
           f"{r['ratio_to_galerkin10']:.0f} |" for r in rows]
    md.append(f"\nReference: N = 100, T = 10 (ρ* = {ref['rho']:.5f}, J* = {ref['J']:.5f}). Galerkin degree 10, "
              f"nested, in the same run: ρ* = {g10.rho[0]:.5f}, J* = {g10.fun:.5f}, {base_t:.2f} s (median of 3).")

    # stochastic: the sample-average open-loop value against what its controls realise
    sl = load_problem("stochastic_lqr")[0]
    rho = [0.97324755131957]
    exact = RiccatiSolver().solve(sl, rho)
    srows = []
    for S in (1, 4, 16):
        t0 = time.perf_counter()
        sol = TrajoptSolver(n_states=16, n_scenarios=S).solve(sl, rho)
        t = time.perf_counter() - t0
        sim = simulate(sl, rho, sol.value_function, J_predicted=sol.J, samples=4000, seed=1)
        srows.append({"scenarios": S, "J_open_loop_predicted": sol.J, "J_open_loop_realised": sim.J_sim,
                      "ci95": list(sim.J_sim_ci95), "wall_s": t})
        print(srows[-1], flush=True)
    t0 = time.perf_counter()
    co = solve_nested(sl, TrajoptSolver())
    tco = time.perf_counter() - t0
    md += ["", f"Stochastic LQR (d = 5, R = 2) at ρ* = {rho[0]:.6f}, 16 initial states, 150 Euler–Maruyama steps "
           f"on [0, 3]; exact J = {exact.J:.5f}:", "",
           "| noise scenarios S | J predicted by the open-loop NLP | J realised by its controls (95% interval, 4000 "
           "paths) | wall [s] |", "|---|---|---|---|"]
    md += [f"| {r['scenarios']} | {r['J_open_loop_predicted']:.4f} | {r['J_open_loop_realised']:.4f} "
           f"[{r['ci95'][0]:.4f}, {r['ci95'][1]:.4f}] | {r['wall_s']:.1f} |" for r in srows]
    md.append(f"\nOpen-loop co-design (nested, default options: 16 states × 8 scenarios): ρ* = {co.rho[0]:.4f} "
              f"(exact {rho[0]:.4f}), J = {co.fun:.4f}, {tco:.0f} s, status {co.status}.")
    write("trajopt_tradeoff", {"machine": machine(), "galerkin10_s": base_t, "rows": rows, "stochastic": srows,
                               "exact_J": exact.J, "open_loop_codesign": {"rho": co.rho.tolist(), "J": co.fun,
                                                                           "wall_s": tco, "status": co.status}},
          "\n".join(md) + "\n")


if __name__ == "__main__":
    main()
