"""Where the LQR's feedback meets a bounded input: the Riccati solver is exact for a bounded
problem only where u = −Kx never exceeds the bound on the states its optimal paths visit."""

from __future__ import annotations

from typing import Optional

import numpy as np

from ...domains import Box
from ...errors import SolverNotApplicableError
from ...problem import Problem

__all__ = ["limit_binds", "refuse_bounded_simultaneous"]

def limit_binds(problem: Problem, rho, sols) -> Optional[str]:
    """Where the LQR feedback u = −Kx would exceed the bound a(ρ) on the states its paths visit,
    in words (None where it never does; then the bound never binds and the LQR stays optimal).

    A deterministic regulator's optimal paths from ω stay in the sublevel set xᵀPx ≤ c of the
    largest V on ω (c at a box's vertex, λ_max(P)·(‖centre‖ + r)² on a ball), on which
    max |k_iᵀx| = √(c k_iᵀP⁻¹k_i); a stochastic path may visit all of 𝕏 before it exits, on whose
    bounding box max |k_iᵀx| = |k_iᵀm| + Σ_j |k_ij| h_j (centre m, half-widths h)."""
    a = problem.control_limit_at(rho)
    dom = problem.domain
    lo, hi = (np.asarray(v, float) for v in dom.bounding_box())
    worst = np.zeros(problem.m)
    for s in sols:
        K, P = s.K, s.P
        if problem.is_stochastic or not problem.is_regulator:
            mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
            peak = np.abs(K @ mid) + np.abs(K) @ half
        else:
            if isinstance(dom, Box) and problem.n <= 12:
                V = np.array(np.meshgrid(*zip(lo, hi), indexing="ij")).reshape(problem.n, -1).T
                c = float(np.max(np.einsum("ki,ij,kj->k", V, P, V)))
            else:
                c = float(np.max(np.linalg.eigvalsh(P))) * float(np.max(np.abs(np.vstack([lo, hi]))) ** 2 * problem.n)
            peak = np.sqrt(c * np.einsum("mi,ij,mj->m", K, np.linalg.inv(P), K))
        worst = np.maximum(worst, peak)
    if np.all(worst <= a):
        return None
    i = int(np.argmax(worst / a))
    return f"|u_{i + 1}| up to {worst[i]:.4g} beyond its bound {a[i]:.4g}"


def refuse_bounded_simultaneous(problem: Problem) -> None:
    """The Riccati-constrained NLP cannot see where the bound binds: refuse a bounded problem."""
    if problem.is_bounded:
        raise SolverNotApplicableError(
            "lqr simultaneous: with bounded inputs the LQR is exact only at designs where the bound never "
            "binds, which the Riccati-constrained NLP cannot see; use the nested strategy, which checks it "
            "at every design")
