"""Figures written beside result files (matplotlib, Agg backend)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

__all__ = ["plot_training_history"]


def _save(fig, path: Path):
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=120, bbox_inches="tight")
    os.replace(tmp, path)


def plot_training_history(history, out_dir, rho_names=("rho",), rho_reference=None) -> list[Path]:
    """ρ against epochs and the PINN loss against epochs (paper Figs. 2 and 3).

    Writes ``rho.png`` and ``loss.png`` into ``out_dir``; returns their paths.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [h for h in history if "epoch" in h]
    if not rows:
        return []
    out_dir = Path(out_dir)
    ep = np.array([h["epoch"] for h in rows])
    rho = np.array([h["rho"] for h in rows], dtype=float)
    paths = []
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for i in range(rho.shape[1]):
        ax.plot(ep, rho[:, i], label=rho_names[i] if i < len(rho_names) else f"rho{i + 1}")
    if rho_reference is not None:
        for v in np.atleast_1d(rho_reference):
            ax.axhline(v, color="k", ls="--", lw=0.8, label="reference")
    ax.set_xlabel("epoch")
    ax.set_ylabel("design parameter ρ")
    ax.legend()
    ax.grid(alpha=0.3)
    _save(fig, out_dir / "rho.png")
    plt.close(fig)
    paths.append(out_dir / "rho.png")
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for key, label in (("L_PINN", "L_PINN"), ("L_HJB", "L_HJB"), ("L_bdry", "L_bdry")):
        vals = np.array([h.get(key, np.nan) if h.get(key) is not None else np.nan for h in rows], dtype=float)
        if not np.any(vals > 0):  # e.g. L_bdry when the boundary condition is built into V̂
            continue
        ax.semilogy(ep, np.where(vals > 0, vals, np.nan), label=label)
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss (mean squared residual)")
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    _save(fig, out_dir / "loss.png")
    plt.close(fig)
    paths.append(out_dir / "loss.png")
    return paths
