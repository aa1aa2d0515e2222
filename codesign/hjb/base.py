"""The inner-solver interface and the solution type.

An inner solver answers one question: given a problem and a design ρ, what is the
value function V(ρ, ·) of the HJB equation (paper eq. (6)),

    inf_u { ½ tr(σσᵀ ∂²ₓV) + (f + g u)ᵀ ∂ₓV + L̂ + uᵀRu − γV } = 0   in 𝕏,

with V = M on ∂𝕏 or V(0) = 0, together with ∫ωV, its gradient in ρ and a residual
measure. The optimal feedback is u* = −½ R⁻¹ gᵀ ∂ₓV (paper eq. (16)).

NumPy float64 crosses this boundary; tensors stay inside the torch solver.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..problem import Problem

__all__ = ["HJBSolver", "HJBSolution", "SimultaneousNLP", "ValueFunction", "hjb_residual"]


class ValueFunction(abc.ABC):
    """An approximation of V(ρ, ·) at one fixed design, evaluated on batches of shape (N, n_aug)."""

    @abc.abstractmethod
    def value(self, X: np.ndarray) -> np.ndarray:
        """V at X, shape (N,)."""

    @abc.abstractmethod
    def gradient(self, X: np.ndarray) -> np.ndarray:
        """∂ₓV at X, shape (N, n_aug)."""

    @abc.abstractmethod
    def hessian(self, X: np.ndarray) -> np.ndarray:
        """∂²ₓV at X, shape (N, n_aug, n_aug)."""

    @abc.abstractmethod
    def to_dict(self) -> dict:
        """A JSON-serialisable description, enough to rebuild the function."""


def hjb_residual(problem: Problem, rho, V: ValueFunction, X: np.ndarray) -> np.ndarray:
    """Pointwise residual of the HJB equation with the minimising control substituted.

    F(x) = ½ tr(σσᵀ ∂²V) + fᵀ∂V − ¼ ∂Vᵀ g R⁻¹ gᵀ ∂V + L̂ − γV, shape (N,).
    """
    rho = np.asarray(rho, float)
    dV = V.gradient(X)
    f = problem.evaluate("drift", X, rho)
    g = problem.evaluate("input_matrix", X, rho)
    gTdV = np.einsum("nim,ni->nm", g, dV)
    Rinv = np.linalg.inv(problem.control_weight)
    F = (np.einsum("ni,ni->n", f, dV) - 0.25 * np.einsum("nm,mk,nk->n", gTdV, Rinv, gTdV)
         + problem.evaluate("state_cost", X, rho))
    if problem.discount:
        F = F - problem.discount * V.value(X)
    if problem.is_stochastic:
        s = problem.evaluate("diffusion", X, rho)
        F = F + 0.5 * np.einsum("niw,njw,nij->n", s, s, V.hessian(X))
    return F


@dataclass(frozen=True, eq=False)
class HJBSolution:
    """The solution of the HJB equation at one design ρ.

    Attributes
    ----------
    problem
        The problem solved.
    rho
        The design, shape (l,).
    integral_V
        ∫ω V(ρ, x) dx.
    grad_integral_V
        d/dρ ∫ωV, shape (l,).
    value_function
        V(ρ, ·), with its gradient and Hessian in x.
    residual
        Root mean square of the HJB residual :func:`hjb_residual` over samples of ω:
        an honest error measure for every solver.
    success, status, message
        Whether the solve met its own accuracy target, a short status word and a
        human-readable message.
    exact
        True when V is exact up to round-off (a closed form), False for approximations.
    solver
        The solver's registry name.
    nit
        Iterations of the inner solve.
    info
        Solver-specific diagnostics (JSON-serialisable).
    """

    problem: Problem
    rho: np.ndarray
    integral_V: float
    grad_integral_V: np.ndarray
    value_function: Optional[ValueFunction]
    residual: float
    success: bool
    status: str
    message: str
    exact: bool
    solver: str
    nit: int = 0
    info: dict = field(default_factory=dict)

    @property
    def J(self) -> float:
        """J(ρ) = w_p J_p(ρ) + w_c ∫ωV (paper eq. (9))."""
        return self.problem.objective(self.rho, self.integral_V)

    @property
    def grad_J(self) -> np.ndarray:
        return self.problem.objective_gradient(self.rho, self.grad_integral_V)

    def value(self, X) -> np.ndarray:
        return self.value_function.value(np.atleast_2d(X))

    def value_gradient(self, X) -> np.ndarray:
        return self.value_function.gradient(np.atleast_2d(X))

    def policy(self, X) -> np.ndarray:
        """u*(x) = −½ R⁻¹ g(x; ρ)ᵀ ∂ₓV(ρ, x), shape (N, m) (paper eq. (16))."""
        X = np.atleast_2d(X)
        g = self.problem.evaluate("input_matrix", X, self.rho)
        gTdV = np.einsum("nim,ni->nm", g, self.value_gradient(X))
        return -0.5 * gTdV @ np.linalg.inv(self.problem.control_weight).T

    def residual_at(self, X) -> np.ndarray:
        return hjb_residual(self.problem, self.rho, self.value_function, np.atleast_2d(X))


@dataclass(frozen=True, eq=False)
class SimultaneousNLP:
    """The algebraic form of a solver's equations, for the simultaneous strategy.

    IPOPT solves  min_{ρ, z}  w_p J_p(ρ) + w_c I(ρ, z)  s.t.  h(ρ, z) = 0, bounds,
    where z are the solver's unknowns (Riccati matrix, Galerkin coefficients).

    Attributes
    ----------
    rho, z
        CasADi symbols: SX with ``rho`` the problem's ``symbolic.rho``, or MX (then J_p
        is applied to ``rho`` through its compiled function).
    constraints
        h(ρ, z), SX column.
    integral_V
        I(ρ, z) = ∫ωV, SX scalar.
    z0
        Starting values of z (at ρ0), which select the wanted branch of solutions.
    finish
        ``finish(rho, z) -> HJBSolution``: the solution at the optimum, which also
        checks that the branch reached is the right one (for example stabilising).
    """

    rho: object
    z: object
    constraints: object
    integral_V: object
    z0: np.ndarray
    finish: object
    z_lower: Optional[np.ndarray] = None
    z_upper: Optional[np.ndarray] = None
    #: Optional SX column q(ρ, z) ≥ 0 that excludes unwanted branches.
    inequalities: object = None
    #: IPOPT options that this formulation needs (the caller's options override them).
    ipopt_options: dict = field(default_factory=dict)


class HJBSolver(abc.ABC):
    """An inner solver: configured at construction, then asked for V at one ρ at a time.

    Subclasses are frozen dataclasses whose fields are the solver's settings.
    """

    #: The registry name used on the command line.
    name: str = ""

    @abc.abstractmethod
    def check_applicable(self, problem: Problem) -> None:
        """Raise :class:`~codesign.errors.SolverNotApplicableError` if the problem is outside the solver's class."""

    @abc.abstractmethod
    def solve(self, problem: Problem, rho, warm_start: Optional[HJBSolution] = None) -> HJBSolution:
        """Solve the HJB equation at the design ρ; ``warm_start`` is a previous solution."""

    def nested_ipopt_options(self) -> dict:
        """IPOPT options that suit this solver's accuracy in the nested strategy."""
        return {}

    def simultaneous_formulation(self, problem: Problem, rho0) -> Optional[SimultaneousNLP]:
        """The NLP pieces for the simultaneous strategy (see :mod:`codesign.outer.simultaneous`).

        Solvers that have no algebraic form of their equations return None.
        """
        return None


def residual_samples(problem: Problem, count: int = 1024, seed: int = 12345) -> np.ndarray:
    """Fixed samples of ω on which residuals are reported, the same for every solver."""
    return problem.sample(np.random.default_rng(seed), count)
