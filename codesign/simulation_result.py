"""What a closed-loop simulation measured (:func:`codesign.simulation.simulate`), and its summary."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Optional

import numpy as np

__all__ = ["SimulationResult", "Z95"]

#: The two-sided 95% quantile of the normal law.
Z95 = 1.959963984540054


@dataclass
class SimulationResult:
    """What :func:`simulate` measured (all JSON-serialisable).

    Examples
    --------
    >>> import codesign
    >>> res = codesign.solve("planar", codesign.GalerkinSolver(degree=6), check=None)
    >>> sim = codesign.simulate("planar", res)
    >>> sim.fraction_diverged, abs(sim.relative_difference) < 0.01
    (0.0, True)
    """

    J_sim: float
    J_sim_ci95: tuple
    J_predicted: Optional[float]
    integral_sim: float
    design_cost: float
    n_trajectories: int
    method: str
    fraction_reached_origin: Optional[float]
    fraction_exited: Optional[float]
    fraction_diverged: float
    worst_case: dict
    relative_difference: Optional[float]
    wall_time_s: float
    details: dict = field(default_factory=dict)
    #: Trajectories for plotting (not written to JSON): times (T,), states (T, N_plot, n_aug).
    sample_paths: tuple = field(default=(), repr=False)
    #: The initial states, their weights and each one's realised cost (not written to JSON).
    trajectories: tuple = field(default=(), repr=False)
    #: Stochastic problems under a feedback: each path's Σ e^{−γt}∂ₓV̂ᵀσΔW, a zero-mean control
    #: variate of its cost (:func:`~codesign.integrators.euler_maruyama`; not written to JSON).
    martingale: Optional[np.ndarray] = field(default=None, repr=False)
    #: With ``design_gradient``: each path's estimate of ∂_ρ of its cost (N, l; not written to JSON).
    design_gradient: Optional[np.ndarray] = field(default=None, repr=False)
    #: ... and its control variates: (features (N, q) of mean zero, the variance of their
    #: estimated means (q,)) (:mod:`codesign.control_variates`; not written to JSON).
    design_gradient_features: Optional[tuple] = field(default=None, repr=False)

    def to_dict(self) -> dict:
        d = asdict(self)
        d.pop("sample_paths")
        d.pop("trajectories")
        d.pop("martingale")
        d.pop("design_gradient")
        d.pop("design_gradient_features")
        d["J_sim_ci95"] = [float(v) for v in self.J_sim_ci95]
        return d

    def summary(self) -> str:
        lo, hi = self.J_sim_ci95
        lines = [f"J_sim = {self.J_sim:.6g}  (95% interval [{lo:.6g}, {hi:.6g}]), {self.n_trajectories} "
                 f"trajectories; {self.method}"]
        if self.J_predicted is not None:
            lines.append(f"J_predicted = {self.J_predicted:.6g}  (relative difference {self.relative_difference:+.3%})")
        if self.fraction_reached_origin is not None:
            lines.append(f"reached the origin: {self.fraction_reached_origin:.1%}")
        if self.fraction_exited is not None:
            lines.append(f"exited 𝕏: {self.fraction_exited:.1%}")
        if self.fraction_diverged:
            lines.append(f"diverged: {self.fraction_diverged:.1%}")
        sat = self.details.get("saturation")
        if sat:
            lines.append("inputs at their bounds: " + ", ".join(
                f"u{i + 1} {t:.1%} of the time, on {k:.0%} of the trajectories (largest |u|/bound {r:.3f})"
                for i, (t, k, r) in enumerate(zip(sat["fraction_of_time"], sat["fraction_of_trajectories"],
                                                  sat["max_ratio"]))))
        step = self.details.get("time_step")
        if step is not None:
            lo, hi = self.J_sim_ci95
            if step.get("significant"):
                lines.append(f"warning: the time step biases J_sim: at 2·dt = {2 * step['dt']:g} it moves by "
                             f"{step['J_at_2dt_minus_J']:+.4g} (± {step['standard_error']:.2g}), so J_sim is off by "
                             f"about {step['bias_estimate']:+.3g}, which the interval does not cover; lower dt")
            else:
                lines.append(f"the interval covers the Monte Carlo error only; the time step's bias, estimated "
                             f"at 2·dt, is within the noise (± {step.get('standard_error') or 0:.2g})")
        w = self.worst_case
        lines.append(f"worst case: cost {w['cost']:.6g} from x0 = {np.round(w['x0'], 4).tolist()}")
        tail = self.details.get("tail_max", 0.0)
        if tail and tail > 1e-6 * max(abs(self.integral_sim), 1e-300):
            lines.append(f"note: the cost after t = {self.details.get('t_final', 0):.4g} is V̂'s estimate (up to "
                         f"{tail:.3g} per trajectory), so J_sim and its interval inherit V̂'s error there; "
                         "a longer horizon leaves less of it")
        return "\n".join(lines)
