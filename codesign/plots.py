"""Figures written beside result files (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .io import atomic_file

__all__ = ["plot_training_history", "plot_value", "plot_history", "plot_simulation", "save_figure"]


def save_figure(fig, path: Path) -> None:
    """Write a matplotlib figure to ``path`` (PNG, atomically)."""
    with atomic_file(path) as tmp:
        fig.savefig(tmp, dpi=120, bbox_inches="tight")


def plot_training_history(history, out_dir, rho_names=("rho",), rho_reference=None, bounds=None) -> list[Path]:
    """ρ against epochs and the PINN loss against epochs (paper Figs. 2 and 3).

    With several design parameters and their ``bounds`` (lower, upper), ρ is drawn
    normalised, (ρ − lower)/(upper − lower), so that all share one axis and a parameter
    on its bound lies on 0 or 1. Writes ``rho.png`` and ``loss.png`` into ``out_dir``;
    returns their paths.
    """
    from matplotlib.figure import Figure

    rows = [h for h in history if "epoch" in h]
    if not rows:
        return []
    out_dir = Path(out_dir)
    ep = np.array([h["epoch"] for h in rows])
    rho = np.array([h["rho"] for h in rows], dtype=float)
    normalised = bounds is not None and rho.shape[1] > 1
    if normalised:
        lo, hi = (np.asarray(b, float) for b in bounds)
        rho = (rho - lo) / (hi - lo)
    paths = []
    fig = Figure(figsize=(6, 3.5))
    ax = fig.subplots()
    for i in range(rho.shape[1]):
        ax.plot(ep, rho[:, i], label=rho_names[i] if i < len(rho_names) else f"rho{i + 1}")
    if rho_reference is not None:
        for v in np.atleast_1d(rho_reference):
            ax.axhline(v, color="k", ls="--", lw=0.8, label="reference")
    ax.set_xlabel("epoch")
    ax.set_ylabel("ρ, normalised to its bounds (0: lower, 1: upper)" if normalised else "design parameter ρ")
    ax.legend()
    ax.grid(alpha=0.3)
    save_figure(fig, out_dir / "rho.png")
    paths.append(out_dir / "rho.png")
    fig = Figure(figsize=(6, 3.5))
    ax = fig.subplots()
    for key, label in (("L_PINN", "L_PINN"), ("L_HJB", "L_HJB"), ("L_bdry", "L_bdry")):
        vals = np.array([h.get(key, np.nan) if h.get(key) is not None else np.nan for h in rows], dtype=float)
        if not np.any(vals > 0):  # e.g. L_bdry when the boundary condition is built into V̂
            continue
        ax.semilogy(ep, np.where(vals > 0, vals, np.nan), label=label)
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss (mean squared residual)")
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    save_figure(fig, out_dir / "loss.png")
    paths.append(out_dir / "loss.png")
    return paths


def plot_value(problem, rho, value_function, n_grid: int = 61, title: str | None = None):
    """Contours of V̂(ρ, ·) in the (x1, x2) plane (other states 0, φ at its mid-point); returns the Figure."""
    from matplotlib.figure import Figure

    from .domains import Box

    dom = problem.domain
    lo = np.asarray(dom.lower) if isinstance(dom, Box) else np.asarray(dom.center) - dom.radius
    hi = np.asarray(dom.upper) if isinstance(dom, Box) else np.asarray(dom.center) + dom.radius
    g1, g2 = np.meshgrid(np.linspace(lo[0], hi[0], n_grid), np.linspace(lo[1], hi[1], n_grid))
    X = np.zeros((g1.size, problem.n_aug))
    X[:, 0], X[:, 1] = g1.ravel(), g2.ravel()
    if problem.p:
        X[:, problem.n:] = [0.5 * (u.low + u.high) for u in problem.uncertain]
    V = value_function.value(X).reshape(g1.shape)
    if not isinstance(dom, Box):
        V = np.where(g1**2 + g2**2 <= dom.radius**2, V, np.nan)
    fig = Figure(figsize=(5.4, 4.4))
    ax = fig.subplots()
    cs = ax.contourf(g1, g2, V, levels=20, cmap="viridis")
    fig.colorbar(cs, ax=ax, label="V (cost units)")
    ax.set_xlabel("x1 (state units)")
    ax.set_ylabel("x2 (state units)")
    ax.set_title(title or f"V at ρ = {np.round(np.atleast_1d(rho), 4).tolist()}", fontsize=9)
    return fig


def plot_history(histories: dict, key: str = "rho", reference=None, ylabel: str | None = None):
    """One curve per labelled training history (``{label: history}``) of ``key`` against epoch."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 3.6))
    ax = fig.subplots()
    for label, hist in histories.items():
        rows = [h for h in hist if "epoch" in h and h.get(key) is not None]
        y = np.array([np.atleast_1d(h[key])[0] for h in rows], dtype=float)
        x = np.array([h["epoch"] for h in rows])
        (ax.semilogy if key.startswith("L_") else ax.plot)(x, y, label=label)
    if reference is not None:
        for label, v in (reference.items() if isinstance(reference, dict) else [("reference", reference)]):
            ax.axhline(v, ls="--", lw=0.8, color="k" if label == "reference" else None, label=label)
    ax.set_xlabel("epoch")
    ax.set_ylabel(ylabel or key)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return fig


