"""The summary of a sweep: ``summary.{md,csv,json}`` (mean and standard deviation of the final
ρ, J and simulated J over the finished seeds) and the ±1 std band figures ``rho_band.png`` and
``loss_band.png``."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from .io import write_json_atomic, write_text_atomic
from .vocabulary import SUCCESSFUL

__all__ = ["summarize", "plot_bands", "FINISHED"]

#: The statuses of a seed whose result counts in the summary.
FINISHED = SUCCESSFUL


def _stats(values):
    v = np.array([x for x in values if x is not None and np.all(np.isfinite(x))], dtype=float)
    if not len(v):
        return None, None, 0
    return v.mean(axis=0), (v.std(axis=0, ddof=1) if len(v) > 1 else np.zeros_like(v[0])), len(v)


def summarize(rows, out, problem, meta) -> dict:
    """Write summary.{md,csv,json} and the ±1 std band figures."""
    out = Path(out)
    ok = [r for r in rows if r["status"] in FINISHED]
    rho_m, rho_s, n_ok = _stats([r["rho"] for r in ok])
    J_m, J_s, _ = _stats([r["J"] for r in ok])
    S_m, S_s, n_sim = _stats([r["J_sim"] for r in ok])
    names = list(problem.rho_names)
    summary = {"problem": problem.name, **meta, "seeds": [r["seed"] for r in rows], "finished": n_ok,
               "rho_mean": None if rho_m is None else np.atleast_1d(rho_m).tolist(),
               "rho_std": None if rho_s is None else np.atleast_1d(rho_s).tolist(),
               "J_mean": None if J_m is None else float(J_m), "J_std": None if J_s is None else float(J_s),
               "J_sim_mean": None if S_m is None else float(S_m), "J_sim_std": None if S_s is None else float(S_s),
               "rows": [{k: v for k, v in r.items() if k != "history"} for r in rows]}
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["seed", "status", *names, "J", "J_sim", "J_sim_ci95_low", "J_sim_ci95_high", "wall_time_s"])
    for r in rows:
        ci = r.get("J_sim_ci95") or [None, None]
        w.writerow([r["seed"], r["status"], *(r["rho"] or [None] * len(names)), r["J"], r["J_sim"], ci[0], ci[1],
                    r["wall_time_s"]])
    write_text_atomic(out / "summary.csv", buf.getvalue())

    def pm(m, s, p=5):
        return "–" if m is None else f"{m:.{p}g} ± {s:.2g}"

    md = [f"# sweep: {problem.name}, {meta['solver']} / {meta['strategy']}, {len(rows)} seeds "
          f"({n_ok} finished)", "", "| quantity | mean ± std |", "|---|---|"]
    for i, name in enumerate(names):
        md.append(f"| {name} | {pm(None if rho_m is None else np.atleast_1d(rho_m)[i], None if rho_s is None else np.atleast_1d(rho_s)[i])} |")
    n_div = sum(1 for r in ok if r.get("fraction_diverged"))
    md += [f"| J | {pm(J_m, J_s)} |",
           f"| J simulated ({n_sim} seeds{f'; {n_div} more with diverging trajectories' if n_div else ''}) | "
           f"{pm(S_m, S_s)} |", "",
           "| seed | status | " + " | ".join(names) + " | J | J simulated | wall time [s] |",
           "|---|---|" + "---|" * len(names) + "---|---|---|"]
    for r in rows:
        rho = r["rho"] or [None] * len(names)
        md.append(f"| {r['seed']} | {r['status']} | " + " | ".join("–" if v is None else f"{v:.5f}" for v in rho)
                  + f" | {_fmt(r['J'])} | {_sim_cell(r)} | {_fmt(r['wall_time_s'], 3)} |")
    write_text_atomic(out / "summary.md", "\n".join(md) + "\n")
    for stale in ("rho_band.png", "loss_band.png"):  # a previous sweep's figures are not this one's
        (out / stale).unlink(missing_ok=True)
    summary["figures"] = [p.name for p in plot_bands(ok, out, names)]
    write_json_atomic(out / "summary.json", summary)
    return summary


def _sim_cell(r) -> str:
    if r.get("fraction_diverged"):
        return f"∞ ({100 * r['fraction_diverged']:.1f}% of trajectories diverge)"
    return _fmt(r["J_sim"])


def _fmt(v, p=6):
    return "–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{p}g}"


def _aligned(rows, key):
    """(x, values (seeds, points)) on the epochs that every seed's history shares."""
    series = []
    for r in rows:
        h = [e for e in r.get("history", []) if e.get(key) is not None]
        if not h:
            continue
        x = [e.get("epoch", i) for i, e in enumerate(h)]
        series.append(dict(zip(x, [e[key] for e in h])))
    if not series:
        return None, None
    common = sorted(set.intersection(*[set(s) for s in series]))
    return np.array(common), np.array([[s[c] for c in common] for s in series], dtype=float)


def plot_bands(rows, out, names) -> list[Path]:
    """ρ and L_PINN against epochs: the mean over seeds with a ±1 std band (paper Figs. 2 and 3)."""
    from matplotlib.figure import Figure

    from .plots import save_figure

    out = Path(out)
    paths = []
    x, rho = _aligned(rows, "rho")
    if x is not None and len(x):
        epoch_axis = any("epoch" in e for r in rows for e in r.get("history", []))
        fig = Figure(figsize=(6, 3.6))
        ax = fig.subplots()
        rho = rho.reshape(rho.shape[0], rho.shape[1], -1)
        for i in range(rho.shape[2]):
            m, s = rho[:, :, i].mean(0), rho[:, :, i].std(0, ddof=1) if len(rho) > 1 else 0 * rho[0, :, i]
            ax.plot(x, m, label=f"{names[i] if i < len(names) else f'rho{i + 1}'}: mean of {len(rho)} seeds")
            ax.fill_between(x, m - s, m + s, alpha=0.3, label="± 1 std")
        ax.set_xlabel("epoch" if epoch_axis else "inner solve")
        ax.set_ylabel("design parameter ρ (design units)")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        save_figure(fig, out / "rho_band.png")
        paths.append(out / "rho_band.png")
    x, loss = _aligned(rows, "L_PINN")
    if x is not None and len(x):
        fig = Figure(figsize=(6, 3.6))
        ax = fig.subplots()
        lg = np.log10(np.maximum(loss, 1e-300))
        m, s = lg.mean(0), lg.std(0, ddof=1) if len(lg) > 1 else 0 * lg[0]
        ax.semilogy(x, 10**m, label=f"L_PINN: geometric mean of {len(lg)} seeds")
        ax.fill_between(x, 10 ** (m - s), 10 ** (m + s), alpha=0.3, label="± 1 std (of log10)")
        ax.set_xlabel("epoch")
        ax.set_ylabel("L_PINN (mean squared residual)")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3, which="both")
        save_figure(fig, out / "loss_band.png")
        paths.append(out / "loss_band.png")
    return paths
