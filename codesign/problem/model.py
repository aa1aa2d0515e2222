"""The problem model: one definition of a co-design problem for every backend.

A co-design problem (paper eq. (9)) is

    min_ρ  J(ρ) = w_p J_p(ρ) + w_c ∫_𝕏 ω(x) V(ρ, x) dx

where V(ρ, ·) solves the HJB equation (paper eq. (6)) of the controlled SDE

    dX = (f(X; ρ) + g(X; ρ) U) dt + σ(X; ρ) dW,   X ∈ 𝕏,

with running cost L̂(x; ρ) + uᵀ R u, discount γ ≥ 0 and either Dirichlet data
V = M(x; ρ) on ∂𝕏 (exit-time problems) or V(ρ, 0) = 0 (deterministic regulators).
The weighting ω is uniform on 𝕏.

The functions f, g, σ, L̂, M and J_p are written once, per point, against the array
namespace ``be`` (see :mod:`codesign.backend`). :class:`Problem` turns them into
CasADi expressions (symbolic, exact Jacobians), float64 NumPy evaluations (compiled
CasADi functions) and batched torch evaluations (``torch.func.vmap``).

Uncertain model parameters φ (paper Remark 1) augment the state: the functions receive
``x = [x_1..x_n, φ_1..φ_p]``, dφ = 0, and ω becomes uniform on 𝕏 × Φ.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any, Callable, Optional

import numpy as np

from ..domains import Ball, Box
from ..errors import ProblemDefinitionError, UsageError
from .bounded import BoundedInputs
from .batched import batched_call
from .casadi_form import SymbolicProblem
from .validation import validate
from .lq import LinearQuadraticData, linear_quadratic_data, linear_quadratic_defects
from .sparse_input import times, transpose_times
from .torch_form import TorchProblem

__all__ = ["Problem", "UncertainParameter", "OMEGA_SAMPLES_SEED"]

#: Seed of the fixed samples of ω that stand in for its quadrature rule above 4 dimensions.
OMEGA_SAMPLES_SEED = 99

PointFunction = Callable[..., Any]


@dataclass(frozen=True)
class UncertainParameter:
    """An uncertain model parameter φ, uniform on [low, high] (paper Remark 1).

    Examples
    --------
    >>> from codesign import UncertainParameter
    >>> UncertainParameter("mass", 0.8, 1.2)
    UncertainParameter(name='mass', low=0.8, high=1.2)
    """

    name: str
    low: float
    high: float

    def __post_init__(self):
        if not (np.isfinite(self.low) and np.isfinite(self.high) and self.low < self.high):
            raise ProblemDefinitionError(
                f"uncertain parameter {self.name!r} needs finite low < high, got [{self.low}, {self.high}]"
            )


@dataclass(frozen=True, eq=False)
class Problem(BoundedInputs):
    """A control co-design problem, defined once for every backend.

    Parameters
    ----------
    name
        Used in messages and result files.
    n, m
        State and control dimensions.
    domain
        :class:`~codesign.domains.Box` or :class:`~codesign.domains.Ball`, of dimension n.
    drift, input_matrix
        ``f(x, rho, be) -> (n,)`` and ``g(x, rho, be) -> (n, m)``.
    state_cost
        ``L̂(x, rho, be) -> scalar``.
    control_weight
        R, (m, m), symmetric positive definite.
    rho0, rho_lower, rho_upper
        Initial design and its bounds, each of length l.
    diffusion
        ``σ(x, rho, be) -> (n, w)``; None for a deterministic problem.
    terminal_cost
        ``M(x, rho, be) -> scalar``, the Dirichlet data on ∂𝕏 of an exit-time problem.
        None means the regulator condition V(ρ, 0) = 0.
    discount
        γ ≥ 0.
    design_cost
        ``J_p(rho, be) -> scalar``; zero when None.
    w_p, w_c
        Weights of J_p and of ∫ωV.
    rho_names
        Names of the design parameters (default rho1, rho2, ...).
    uncertain
        Uncertain parameters φ appended to the state (paper Remark 1).
    exact_value
        ``V(x, rho, be) -> scalar`` where the exact value function is known.
    weighting
        ``h(x, be) -> scalar ≥ 0``: the density of ω relative to the uniform law on
        𝕏 × Φ, up to a constant (ω = h / E_uniform[h]). None means ω uniform.
    control_limit
        Bounds |u_i| ≤ a_i on the inputs: m positive finite numbers, or a point function
        ``u_max(rho, be) -> (m,)`` so that a design parameter can size the actuator. None
        (the default) leaves the input unbounded.
    saturation
        How a bounded input saturates (:mod:`codesign.problem.actuator`): ``"clip"`` (the
        default with a limit: the cost stays uᵀRu and u* is the clipped unconstrained
        minimiser) or ``"tanh"`` (the non-quadratic cost of Lyshevski and Abu-Khalaf & Lewis,
        u* = −a ⊙ tanh(R⁻¹gᵀ∂ₓV / (2a))). Both need a diagonal R.
    params
        The parameters the problem was built with (recorded in results).
    description
        One line, with the source.

    Examples
    --------
    The paper's planar example, written once for CasADi, NumPy and torch:

    >>> from codesign import Box, Problem
    >>> pb = Problem(
    ...     name="planar", n=2, m=1, domain=Box((-1, -1), (1, 1)),
    ...     drift=lambda x, rho, be: be.vector([-x[0]**3 - x[1], x[0] + x[1]]),
    ...     input_matrix=lambda x, rho, be: be.matrix([[0.0], [rho[0]]]),
    ...     state_cost=lambda x, rho, be: x[0]**2 + x[1]**2,
    ...     control_weight=[[1.0]], rho0=[1.0], rho_lower=[0.1], rho_upper=[10.0],
    ...     design_cost=lambda rho, be: be.abs(rho[0]), w_p=1.0, w_c=4.0)
    >>> pb.l, pb.is_regulator, pb.is_stochastic
    (1, True, False)
    """

    name: str
    n: int
    m: int
    domain: Box | Ball
    drift: PointFunction
    input_matrix: PointFunction
    state_cost: PointFunction
    control_weight: Any
    rho0: Any
    rho_lower: Any
    rho_upper: Any
    diffusion: Optional[PointFunction] = None
    terminal_cost: Optional[PointFunction] = None
    discount: float = 0.0
    design_cost: Optional[PointFunction] = None
    w_p: float = 1.0
    w_c: float = 1.0
    rho_names: Optional[tuple[str, ...]] = None
    uncertain: tuple[UncertainParameter, ...] = ()
    exact_value: Optional[PointFunction] = None
    weighting: Optional[PointFunction] = None
    control_limit: Any = None
    saturation: Optional[str] = None
    params: dict = field(default_factory=dict)
    description: str = ""

    # ------------------------------------------------------------------ validation
    def __post_init__(self):
        validate(self)

    # ------------------------------------------------------------------ structure
    @property
    def l(self) -> int:  # noqa: E743 - the paper's name for the design dimension
        """Number of design parameters."""
        return len(self.rho0)

    @property
    def p(self) -> int:
        """Number of uncertain parameters appended to the state."""
        return len(self.uncertain)

    @property
    def n_aug(self) -> int:
        """Dimension of the augmented state (x, φ)."""
        return self.n + self.p

    @property
    def noise_dim(self) -> int:
        return 0 if self.diffusion is None else int(self.symbolic.sigma.shape[1])

    @property
    def is_regulator(self) -> bool:
        """True for V(0) = 0, False for Dirichlet data on ∂𝕏."""
        return self.terminal_cost is None

    @property
    def is_stochastic(self) -> bool:
        return self.diffusion is not None

    @property
    def uncertain_midpoint(self) -> list[float]:
        """The mid-point of Φ (empty without uncertain parameters)."""
        return [0.5 * (u.low + u.high) for u in self.uncertain]

    @property
    def aug_domain(self) -> Box | Ball:
        """𝕏 × Φ, on which ω is uniform."""
        if not self.uncertain:
            return self.domain
        phi = Box(tuple(u.low for u in self.uncertain), tuple(u.high for u in self.uncertain))
        return self.domain.product(phi)

    def sample(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """Samples of ω on the augmented domain, shape (count, n_aug)."""
        return self.aug_domain.sample(rng, count)

    def weight_density(self, X) -> np.ndarray:
        """The unnormalised density h of ω relative to uniform at X (ones when ω is uniform), (N,)."""
        X = np.atleast_2d(np.asarray(X, float))
        if self.weighting is None:
            return np.ones(len(X))
        F = self.symbolic.weighting_function
        return np.asarray(F(X.T)).reshape(len(X))

    def omega_quadrature(self, order: Optional[int] = None) -> tuple[np.ndarray, np.ndarray]:
        """A quadrature rule for ω on 𝕏 × Φ: nodes (K, n_aug) and probability weights (K,).

        Tensor Gauss–Legendre (box) or the product cubature (ball) of the given order times
        the density h, normalised; exact for polynomial h·integrand up to that order. The
        default order is the highest that keeps K ≤ 2·10⁵ (box) or 10⁵ (ball). The one
        place an ω rule is built.
        """
        dom = self.aug_domain
        if order is None:
            k = dom.dim
            order = max(2, min(24, int(2e5 ** (1 / k)))) if isinstance(dom, Box) else max(2, min(16, int((1e5) ** (1 / k))))
        X, w = dom.quadrature(order)
        w = w * self.weight_density(X)
        return X, w / w.sum()

    @functools.cached_property
    def omega_rule(self) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`omega_quadrature` at its default order (cached)."""
        return self.omega_quadrature()

    def omega_points(self, max_rule_dim: int = 4, samples: int = 2**16) -> tuple[np.ndarray, np.ndarray]:
        """Fixed points and probability weights for ∫ω: :attr:`omega_rule` up to ``max_rule_dim``
        dimensions, else ``samples`` fixed samples of ω (seed :data:`OMEGA_SAMPLES_SEED`)."""
        if self.n_aug <= max_rule_dim:
            return self.omega_rule
        X = self.sample(np.random.default_rng(OMEGA_SAMPLES_SEED), samples)
        w = self.weight_density(X)
        return X, w / w.sum()

    def second_moment(self) -> np.ndarray:
        """E_ω[x xᵀ] of the physical state, (n, n): closed form for uniform ω, else :attr:`omega_rule`."""
        if self.weighting is None:
            return self.domain.second_moment()
        X, w = self.omega_rule
        x = X[:, : self.n]
        return np.einsum("k,ki,kj->ij", w, x, x)

    def clip_rho(self, rho) -> np.ndarray:
        return np.clip(np.asarray(rho, dtype=float), self.rho_lower, self.rho_upper)

    def check_rho(self, rho) -> np.ndarray:
        """Return ρ as a float array of length l, or raise a clear error."""
        try:
            r = np.atleast_1d(np.asarray(rho, dtype=float)).ravel()
        except (TypeError, ValueError):
            raise UsageError(f"problem {self.name!r}: rho must be numbers, got {rho!r}")
        if r.size != self.l:
            raise UsageError(f"problem {self.name!r}: rho needs {self.l} value(s) ({', '.join(self.rho_names)}), got {r.size}")
        if not np.all(np.isfinite(r)):
            raise UsageError(f"problem {self.name!r}: rho must be finite, got {r.tolist()}")
        return r

    def bounds_violations(self, rho) -> list[str]:
        """Each coordinate of the design ρ outside its bounds, as ``name = v not in [lo, hi]``."""
        return [f"{name} = {v:g} not in [{lo:g}, {hi:g}]" for name, v, lo, hi
                in zip(self.rho_names, np.asarray(rho, float), self.rho_lower, self.rho_upper) if not lo <= v <= hi]

    # ------------------------------------------------------------------ CasADi
    @functools.cached_property
    def symbolic(self) -> SymbolicProblem:
        """CasADi expressions of every function, with compiled float64 evaluators."""
        return SymbolicProblem(self)

    def evaluate(self, fname: str, X, rho) -> np.ndarray:
        """Evaluate a problem function in float64 on a batch.

        Parameters
        ----------
        fname
            One of drift, input_matrix, diffusion, state_cost, terminal_cost, exact_value.
        X
            (N, n_aug) states.
        rho
            (l,) shared design, or (N, l) one per point.

        Returns
        -------
        (N, n_aug) for drift, (N, n_aug, m) for input_matrix, (N, n_aug, w) for diffusion,
        (N,) for the scalar functions.
        """
        return self.symbolic.evaluate(fname, X, rho)

    # Named float64 evaluations on a batch X (N, n_aug) with ρ (l,) shared or (N, l) per point.
    def f(self, X, rho) -> np.ndarray:
        """The drift f, (N, n_aug) (zero rows for φ)."""
        return self.symbolic.evaluate("drift", X, rho)

    def g(self, X, rho) -> np.ndarray:
        """The input matrix g, (N, n_aug, m)."""
        return self.symbolic.evaluate("input_matrix", X, rho)

    def input_transpose_times(self, X, rho, v) -> np.ndarray:
        """g(x; ρ)ᵀ v at the rows of X, (N, m), for v (N, n_aug): by g's structural nonzeros where
        g is large and sparse (:mod:`codesign.problem.sparse_input`), never forming (N, n, m)."""
        v = np.asarray(v, float)
        pattern = self.symbolic.input_pattern
        if pattern is None:
            return np.einsum("nim,ni->nm", self.g(X, rho), v)
        values = self.symbolic.evaluate_function(self.symbolic.input_nonzeros_function, X, rho)
        return transpose_times(values.reshape(v.shape[0], -1), pattern[0], pattern[1], self.m, v)

    def input_times(self, X, rho, U) -> np.ndarray:
        """g(x; ρ) u at the rows of X, (N, n_aug), for U (N, m): by g's structural nonzeros where
        g is large and sparse, as :meth:`input_transpose_times`."""
        U = np.atleast_2d(np.asarray(U, float))
        pattern = self.symbolic.input_pattern
        if pattern is None:
            return np.einsum("nim,nm->ni", self.g(X, rho), U)
        values = self.symbolic.evaluate_function(self.symbolic.input_nonzeros_function, X, rho)
        out = times(values.reshape(U.shape[0], -1), pattern[0], pattern[1], self.n, U)
        return np.hstack([out, np.zeros((len(out), self.p))]) if self.p else out

    def sigma(self, X, rho) -> np.ndarray:
        """The diffusion σ, (N, n_aug, w)."""
        return self.symbolic.evaluate("diffusion", X, rho)

    def L(self, X, rho) -> np.ndarray:
        """The state cost L̂, (N,)."""
        return self.symbolic.evaluate("state_cost", X, rho)

    def M(self, X, rho) -> np.ndarray:
        """The Dirichlet data M on ∂𝕏, (N,)."""
        return self.symbolic.evaluate("terminal_cost", X, rho)

    def dM_drho(self, X, rho) -> np.ndarray:
        """∂M/∂ρ, (N, l)."""
        return self.symbolic.evaluate("terminal_cost_drho", X, rho)

    def hamiltonian_drho(self, X, rho, dV, U) -> np.ndarray:
        """∂_ρ[L̂ + ∂ₓVᵀ(f + g u)] with ∂ₓV = ``dV`` (N, n) and u = ``U`` (N, m) held fixed, (N, l).

        With bounded inputs, ∂_ρ[L̂ + ∂ₓVᵀf + min_u (W(u) + uᵀgᵀ∂ₓV)] at ∂ₓV held fixed, which
        also carries the limit's ρ-dependence (the envelope theorem with a ρ-dependent bound); ``U``
        is then not used."""
        s = self.symbolic
        X = np.atleast_2d(np.asarray(X, float))
        R = np.asarray(rho, float).ravel()
        args = [X[:, : self.n], X[:, self.n:], R] if self.p else [X, R]
        if self.actuator is not None:  # ∂_ρ of min_u H at ∂ₓV held fixed: the bound's own ρ-dependence too
            F, args = s.bounded_hamiltonian_drho_function, args + [dV]
        else:
            F, args = s.hamiltonian_drho_function, args + [dV, U]
        return batched_call(F, args, len(X))[0].reshape(len(X), self.l)

    def V_exact(self, X, rho) -> np.ndarray:
        """The exact value function, where the problem gives one, (N,)."""
        return self.symbolic.evaluate("exact_value", X, rho)

    def dV_exact(self, X, rho) -> np.ndarray:
        """∂ₓ of the exact value function, (N, n_aug)."""
        X = np.atleast_2d(np.asarray(X, float))
        F = self.symbolic.exact_gradient_function
        return batched_call(F, [X, np.asarray(rho, float).ravel()], len(X))[0].reshape(len(X), -1)

    def d2V_exact(self, X, rho) -> np.ndarray:
        """∂²ₓ of the exact value function, (N, n_aug, n_aug)."""
        X = np.atleast_2d(np.asarray(X, float))
        F = self.symbolic.exact_hessian_function
        return batched_call(F, [X, np.asarray(rho, float).ravel()], len(X))[0]

    def feedback(self, X, rho, dV) -> np.ndarray:
        """The minimising control u* = −½ R⁻¹ g(x; ρ)ᵀ ∂ₓV, (N, m) (paper eq. (16)).

        ``dV`` is ∂ₓV at X, (N, n_aug). The one place the feedback law is written.
        """
        gTdV = self.input_transpose_times(X, rho, dV)
        if self.actuator is not None:  # saturated: clip or tanh (codesign.problem.actuator)
            return self.actuator.law(gTdV, self._limit_rows(rho, len(gTdV)))
        return -0.5 * gTdV @ np.linalg.inv(self.control_weight).T

    def evaluate_design_cost(self, rho) -> float:
        """J_p(ρ)."""
        return float(self.symbolic.design_cost_function(np.asarray(rho, float)))

    def objective(self, rho, integral_V: float) -> float:
        """J(ρ) = w_p J_p(ρ) + w_c ∫ωV (paper eq. (9))."""
        return self.w_p * self.evaluate_design_cost(rho) + self.w_c * integral_V

    def objective_gradient(self, rho, grad_integral_V) -> np.ndarray:
        """dJ/dρ from d∫ωV/dρ."""
        dJp = np.asarray(self.symbolic.design_cost_gradient_function(np.asarray(rho, float))).ravel()
        return self.w_p * dJp + self.w_c * np.asarray(grad_integral_V, float)

    # ------------------------------------------------------------------ torch
    def torch(self, dtype=None, device="cpu") -> TorchProblem:
        """Batched torch evaluators (autograd-ready) for this problem."""
        return TorchProblem(self, dtype=dtype, device=device)

    # ------------------------------------------------------------------ LQ structure
    @functools.cached_property
    def linear_quadratic_defects(self) -> tuple[str, ...]:
        """Why the problem is not linear-quadratic (f = A(ρ)x, g and σ free of x, L̂ = xᵀQx + q0); empty when it is."""
        return linear_quadratic_defects(self)

    @property
    def is_linear_quadratic(self) -> bool:
        return not self.linear_quadratic_defects

    def linear_quadratic_data(self, rho, phi=None) -> LinearQuadraticData:
        """A, B, Q, q0, σσᵀ at x = 0 and their ρ-derivatives: exact for an LQ problem, else the linearisation."""
        return linear_quadratic_data(self, rho, phi)

