"""Stochastic LQR co-design in high dimension with the PINN's Algorithm 1.

For d = 5, 10, 20, 50, 100 (R = 2, 4, 4, 6, 8), and d = 1000 (R = 8) where ``--dims`` names
it, one run of Algorithm 1 with the default options (seed 0), against the closed form
ρ*(d, R) of J(ρ) = ρ + k(ρ)dR²/(d + 2) (``problems/stochastic_lqr.optimum``), reporting ρ,
|ρ/ρ* − 1|, the relative L² error of V̂ and of its control on 4096 samples of ω, the wall
time, the mean training-step time (the polish's seconds taken out), the seconds and the
Euler–Maruyama step of the stochastic polish and of the self-check, the peak memory, the Laplacian estimator that
``laplacian=auto`` chose and how its pass ran (the fused kernel, compiled or tensor
operations), and ρ against epochs; the nested closed-form Riccati solver is timed beside it
up to d = 100 as the baseline. Each case runs in its own process, one at a time (so the
timings are not shared), and writes its own record, so an interrupted benchmark resumes
where it stopped (delete ``benchmarks/results/high_dim/`` to start over).

Beside it, mixed_quartic (a nonlinear regulator whose V* = W(Qx)/ρ is quartic and couples
every state) at d = 10, 20 and 50 (``--quartic-dims``), Algorithm 1 with the defaults against
its closed-form ρ*, with the polish's seconds and states.

    python benchmarks/high_dim.py [--dims 5,10,20,50,100,1000] [--quartic-dims 10,20,50] [--threads 2]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, machine, save_figure, write  # noqa: E402

from codesign.io import read_json, write_json_atomic  # noqa: E402

RADIUS = {5: 2.0, 10: 4.0, 20: 4.0, 50: 6.0, 100: 8.0, 1000: 8.0}
#: The nested Riccati baseline is timed up to this dimension (a 1000-state Riccati equation takes
#: about a minute here, and the nested run solves dozens); ρ* comes from the closed form at any d.
RICCATI_UP_TO = 100
FOLDER = RESULTS / "high_dim"
ROOT = Path(__file__).resolve().parents[1]


def case(d: int, threads: int) -> dict:
    import resource

    import numpy as np

    from codesign.hjb.pinn import PINNSolver
    from codesign.loading import load_problem
    from codesign.outer import solve_simultaneous

    R = RADIUS.get(d, 4.0)
    pb = load_problem("stochastic_lqr", {"d": str(d), "R": str(R)})[0]
    rho_star, J_star = _closed_form(d, R)
    solver = PINNSolver(seed=0, runtime={"threads": threads, "progress": True})
    res = solve_simultaneous(pb, solver)
    rho = float(res.rho[0])
    return {"d": d, "R": R, "rho": rho, "rho_star": rho_star, "rho_rel_error": abs(rho / rho_star - 1),
            "J": float(res.fun), "J_star": J_star,
            "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6,
            "value_rel_l2_error": res.extra.get("value_rel_l2_error"),
            "control_rel_l2_error": res.extra.get("control_rel_l2_error"),
            "wall_s": res.wall_time, "epochs": res.nit,
            "step_s": (res.wall_time - ((res.polish or {}).get("wall_time_s") or 0.0)) / res.nit,
            "polish_s": (res.polish or {}).get("wall_time_s"), "polish_dt": (res.polish or {}).get("dt"),
            "check_s": getattr(res.self_check, "wall_time_s", None),
            "check_dt": (getattr(res.self_check, "time_step", None) or {}).get("dt"),
            "status": res.status,
            "laplacian": res.solution.info["laplacian"], "compiled": res.solution.info["compiled"],
            "fused": res.solution.info.get("fused", False),
            "formulation": solver.resolved_formulation(pb), "threads": threads,
            "history": [{"epoch": h["epoch"], "rho": h["rho"][0], "L_HJB": h["L_HJB"], "wall_time_s": h["wall_time_s"]}
                        for h in res.history],
            "finite": bool(np.isfinite(res.fun))}


def quartic_case(d: int, threads: int) -> dict:
    """mixed_quartic (a nonlinear regulator with a coupled quartic V*) in d states: Algorithm 1
    with the defaults against the closed form ρ* = (C/w_p)^{1/2}."""
    import resource

    from codesign.hjb.pinn import PINNSolver
    from codesign.loading import load_problem
    from codesign.outer import solve_simultaneous

    pb = load_problem("mixed_quartic", {"d": str(d)})[0]
    rho_star, J_star = _module("mixed_quartic").optimum(d)
    res = solve_simultaneous(pb, PINNSolver(seed=0, runtime={"threads": threads, "progress": True}))
    rho, polish = float(res.rho[0]), res.polish or {}
    finish = res.solution.info.get("finish") or {}
    refine_s = float(finish.get("seconds_total") or 0.0)
    return {"d": d, "rho": rho, "rho_star": rho_star, "rho_rel_error": abs(rho / rho_star - 1),
            "rho_trained": (polish.get("rho_trained") or [rho])[0], "J": float(res.fun), "J_star": J_star,
            "value_rel_l2_error": res.extra.get("value_rel_l2_error"),
            "control_rel_l2_error": res.extra.get("control_rel_l2_error"),
            "wall_s": res.wall_time, "epochs": res.nit,
            "step_s": (res.wall_time - (polish.get("wall_time_s") or 0.0) - refine_s) / res.nit,
            "polish_s": polish.get("wall_time_s"), "polish_states": polish.get("states"),
            "refine_s": refine_s, "refine_iterations": finish.get("iterations") if finish.get("kept") else 0,
            "check_s": getattr(res.self_check, "wall_time_s", None), "status": res.status,
            "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6, "threads": threads}


def _module(name: str):
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, ROOT / "problems" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _closed_form(d: int, R: float) -> tuple[float, float]:
    """(ρ*, J*) from the problem's closed form (``problems/stochastic_lqr.optimum``)."""
    return _module("stochastic_lqr").optimum(d, R)


