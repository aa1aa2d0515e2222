"""Control variates for a path estimate of a stochastic closed loop's design gradient.

Each Euler–Maruyama path from x₀ ~ ω gives G = Σ_k e^{−γt_k} ∂_ρH(X_k) Δt + e^{−γτ} ∂_ρM(X_τ),
whose mean is d∫ωV/dρ (:func:`~codesign.integrators.euler_maruyama`). Its spread has two
sources: where the path starts, and the noise along it. Both are taken out by regression on
features of known mean (the classical linear control variate; Glasserman, *Monte Carlo Methods
in Financial Engineering*, §4.1):

* the start: φ_j(x₀) − E_ω φ_j for the monomials φ_j of x of total degree ≤ D, whose means over
  ω come from the problem's ω rule (to 4 dimensions) or 2¹⁶ fixed samples of ω;
* the noise: the martingales Z_j = Σ_k e^{−γt_k} ∇φ_j(X_k)ᵀσ(X_k)ΔW_k, each of mean zero
  (X_k is known before ΔW_k is drawn, and a path stops on what it has already seen). If
  Φ = Σ c_j φ_j were the closed loop's own ∂_ρV^π, Itô's formula would make G − Σ c_j Z_j
  almost a function of x₀ alone; the regression finds the c_j that come closest.

The coefficients are fitted on the same paths (the estimator is then biased by O(p/N), far
below its standard error for p ≪ N, the reason the degree is chosen so that 2p ≤ N/10), and
the standard error is that of the regression's residuals.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["MonomialFeatures", "controlled_mean", "feature_degree"]

#: Highest total degree of the features.
MAX_DEGREE = 4
#: Paths per feature at least (2p features: the start's and the noise's).
PATHS_PER_FEATURE = 10
#: Features of each kind at most (their gradients are evaluated at every step of every path).
MAX_FEATURES = 30


def feature_degree(dim: int, paths: int) -> int:
    """The largest total degree D ≤ MAX_DEGREE whose p = C(dim + D, D) − 1 ≤ MAX_FEATURES
    monomials, twice over, leave PATHS_PER_FEATURE paths to each feature; 0 (no features)
    where even D = 1 does not."""
    best = 0
    for D in range(1, MAX_DEGREE + 1):
        p = math.comb(dim + D, D) - 1
        if 2 * p * PATHS_PER_FEATURE <= paths and p <= MAX_FEATURES:
            best = D
    return best


@dataclass(frozen=True, eq=False)
class MonomialFeatures:
    """The monomials of the scaled state s = (x − c)/h of total degree 1..D, with their means
    over ω (``mean``) and the variance of those means' own estimate (0 for a rule)."""

    exponents: np.ndarray  # (p, n_aug)
    center: np.ndarray
    scale: np.ndarray
    mean: np.ndarray  # (p,)
    mean_variance: np.ndarray  # (p,): 0 where the mean came from a rule

    @classmethod
    def for_problem(cls, problem, paths: int) -> "MonomialFeatures | None":
        """The features for ``paths`` paths of ``problem`` (None where too few paths for any)."""
        d = problem.n_aug
        D = feature_degree(d, paths)
        if D == 0:
            return None
        E = np.array([e for k in range(1, D + 1) for e in _exponents(d, k)], int)
        X, w = problem.omega_points()
        c = w @ X
        h = np.sqrt(np.maximum(w @ (X - c) ** 2, 1e-300))
        f = cls(E, c, h, np.zeros(len(E)), np.zeros(len(E)))
        F = f.values(X)
        mean = w @ F
        ruled = problem.n_aug <= 4  # omega_points: the ω rule to 4 dimensions, else fixed samples
        var = np.zeros(len(E)) if ruled else (w @ (F - mean) ** 2) / len(X)
        return cls(E, c, h, mean, var)

    @property
    def count(self) -> int:
        return len(self.exponents)

    def _powers(self, X):
        s = (np.asarray(X, float) - self.center) / self.scale
        D = int(self.exponents.max())
        return np.stack([s ** k for k in range(D + 1)], axis=-1)  # (N, d, D + 1)

    def values(self, X) -> np.ndarray:
        """φ_j(X), (N, p)."""
        P = self._powers(X)
        d = P.shape[1]
        return np.prod(P[:, np.arange(d)[None, :], self.exponents], axis=-1)

    def gradients(self, X) -> np.ndarray:
        """∇ₓφ_j(X), (N, p, d)."""
        P = self._powers(X)
        N, d, _ = P.shape
        E = self.exponents
        cols = np.arange(d)[None, :]
        terms = P[:, cols, E]  # (N, p, d): s_i^{E_ji}
        out = np.empty((N, len(E), d))
        for i in range(d):
            lowered = terms.copy()
            lowered[:, :, i] = E[:, i] * P[:, i, np.maximum(E[:, i] - 1, 0)]
            out[:, :, i] = np.prod(lowered, axis=-1) / self.scale[i]
        return out


def _exponents(d: int, k: int):
    for combo in itertools.combinations_with_replacement(range(d), k):
        e = np.zeros(d, int)
        for i in combo:
            e[i] += 1
        yield e


def controlled_mean(G: np.ndarray, w: np.ndarray, F: np.ndarray | None,
                    mean_variance: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ω-weighted mean of each column of G (N, l) with the features F (N, q) of mean zero
    as control variates: (mean (l,), standard error (l,), the standard error without them (l,)).

    With N·w_i = 1 this is the regression estimator mean(G − Fβ) with β the least-squares fit;
    weights w ∝ h enter as the ratio estimator's z_i = N w_i G_i does. ``mean_variance`` (q,)
    is the variance of the features' means where those were estimated (added to the error)."""
    G = np.asarray(G, float).reshape(len(G), -1)
    N = len(G)
    z = N * w[:, None] * G
    plain = np.std(z, axis=0, ddof=1) / math.sqrt(N)
    if F is None or F.shape[1] == 0 or N <= 2 * F.shape[1] + 2:
        return (w[:, None] * G).sum(0), plain, plain
    A = N * w[:, None] * F
    A = np.hstack([np.ones((N, 1)), A - A.mean(0)])
    beta, *_ = np.linalg.lstsq(A, z, rcond=None)
    resid = z - A @ beta
    mean = (w[:, None] * G).sum(0) - (N * w[:, None] * F).mean(0) @ beta[1:]
    se2 = (resid ** 2).sum(0) / (N - A.shape[1]) / N
    if mean_variance is not None:
        full = np.zeros(F.shape[1]) if len(mean_variance) != F.shape[1] else mean_variance
        se2 = se2 + (beta[1:] ** 2 * full[:, None]).sum(0)
    return mean, np.sqrt(se2), plain
