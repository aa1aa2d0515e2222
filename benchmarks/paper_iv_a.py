"""The experiment of the paper's §IV-A: exploration noise on/off × N_up = 1 / 500, ten seeds each.

Planar problem, PINN Algorithm 1 with the default options except the two factors, the
head (``output=quadratic``, see PAPER_HEAD) and the polish (off, PAPER_POLISH).
Each configuration is a resumable ``codesign sweep`` (rerunning the script skips the
finished seeds). Writes benchmarks/results/paper_iv_a/{table.md, rho_bands.png,
loss_bands.png} and one sweep folder per configuration.

    python benchmarks/paper_iv_a.py [--seeds 10] [--workers 2]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, machine  # noqa: E402

from codesign.io import write_json_atomic  # noqa: E402
from codesign.sweep import sweep  # noqa: E402
from codesign.sweep_summary import _aligned  # noqa: E402

#: The paper's network knows nothing of the LQR, so the quadratic head: the default Riccati
#: head for regulators would hand ρ the exact ∂/∂ρ of the linearisation's value even
#: without exploration noise, which is not the experiment of §IV-A.
PAPER_HEAD = {"network.output": "quadratic"}
CONFIGS = {
    "noise, N_up = 1": {"exploration.noise": "gaussian", "design.update_every": 1, **PAPER_HEAD},
    "no noise, N_up = 1": {"exploration.noise": "none", "design.update_every": 1, **PAPER_HEAD},
    "noise, N_up = 500": {"exploration.noise": "gaussian", "design.update_every": 500, **PAPER_HEAD},
    "no noise, N_up = 500": {"exploration.noise": "none", "design.update_every": 500, **PAPER_HEAD},
}
#: Algorithm 1 as the paper runs it: without the polish of its design on the closed loop's
#: gradient (codesign.outer.polish), which would move every run's ρ towards ρ* by up to 28%.
PAPER_POLISH = {"steps": 0}
GALERKIN_10 = 2.1274  # ρ* of the degree-10 Galerkin solver (README)


def main(seeds=10, workers=2):
    from matplotlib.figure import Figure

    from codesign.plots import save_figure as _save

    out = RESULTS / "paper_iv_a"
    results = {}
    for label, opts in CONFIGS.items():
        folder = out / label.replace(" ", "").replace(",", "_").replace("=", "")
        rows = sweep("planar", range(seeds), folder, options=opts, workers=workers, polish=PAPER_POLISH)
        results[label] = rows
    md = ["| configuration | seeds finished | ρ final (mean ± std) | J (mean ± std) | J simulated (mean ± std) |",
          "|---|---|---|---|---|"]
    summary = {}
    fig_r = Figure(figsize=(7, 4))
    ax_r = fig_r.subplots()
    fig_l = Figure(figsize=(7, 4))
    ax_l = fig_l.subplots()
    for i, (label, rows) in enumerate(results.items()):
        ok = [r for r in rows if r["status"] in ("success", "acceptable")]
        rho = np.array([r["rho"][0] for r in ok])
        J = np.array([r["J"] for r in ok])
        # a seed whose feedback lets some closed-loop trajectory diverge has no finite J_sim
        finite = [r for r in ok if not r.get("fraction_diverged") and r["J_sim"] is not None
                  and np.isfinite(r["J_sim"])]
        Js = np.array([r["J_sim"] for r in finite])
        n_div = len(ok) - len(finite)
        sd = (lambda v: v.std(ddof=1) if len(v) > 1 else 0.0)
        sim = f"{Js.mean():.4f} ± {sd(Js):.4f}" if len(Js) else "–"
        if n_div:
            sim += f" ({n_div} seed(s) with diverging closed-loop trajectories left out)"
        md.append(f"| {label} | {len(ok)}/{len(rows)} | {rho.mean():.4f} ± {sd(rho):.4f} | {J.mean():.4f} ± "
                  f"{sd(J):.4f} | {sim} |")
        summary[label] = {"rho": rho.tolist(), "J": J.tolist(), "J_sim": Js.tolist()}
        x, R = _aligned(ok, "rho")
        R = R.reshape(len(R), -1)
        m, s = R.mean(0), R.std(0, ddof=1)
        ax_r.plot(x, m, color=f"C{i}", label=label)
        ax_r.fill_between(x, m - s, m + s, color=f"C{i}", alpha=0.25)
        x, L = _aligned(ok, "L_PINN")
        lg = np.log10(L)
        ax_l.semilogy(x, 10 ** lg.mean(0), color=f"C{i}", label=label)
        ax_l.fill_between(x, 10 ** (lg.mean(0) - lg.std(0, ddof=1)), 10 ** (lg.mean(0) + lg.std(0, ddof=1)),
                          color=f"C{i}", alpha=0.25)
    ax_r.axhline(GALERKIN_10, color="k", ls="--", lw=0.8, label="ρ* (Galerkin degree 10)")
    ax_r.set_xlabel("epoch")
    ax_r.set_ylabel("design parameter ρ")
    ax_r.set_title(f"planar, Algorithm 1: mean ± std over {seeds} seeds", fontsize=9)
    ax_r.legend(fontsize=8)
    ax_r.grid(alpha=0.3)
    ax_l.set_xlabel("epoch")
    ax_l.set_ylabel("L_PINN (mean squared residual)")
    ax_l.set_title(f"planar, Algorithm 1: geometric mean ± std of log10 over {seeds} seeds", fontsize=9)
    ax_l.legend(fontsize=8)
    ax_l.grid(alpha=0.3, which="both")
    _save(fig_r, out / "rho_bands.png")
    _save(fig_l, out / "loss_bands.png")
    md.append(f"\nρ* (Galerkin degree 10) = {GALERKIN_10}. Command: `python benchmarks/paper_iv_a.py --seeds {seeds} "
              f"--workers {workers}`.")
    (out / "table.md").write_text("\n".join(md) + "\n")
    write_json_atomic(out / "table.json", {"machine": machine(), "seeds": seeds, "configs": CONFIGS,
                                           "results": summary})
    print("\n".join(md))


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    main(a.seeds, a.workers)
