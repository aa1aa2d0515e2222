"""The open-loop baseline's accuracy and cost against the number of initial states and the horizon (issue #5).

Planar problem, nested strategy. The reference is the converged open-loop optimum (the
largest setting, which for a deterministic problem is the optimal feedback cost); the
Galerkin degree-10 solve is timed in the same run as the baseline for the ratios.
A stochastic variant (planar with additive noise σ = 0.2 and discount γ = 0.5) shows the
open-loop weakness the paper points out: the sample-average V_ol against the cost that
its controls realise under fresh noise (``codesign.simulate``), and against the closed
loop of the Galerkin feedback of the same problem.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import machine, median_time, write  # noqa: E402

from codesign import Box, Problem  # noqa: E402
from codesign.hjb import GalerkinSolver, TrajoptSolver  # noqa: E402
from codesign.loading import load_problem  # noqa: E402
from codesign.outer import solve_nested  # noqa: E402
from codesign.simulate import simulate  # noqa: E402


def noisy_planar(sigma=0.2, gamma=0.5) -> Problem:
    base = load_problem("planar")[0]
    return Problem(name="planar_noisy", n=2, m=1, domain=Box((-1.0, -1.0), (1.0, 1.0)), drift=base.drift,
                   input_matrix=base.input_matrix, state_cost=base.state_cost, control_weight=[[1.0]],
                   diffusion=lambda x, rho, be: be.matrix([[sigma, 0.0], [0.0, sigma]]), discount=gamma,
                   rho0=[1.0], rho_lower=[0.1], rho_upper=[10.0], design_cost=base.design_cost, w_p=1.0, w_c=4.0)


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
    nz = noisy_planar()
    srows = []
    for S in (1, 4, 16):
        sol = TrajoptSolver(n_states=16, n_scenarios=S, horizon=8.0, intervals=80, grading=0.0).solve(nz, [2.0])
        sim = simulate(nz, [2.0], sol.value_function, J_predicted=sol.J, samples=4000, seed=1, dt=1e-3)
        srows.append({"scenarios": S, "J_open_loop_predicted": sol.J, "J_open_loop_realised": sim.J_sim,
                      "ci95": list(sim.J_sim_ci95)})
        print(srows[-1], flush=True)
    g = GalerkinSolver(degree=8).solve(nz, [2.0])
    gsim = simulate(nz, [2.0], g.value_function, J_predicted=g.J, samples=4000, seed=1, dt=1e-3)
    md += ["", f"Stochastic planar (σ = 0.2, γ = 0.5) at ρ = 2, 16 initial states, Euler–Maruyama dt = T/80:", "",
           "| noise scenarios | J predicted by the open-loop NLP | J realised by its controls (95% interval) |",
           "|---|---|---|"]
    md += [f"| {r['scenarios']} | {r['J_open_loop_predicted']:.4f} | {r['J_open_loop_realised']:.4f} "
           f"[{r['ci95'][0]:.4f}, {r['ci95'][1]:.4f}] |" for r in srows]
    md.append(f"\nThe Galerkin (degree 8) feedback of the same problem: predicted {g.J:.4f}, realised "
              f"{gsim.J_sim:.4f} [{gsim.J_sim_ci95[0]:.4f}, {gsim.J_sim_ci95[1]:.4f}] (4000 paths from ω).")
    write("trajopt_tradeoff", {"machine": machine(), "galerkin10_s": base_t, "rows": rows, "stochastic": srows,
                               "galerkin_feedback": {"J": g.J, "J_sim": gsim.J_sim, "ci95": list(gsim.J_sim_ci95)}},
          "\n".join(md) + "\n")


if __name__ == "__main__":
    main()
