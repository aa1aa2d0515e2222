"""How well a design is known: the interval of designs that a run's own closed-loop evidence
cannot tell from the optimum.

Near an optimum J is flat, so its design is pinned by dJ/dρ, not by J: the closed loop
measures g = dJ/dρ at the design ρ with a standard error s (paths or sampled states; zero
on a Gauss rule) and a bias b (what the measurement cannot see: the feedback's own error,
the integrator's), and J's curvature c along each coordinate turns them into designs. With
the quadratic model g(ρ') ≈ g + c (ρ' − ρ), the designs whose gradient the evidence cannot
tell from zero are

    ρ − g/c  ±  (2 s + b) / c                                 (per parameter),

and where two estimates of the optimum disagree beyond that (the closed loop's and the
network's own ∂_ρ∫ωV̂, or two designs whose costs a paired comparison cannot separate),
the interval is the hull of all of them, widened by the same noise. The result is
:class:`DesignInterval`, clipped to the bounds; a run whose returned ρ lies outside its own
interval has not converged by its own evidence.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Optional

import numpy as np

__all__ = ["DesignInterval", "design_interval"]


@dataclass(frozen=True)
class DesignInterval:
    """The designs ``lower`` ≤ ρ ≤ ``upper`` (per parameter) that a run's evidence cannot tell
    from the optimum, with what they rest on (``gradient``, ``standard_error``, ``bias``,
    ``curvature``: per parameter at the design ``at``) and, in words, ``source``."""

    lower: np.ndarray
    upper: np.ndarray
    at: np.ndarray
    gradient: np.ndarray
    standard_error: np.ndarray
    bias: np.ndarray
    curvature: np.ndarray
    source: str

    @property
    def centre(self) -> np.ndarray:
        return 0.5 * (self.lower + self.upper)

    @property
    def half_width(self) -> np.ndarray:
        return 0.5 * (self.upper - self.lower)

    def contains(self, rho, slack: float = 1e-9) -> bool:
        """Whether ``rho`` lies in the interval (each parameter, ``slack`` of its half-width)."""
        r = np.asarray(rho, float)
        pad = slack * np.maximum(self.half_width, 1e-300)
        return bool(np.all((r >= self.lower - pad) & (r <= self.upper + pad)))

    def describe(self, names: Iterable[str]) -> str:
        """``name ∈ [lower, upper]`` per parameter."""
        return ", ".join(f"{k} ∈ [{lo:.6g}, {hi:.6g}]" for k, lo, hi in zip(names, self.lower, self.upper))

    def to_dict(self) -> dict:
        listed = {k: [float(v) for v in getattr(self, k)]
                  for k in ("lower", "upper", "at", "gradient", "standard_error", "bias", "curvature")}
        return {**listed, "centre": [float(v) for v in self.centre],
                "half_width": [float(v) for v in self.half_width], "source": self.source}


def design_interval(rho, gradient, standard_error, bias, curvature, lower, upper, *, source: str,
                    also: Optional[Iterable] = None) -> Optional[DesignInterval]:
    """The interval (module docstring) from one measurement at ``rho``: ``gradient`` (l,),
    its ``standard_error`` and ``bias`` (l,), J's ``curvature`` (l,; a non-positive or
    non-finite one leaves that parameter's interval the whole range), and ``also``: other
    designs (each (l,)) the evidence cannot tell from the optimum, which the hull takes in.
    None where the gradient is not finite."""
    rho, g = np.asarray(rho, float), np.asarray(gradient, float)
    s, b = np.abs(np.asarray(standard_error, float)), np.abs(np.asarray(bias, float))
    c = np.asarray(curvature, float)
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    if not np.all(np.isfinite(g)):
        return None
    known = np.isfinite(c) & (c > 0)
    cc = np.where(known, c, 1.0)
    newton = np.where(known, rho - g / cc, rho)
    pad = np.where(known, (2 * s + b) / cc, np.inf)
    points = [newton] + [np.asarray(p, float) for p in (also or ())]
    low = np.min(points, axis=0) - pad
    high = np.max(points, axis=0) + pad
    low, high = np.clip(low, lo, hi), np.clip(high, lo, hi)
    return DesignInterval(low, high, rho.copy(), g.copy(), s, b, np.where(known, c, np.nan), source)
