"""An independent reference for ``problems/noisy_oscillator.py``: its HJB solved by finite
differences on a grid, with no part of codesign.

    γV = min_u [ |x|² + u² + (f + g u)·∇V + ½ Σ_i a_ii ∂²_iV ],   V = 3 on |x| = 2,

with f = (x₂, −x₁ − ρx₂), g = (0, 1), a = σσᵀ = diag(¼(1 + q x₁²)², ¼) (σ is diagonal, so
there is no cross derivative). The scheme is Kushner's upwind Markov-chain approximation
(monotone, so it converges to the viscosity solution), solved by policy iteration with a
sparse direct solve per policy; nodes outside the disc carry the exit cost (a boundary error
of first order in h). J(ρ) = mean of V over the nodes inside + 0.3ρ², and ρ* is the vertex of
a parabola through J on a few designs around the optimum; the grids h, h/2, h/4 show the
order of convergence and give a Richardson estimate.

    python benchmarks/noisy_oscillator_reference.py [--h 0.02] [--levels 3]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

Q, GAMMA, RADIUS, EXIT = 0.5, 0.5, 2.0, 3.0


def solve_hjb(rho: float, h: float, tol: float = 1e-10, max_iter: int = 50) -> tuple[float, int]:
    """∫ωV (the mean of V over the grid's nodes inside the disc) and the policy iterations taken."""
    x = np.arange(-RADIUS, RADIUS + h / 2, h)
    X1, X2 = np.meshgrid(x, x, indexing="ij")
    inside = X1 ** 2 + X2 ** 2 < RADIUS ** 2
    idx = -np.ones(X1.shape, int)
    idx[inside] = np.arange(inside.sum())
    x1, x2 = X1[inside], X2[inside]
    n = len(x1)
    a11 = 0.25 * (1 + Q * x1 ** 2) ** 2
    a22 = np.full(n, 0.25)
    I, J = np.nonzero(inside)
    V = np.zeros(n)
    u = np.zeros(n)
    for it in range(max_iter):
        b1 = x2
        b2 = -x1 - rho * x2 + u
        rows, cols, vals = [], [], []
        rhs = x1 ** 2 + x2 ** 2 + u ** 2
        diag = np.full(n, GAMMA)
        for (di, dj), coef in (((1, 0), np.maximum(b1, 0) / h + 0.5 * a11 / h ** 2),
                               ((-1, 0), np.maximum(-b1, 0) / h + 0.5 * a11 / h ** 2),
                               ((0, 1), np.maximum(b2, 0) / h + 0.5 * a22 / h ** 2),
                               ((0, -1), np.maximum(-b2, 0) / h + 0.5 * a22 / h ** 2)):
            diag += coef
            nb = idx[I + di, J + dj]
            inner = nb >= 0
            rows.append(np.flatnonzero(inner))
            cols.append(nb[inner])
            vals.append(-coef[inner])
            rhs = rhs + np.where(inner, 0.0, coef * EXIT)
        A = sp.csr_matrix((np.concatenate([diag] + vals),
                           (np.concatenate([np.arange(n)] + rows), np.concatenate([np.arange(n)] + cols))),
                          shape=(n, n))
        V_new = spla.spsolve(A.tocsc(), rhs)
        # the policy's update: u = −½ ∂V/∂x₂ by central differences (exit value outside)
        up = np.where(idx[I, J + 1] >= 0, V_new[np.maximum(idx[I, J + 1], 0)], EXIT)
        dn = np.where(idx[I, J - 1] >= 0, V_new[np.maximum(idx[I, J - 1], 0)], EXIT)
        u = -0.25 * (up - dn) / h
        change = np.max(np.abs(V_new - V))
        V = V_new
        if change < tol:
            break
    return float(V.mean()), it + 1


def optimum(h: float, designs) -> dict:
    """J on ``designs`` at the grid h, and the vertex of the parabola through its three lowest."""
    Js = []
    for r in designs:
        I, its = solve_hjb(r, h)
        Js.append(I + 0.3 * r * r)
    Js = np.array(Js)
    k = int(np.clip(np.argmin(Js), 1, len(designs) - 2))
    c = np.polyfit(designs[k - 1:k + 2], Js[k - 1:k + 2], 2)
    rho_star = -c[1] / (2 * c[0])
    return {"h": h, "designs": list(map(float, designs)), "J": Js.tolist(), "rho_star": float(rho_star),
            "J_star": float(np.polyval(c, rho_star)), "curvature": float(2 * c[0])}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--h", type=float, default=0.04)
    ap.add_argument("--levels", type=int, default=3)
    args = ap.parse_args()
    designs = np.linspace(0.55, 0.95, 9)
    out = []
    for k in range(args.levels):
        h = args.h / 2 ** k
        t = time.perf_counter()
        res = optimum(h, designs)
        res["wall_time_s"] = time.perf_counter() - t
        out.append(res)
        print(json.dumps({k: res[k] for k in ("h", "rho_star", "J_star", "curvature", "wall_time_s")}), flush=True)
    if len(out) >= 3:
        r = [o["rho_star"] for o in out[-3:]]
        order = np.log2(abs(r[0] - r[1]) / max(abs(r[1] - r[2]), 1e-300))
        rich = r[2] + (r[2] - r[1]) / (2 ** max(order, 0.5) - 1)
        print(json.dumps({"observed_order_rho": float(order), "rho_star_richardson": float(rich)}))


if __name__ == "__main__":
    main()