def plot_simulation(problem, rho, value_function, result, path=None):
    """Sample trajectories in the (x1, x2) plane over the closed-loop vector field.

    Saves to ``path`` when given; returns the matplotlib Figure.
    """
    from matplotlib.figure import Figure

    from .hjb.trajopt.solver import OpenLoopValue
    from .simulation import feedback

    ts, paths = result.sample_paths
    fig = Figure(figsize=(5.6, 4.8))
    ax = fig.subplots()
    n = problem.n
    if n >= 2:
        dom = problem.domain
        lo, hi = dom.bounding_box()
        if not isinstance(value_function, OpenLoopValue):
            g1, g2 = np.meshgrid(np.linspace(lo[0], hi[0], 17), np.linspace(lo[1], hi[1], 17))
            X = np.zeros((g1.size, problem.n_aug))
            X[:, 0], X[:, 1] = g1.ravel(), g2.ravel()
            if problem.p:
                X[:, n:] = [0.5 * (u.low + u.high) for u in problem.uncertain]
            U = feedback(problem, rho, value_function)(X)
            F = problem.f(X, rho) + np.einsum("nim,nm->ni", problem.g(X, rho), U)
            ax.quiver(g1, g2, F[:, 0].reshape(g1.shape), F[:, 1].reshape(g1.shape), color="0.6", angles="xy",
                      label="closed-loop field f + g u (other states 0)")
        for k in range(paths.shape[1]):
            ax.plot(paths[:, k, 0], paths[:, k, 1], lw=1, color="C0", alpha=0.8,
                    label="trajectories" if k == 0 else None)
            ax.plot(paths[0, k, 0], paths[0, k, 1], "o", ms=3, color="C1", label="x0" if k == 0 else None)
        edge = dom.section_outline()  # ∂𝕏 in the (x1, x2) plane through the centre
        ax.plot(edge[:, 0], edge[:, 1], "k--", lw=0.8)
        ax.set_xlabel(f"{'x1'} (state units)")
        ax.set_ylabel(f"{'x2'} (state units)")
        pad = 0.15 * (hi - lo)
        ax.set_xlim(lo[0] - pad[0], hi[0] + pad[0])
        ax.set_ylim(lo[1] - pad[1], hi[1] + pad[1])
    else:
        for k in range(paths.shape[1]):
            ax.plot(ts, paths[:, k, 0], lw=1, color="C0", label="trajectories" if k == 0 else None)
        ax.set_xlabel("t (time units)")
        ax.set_ylabel("x1 (state units)")
    lo_ci, hi_ci = result.J_sim_ci95
    title = f"{problem.name}, ρ = {np.round(rho, 4).tolist()}: J_sim = {result.J_sim:.4g} [{lo_ci:.4g}, {hi_ci:.4g}]"
    if result.J_predicted is not None:
        title += f"\nJ predicted = {result.J_predicted:.4g}"
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper right")
    if path is not None:
        save_figure(fig, Path(path))
    return fig