def riccati_time(d: int):
    """The baseline: nested co-design with the closed-form Riccati solver, timed here (None above
    :data:`RICCATI_UP_TO`)."""
    if d > RICCATI_UP_TO:
        return None
    from codesign.hjb import RiccatiSolver
    from codesign.loading import load_problem
    from codesign.outer import solve_nested

    pb = load_problem("stochastic_lqr", {"d": str(d), "R": str(RADIUS.get(d, 4.0))})[0]
    t0 = time.perf_counter()
    solve_nested(pb, RiccatiSolver())
    return time.perf_counter() - t0


def _record(name: str, flag: str, d: int, threads: int) -> dict:
    """The case's record, run in its own process where it is not yet on disk."""
    path = FOLDER / f"{name}.json"
    if not path.exists():
        cmd = [sys.executable, __file__, flag, str(d), "--threads", str(threads)]
        with open(FOLDER / f"{name}.log", "w") as log:  # the progress lines
            out = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=log, text=True, check=True).stdout
        write_json_atomic(path, json.loads(out.strip().splitlines()[-1]))
    return read_json(path)


def quartic_table(dims, threads) -> list[str]:
    md = ["", "| mixed_quartic d | ρ | closed-form ρ* | |ρ/ρ* − 1| | trained ρ (before the polish) | V̂ rel. L² error | "
          "control rel. L² error | J/J* − 1 | epochs | wall time [s] | per epoch [ms] | polish [s] (states) | "
          "refinement [s] (L-BFGS iterations) | peak memory [GB] |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for d in dims:
        r = _record(f"quartic_d{d}", "--worker-quartic", d, threads)
        print(f"mixed_quartic d = {d:3d}: ρ {r['rho_rel_error']:.2%}, V̂ {r['value_rel_l2_error']:.2%}, {r['wall_s']:.0f} s",
              flush=True)
        md.append(f"| {d} | {r['rho']:.5f} | {r['rho_star']:.5f} | {r['rho_rel_error']:.2%} | {r['rho_trained']:.5f} | "
                  f"{r['value_rel_l2_error']:.2%} | {r['control_rel_l2_error']:.2%} | {r['J'] / r['J_star'] - 1:+.2%} | "
                  f"{r['epochs']} | {r['wall_s']:.0f} | {1e3 * r['step_s']:.1f} | {r['polish_s'] or 0:.0f} "
                  f"({r['polish_states']}) | {r.get('refine_s', 0):.0f} ({r.get('refine_iterations', 0)}) | "
                  f"{r['peak_rss_gb']:.1f} |")
    md.append("\nmixed_quartic (`problems/mixed_quartic.py`, a nonlinear regulator whose V* = W(Qx)/ρ is quartic and "
              "couples every state): Algorithm 1 with the default options (seed 0), errors on 4096 samples of ω at "
              "the run's design against the closed form; the wall time includes the polish and the refinement of "
              "the network at the final design (the L-BFGS finish).")
    return md


def main(dims, threads, quartic_dims=()):
    FOLDER.mkdir(parents=True, exist_ok=True)
    rows = []
    for d in dims:
        rows.append(_record(f"d{d}", "--worker", d, threads))
        r = rows[-1]
        r["riccati_s"] = riccati_time(d)
        print(f"d = {d:3d}: ρ = {r['rho']:.4f} (ρ* = {r['rho_star']:.4f}, {r['rho_rel_error']:.2%}), "
              f"V̂ {r['value_rel_l2_error']:.2%}, {r['wall_s']:.0f} s", flush=True)
    md = ["| d | R | ρ | closed-form ρ* | |ρ/ρ* − 1| | V̂ rel. L² error | control rel. L² error | Laplacian | pass | "
          "wall time [s] | per epoch [ms] | × Riccati | peak memory [GB] |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ratio = "–" if not r.get("riccati_s") else f"{r['wall_s'] / r['riccati_s']:.2g}"
        peak = "–" if r.get("peak_rss_gb") is None else f"{r['peak_rss_gb']:.1f}"
        md.append(f"| {r['d']} | {r['R']:g} | {r['rho']:.4f} | {r['rho_star']:.4f} | {r['rho_rel_error']:.2%} | "
                  f"{r['value_rel_l2_error']:.3%} | {r['control_rel_l2_error']:.2%} | {r['laplacian']} | "
                  f"{'fused' if r.get('fused') else 'compiled' if r.get('compiled') else 'tensor'} | {r['wall_s']:.0f} | "
                  f"{1e3 * r['step_s']:.1f} | {ratio} | {peak} |")
    md.append(f"\nAlgorithm 1 with the default options (seed 0, {threads} torch threads, one case at a time); "
              "ρ* from the closed form (J(ρ) = ρ + k(ρ)dR²/(d + 2)); the baseline time from the closed-form "
              f"Riccati solver (nested) in the same run, up to d = {RICCATI_UP_TO}; peak memory of the case's process. "
              "Command: `python benchmarks/high_dim.py`. Plot: `high_dim.png`.")
    md += quartic_table(quartic_dims, threads)
    quartic = [read_json(FOLDER / f"quartic_d{d}.json") for d in quartic_dims]
    write("high_dim", {"machine": machine(), "rows": [{k: v for k, v in r.items() if k != "history"} for r in rows],
                       "mixed_quartic": quartic},
          "\n".join(md) + "\n")
    plot(rows, RESULTS / "high_dim.png")


def plot(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(14, 4))
    for r in rows:
        e = [h["epoch"] for h in r["history"]]
        ax[0].plot(e, [h["rho"] / r["rho_star"] for h in r["history"]], label=f"d = {r['d']}")
    ax[0].axhline(1.0, color="k", lw=0.8)
    ax[0].axhspan(0.98, 1.02, color="0.9")
    ax[0].set(xlabel="epoch", ylabel="ρ / ρ*", title="ρ against the closed form")
    ax[0].legend()
    ds = [r["d"] for r in rows]
    ax[1].semilogy(ds, [r["value_rel_l2_error"] for r in rows], "o-", label="V̂")
    ax[1].semilogy(ds, [r["control_rel_l2_error"] for r in rows], "s-", label="control")
    ax[1].semilogy(ds, [max(r["rho_rel_error"], 1e-6) for r in rows], "^-", label="|ρ/ρ* − 1|")
    ax[1].axhline(0.03, color="0.6", ls="--", lw=0.8)
    ax[1].set(xlabel="d", ylabel="relative error", title="accuracy")
    ax[1].legend()
    ax[2].loglog(ds, [r["wall_s"] for r in rows], "o-", label="wall time [s]")
    ax[2].loglog(ds, [1e3 * r["step_s"] for r in rows], "s-", label="per epoch [ms]")
    ax[2].axhline(1200, color="0.6", ls="--", lw=0.8)
    ax[2].set(xlabel="d", title="cost (2-core CPU)")
    ax[2].legend()
    save_figure(fig, path)


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--dims", default="5,10,20,50,100")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--quartic-dims", default="10,20,50")
    ap.add_argument("--worker", type=int)
    ap.add_argument("--worker-quartic", type=int)
    a = ap.parse_args()
    if a.worker:
        print(json.dumps(case(a.worker, a.threads)))
    elif a.worker_quartic:
        print(json.dumps(quartic_case(a.worker_quartic, a.threads)))
    else:
        main([int(v) for v in a.dims.split(",")], a.threads, [int(v) for v in a.quartic_dims.split(",") if v])
