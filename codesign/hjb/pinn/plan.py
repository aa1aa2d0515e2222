"""Every choice of one PINN training run, resolved once from the solver's settings, the problem
and the first design: the formulation, precision and device, the network's input and output
scales and head, and which derivative pass runs. The :class:`~.trainer.Trainer` holds the
run's state; this plan does not change while it runs."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional

import numpy as np

from ...errors import SolverNotApplicableError
from ..lqr.riccati import lqr_of_linearisation
from ..lqr.sensitivity import cholesky_sensitivity, riccati_sensitivity
from .acceleration import (fused_gradient_applies, fused_kernel_applies, isotropic_diffusion, laplacian_pass,
                           use_compile)

__all__ = ["TrainingPlan", "plan_training", "lqr_value", "riccati_factor", "VALUE_SCALE_SEED"]

#: Seed of the samples of ω on which the LQR value's scale (the network's output scale) is taken.
VALUE_SCALE_SEED = 0


@dataclass(frozen=True)
class TrainingPlan:
    """What a training run decided before its first epoch.

    Attributes
    ----------
    formulation
        ``policy_iteration`` or ``residual`` (the solver's, or the problem's default).
    dtype, device
        torch's dtype and device of every tensor of the run.
    x_center, x_scale
        The centre and half-widths (n_aug,) of 𝕏 × Φ, the network's input scaling.
    rho_center, rho_scale
        ρ̃ = (ρ − ρ0)/s with s ≈ |ρ0| (at least a tenth of the half-width of the bounds): over
        bounds that span a decade, the explored window would otherwise be a sliver of the input,
        and the network's smoothness would flatten ∂V̂/∂ρ, which drives ρ.
    rho_floor
        The relative ρ step's floor near ρ_i = 0: 1% of the half-width of the bounds.
    lqr
        P of the LQR of the linearisation at ρ0, or None.
    value_scale
        The network's output scale: the mean of xᵀPx over ω, rounded to ``dtype``.
    output
        The network's head (``riccati``, ``quadratic``, ``softplus``, ``ball_bubble``, ``linear``).
    riccati
        The Riccati head's factor at ρ0 and the P it came from, where the head is ``riccati``.
    iso
        s² where σσᵀ = s² I is constant (one set of directions serves ∂V and ΔV), else None.
    laplacian
        The diffusion term's pass: ``none`` (deterministic), ``exact``, or an unbiased estimate
        (``sampled``: σ's columns sampled; ``hutchinson``: Rademacher probes).
    fused, fused_gradient, compiled
        The derivative pass: the fused CPU kernel for the pass along shared directions (the
        exact one, or sampled coordinate axes), the kernel's V̂ and ∂ₓV̂ for a deterministic
        residual, torch.compile.
    M_depends_on_x
        Whether the Dirichlet data M depends on the state (the bubble head adds it).
    """

    formulation: str
    dtype: Any
    device: Any
    x_center: np.ndarray
    x_scale: np.ndarray
    rho_center: np.ndarray
    rho_scale: np.ndarray
    rho_floor: np.ndarray
    lqr: Optional[np.ndarray]
    value_scale: float
    output: str
    riccati: Optional[tuple]
    iso: Optional[float]
    laplacian: str
    fused: bool
    fused_gradient: bool
    compiled: bool
    M_depends_on_x: bool

    @property
    def estimated(self) -> bool:
        """Whether the diffusion term is a random (unbiased) estimate, not the exact one."""
        return self.laplacian in ("sampled", "hutchinson")


def plan_training(solver, problem, rho0, epochs: int = 0) -> TrainingPlan:
    """The plan of a run of ``solver`` on ``problem`` from ``rho0`` for ``epochs`` epochs."""
    import casadi as ca
    import torch

    dtype = torch.float32 if solver.runtime.dtype == "float32" else torch.float64
    device = solver.torch_device()
    n = problem.n
    xc, xs = problem.aug_domain.center_and_half_widths()
    half = 0.5 * (problem.rho_upper - problem.rho_lower)
    rc = np.asarray(rho0, float)
    rs = np.minimum(half, np.maximum(np.abs(rc), 0.1 * half))
    lqr = lqr_value(problem, rho0)
    scale = 1.0
    if lqr is not None:
        Xs = problem.sample(np.random.default_rng(VALUE_SCALE_SEED), 512)[:, :n]
        scale = float(np.mean(np.abs(np.einsum("ni,ij,nj->n", Xs, lqr, Xs)))) or 1.0
    # rounded to the training dtype, so that the Riccati head's factor and the network's
    # value_scale buffer agree exactly
    scale = float(torch.tensor(scale, dtype=dtype))
    output, riccati = _head(problem, solver, rho0, np.asarray(xs, float)[:n], scale)
    n_layers = len(solver.network.hidden) + 1
    iso = isotropic_diffusion(problem)
    fusable = fused_kernel_applies(solver, problem, iso, device, n_layers)
    laplacian = laplacian_pass(solver, problem, fusable)
    return TrainingPlan(
        formulation=solver.resolved_formulation(problem), dtype=dtype, device=device, x_center=xc, x_scale=xs,
        rho_center=rc, rho_scale=rs, rho_floor=np.where(np.isfinite(half), np.maximum(0.01 * half, 1e-3), 1e-3),
        lqr=lqr, value_scale=scale, output=output, riccati=riccati, iso=iso, laplacian=laplacian, fused=fusable,
        fused_gradient=fused_gradient_applies(solver, problem, device, n_layers, output),
        # compiled: the derivative pass as one compiled graph (compiling the whole residual
        # measured no faster)
        compiled=use_compile(solver, problem, laplacian, fusable, device, epochs),
        M_depends_on_x=problem.terminal_cost is not None and bool(ca.depends_on(problem.symbolic.M,
                                                                                problem.symbolic.x)))


def _head(problem, solver, rho0, x_scale, value_scale):
    """The network's head and, for the Riccati head, its factor at ρ0 with the P it came from."""
    output = _output(problem, solver)
    if output not in ("auto", "riccati"):
        return output, None
    factor, P = riccati_factor(problem, rho0, x_scale, value_scale, guess=None)
    if factor is None and output == "riccati":
        raise SolverNotApplicableError(
            "pinn: output=riccati needs a stabilising LQR of the linearisation at x = 0 with P > 0 "
            f"at rho = {np.round(rho0, 8).tolist()}; use output=quadratic")
    return ("quadratic", None) if factor is None else ("riccati", (factor, P))


def _output(problem, solver) -> str:
    if solver.network.output != "auto":
        return solver.network.output
    if problem.is_regulator:
        # the Riccati head where the Hessian at 0 is the LQR's (deterministic, no φ), if P exists
        return "auto" if not problem.is_stochastic and not problem.p else "quadratic"
    from ...domains import Ball

    return "ball_bubble" if isinstance(problem.domain, Ball) else "softplus"


def lqr_value(problem, rho) -> Optional[np.ndarray]:
    """P of the LQR of the linearisation at 0 (at the mid-point of Φ), or None."""
    try:
        P = lqr_of_linearisation(problem, rho)
    except (np.linalg.LinAlgError, ValueError):
        return None
    return 0.5 * (P + P.T) if np.all(np.isfinite(P)) else None


def riccati_factor(problem, rho, x_scale, value_scale, guess=None):
    """((Lᵀ, ∂Lᵀ/∂ρ (l, n, n)), P): the Riccati head's factor at ρ in network coordinates
    (s·LLᵀ = D P D) and the Riccati solution P, Newton–Kleinman's next start; the factor is None
    where the linearisation has no stabilising LQR with P > 0 (:func:`riccati_sensitivity`),
    and P then the last one that was found (``guess``)."""
    try:
        P, dP = riccati_sensitivity(problem, np.asarray(rho, float), guess=guess)
    except (np.linalg.LinAlgError, ValueError):
        return None, guess
    D = x_scale
    try:
        L, dL = cholesky_sensitivity(D[:, None] * P * D / value_scale, D[:, None] * dP * D / value_scale)
    except (np.linalg.LinAlgError, ValueError):
        return None, P
    if not (np.all(np.isfinite(L)) and np.all(np.isfinite(dL))):
        return None, P
    return (L.T, dL.transpose(0, 2, 1)), P
