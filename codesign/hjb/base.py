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
import dataclasses
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..problem import Problem
from ..vocabulary import SOLVED, HistoryRecord, InnerStatus, Status

__all__ = ["HJBSolver", "TorchValueFunction", "AlgebraicSolver", "JournalledSolver", "JointTrainingSolver", "NoisySolver",
           "RefiningSolver", "JointTrainingOutcome",
           "HJBSolution", "SimultaneousNLP", "ValueFunction", "hjb_residual", "exact_value_errors",
           "residual_samples", "residual_sample_count", "RESIDUAL_SAMPLES_SEED", "ERROR_SAMPLES_SEED"]

#: Seed of the fixed samples of ω on which every solver's RMS HJB residual is reported.
RESIDUAL_SAMPLES_SEED = 12345
#: Seed of the fixed samples of ω on which V and u are compared with a reference.
ERROR_SAMPLES_SEED = 2024


class ValueFunction(abc.ABC):
    """An approximation of V(ρ, ·) at one fixed design, evaluated on batches of shape (N, n_aug).

    Examples
    --------
    >>> import codesign, numpy as np
    >>> problem, _ = codesign.load_problem("planar")
    >>> V = codesign.GalerkinSolver(degree=4).solve(problem, np.array([2.0])).value_function
    >>> X = np.array([[0.0, 0.0], [0.5, 0.5]])
    >>> np.round(V.value(X), 4).tolist(), V.gradient(X).shape
    ([0.0, 0.4653], (2, 2))
    """

    @abc.abstractmethod
    def value(self, X: np.ndarray) -> np.ndarray:
        """V at X, shape (N,)."""

    @abc.abstractmethod
    def gradient(self, X: np.ndarray) -> np.ndarray:
        """∂ₓV at X, shape (N, n_aug)."""

    @abc.abstractmethod
    def hessian(self, X: np.ndarray) -> np.ndarray:
        """∂²ₓV at X, shape (N, n_aug, n_aug)."""

    def diffusion_term(self, X: np.ndarray, sigma: np.ndarray) -> np.ndarray:
        """tr(σσᵀ ∂²ₓV) at X, shape (N,), for σ (N, n_aug, w); by default from :meth:`hessian`,
        the product batched through BLAS (einsum's own loop over n²w terms per point took 20 s
        at n = 200)."""
        return np.sum(sigma * np.matmul(self.hessian(X), sigma), axis=(1, 2))

    @abc.abstractmethod
    def to_dict(self) -> dict:
        """A JSON-serialisable description, enough to rebuild the function."""

    #: The files :meth:`save` writes into a result folder (their digests go into result.json).
    files: tuple = ()

    def symbolic(self, x):
        """V at this design as a CasADi expression of the (n_aug,) column ``x`` (an SX), for the
        export of the controller (:mod:`codesign.export`). A value function without such a form
        raises NotImplementedError with the reason."""
        raise NotImplementedError(f"a {type(self).__name__} has no symbolic form")

    def save(self, out_dir) -> None:
        """Write what :meth:`to_dict` does not hold (a network's weights) into ``out_dir``; most write nothing."""


class TorchValueFunction(ValueFunction):
    """A value function that is also a differentiable torch expression (a trained network):
    closed-loop simulation evaluates its feedback in one batched torch call."""

    @abc.abstractmethod
    def torch_value(self, rho, x):
        """V̂(ρ, x) as a torch expression (float64), x of shape (N, n_aug)."""

    def torch_gradient(self, rho, x):
        """∂ₓV̂(ρ, x) (N, n_aug) as a tensor without a graph; by default autograd of :meth:`torch_value`."""
        import torch

        x = x.detach().requires_grad_(True)
        with torch.enable_grad():
            return torch.autograd.grad(self.torch_value(rho, x).sum(), x)[0]


def hjb_residual(problem: Problem, rho, V: ValueFunction, X: np.ndarray) -> np.ndarray:
    """Pointwise residual of the HJB equation with the minimising control substituted.

    F(x) = ½ tr(σσᵀ ∂²V) + fᵀ∂V − ¼ ∂Vᵀ g R⁻¹ gᵀ ∂V + L̂ − γV, shape (N,); with bounded inputs
    the control term is the actuator's min_u W(u) + uᵀgᵀ∂V.
    """
    return sum(hjb_terms(problem, rho, V, X))


def hjb_terms(problem: Problem, rho, V: ValueFunction, X: np.ndarray) -> list:
    """The HJB's terms at X, each shape (N,): fᵀ∂V, the control term, L̂, and (where present)
    −γV and ½ tr(σσᵀ ∂²V). Their sum is :func:`hjb_residual`; the sum of their magnitudes is
    the scale against which a residual is small (:func:`relative_hjb_residual`)."""
    rho = np.asarray(rho, float)
    dV = V.gradient(X)
    f = problem.f(X, rho)
    gTdV = problem.input_transpose_times(X, rho, dV)
    if problem.is_bounded:  # min_u over the admissible inputs (codesign.problem.actuator)
        control = problem.hamiltonian_min(gTdV, rho)
    else:
        Rinv = np.linalg.inv(problem.control_weight)
        control = -0.25 * np.einsum("nm,mk,nk->n", gTdV, Rinv, gTdV)
    terms = [np.einsum("ni,ni->n", f, dV), control, problem.L(X, rho)]
    if problem.discount:
        terms.append(-problem.discount * V.value(X))
    if problem.is_stochastic:
        terms.append(0.5 * V.diffusion_term(X, problem.sigma(X, rho)))
    return terms


def relative_hjb_residual(problem: Problem, rho, V: ValueFunction, X: np.ndarray) -> float:
    """RMS of the HJB residual over the RMS of the sum of its terms' magnitudes at X: 0 for an
    exact V, about 1 for a V that solves nothing (a spurious root of projected equations)."""
    return hjb_residual_norms(problem, rho, V, X)[1]


def hjb_residual_norms(problem: Problem, rho, V: ValueFunction, X: np.ndarray) -> tuple[float, float]:
    """(RMS of :func:`hjb_residual`, :func:`relative_hjb_residual`) at X, from one evaluation of the terms."""
    terms = hjb_terms(problem, rho, V, X)
    scale = float(np.sqrt(np.mean(sum(np.abs(t) for t in terms) ** 2)))
    res = float(np.sqrt(np.mean(sum(terms) ** 2)))
    return res, (res / scale if scale > 0 else (0.0 if res == 0 else float("inf")))


@dataclass(frozen=True, eq=False, kw_only=True)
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
    status, message
        What became of the solve (:class:`~codesign.vocabulary.InnerStatus`) and why, in
        words. :attr:`success` is derived from it.
    exact
        True when V is exact up to round-off (a closed form), False for approximations.
    solver
        The solver's registry name.
    nit
        Iterations of the inner solve.
    info
        Solver-specific diagnostics (JSON-serialisable).

    Examples
    --------
    >>> import codesign, numpy as np
    >>> problem, _ = codesign.load_problem("planar")
    >>> sol = codesign.GalerkinSolver(degree=4).solve(problem, np.array([2.0]))
    >>> sol.status == "converged", round(sol.integral_V, 4)
    (True, 0.628)
    """

    problem: Problem
    rho: np.ndarray
    integral_V: float
    grad_integral_V: np.ndarray
    value_function: Optional[ValueFunction]
    residual: float
    status: InnerStatus
    message: str
    exact: bool = False
    solver: str
    nit: int = 0
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        # Never a NaN success: a solve that claims success with a non-finite ∫ωV or
        # gradient is turned into a failure here, whichever solver built it. (The residual may be
        # NaN by design: an open-loop solve has no V(x) to take it of; solvers that have one check it.)
        object.__setattr__(self, "status", InnerStatus(self.status))
        if not self.success:
            return
        bad = [name for name, v in (("∫ωV", self.integral_V), ("d∫ωV/dρ", self.grad_integral_V))
               if not np.all(np.isfinite(np.asarray(v, float)))]
        if bad:
            object.__setattr__(self, "status", InnerStatus.FAILED)
            object.__setattr__(self, "message", f"{self.message}; but {' and '.join(bad)} is non-finite: the "
                               "problem's functions are probably not finite somewhere on the domain, so this is "
                               "not a solution")

    @classmethod
    def failed(cls, problem: Problem, rho, status: InnerStatus, message: str, solver: str, *, nit: int = 0,
               info: Optional[dict] = None) -> "HJBSolution":
        """A solve that found no solution: ∫ωV, its gradient and the residual NaN, no value function."""
        return cls(problem=problem, rho=np.asarray(rho, float), integral_V=float("nan"),
                   grad_integral_V=np.full(problem.l, np.nan), value_function=None, residual=float("nan"),
                   status=status, message=message, solver=solver, nit=nit, info=dict(info or {}))

    def rejected(self, status: InnerStatus, message: str, solver: Optional[str] = None) -> "HJBSolution":
        """This solve's numbers kept, but not a solution: ``status`` says why (e.g. a root of the
        equations that does not stabilise the plant)."""
        return dataclasses.replace(self, status=InnerStatus(status), message=message, solver=solver or self.solver)

    @property
    def success(self) -> bool:
        """Whether the solve found its solution (its status is one of :data:`~codesign.vocabulary.SOLVED`)."""
        return self.status in SOLVED

    @property
    def reported_grad_J(self) -> np.ndarray:
        """dJ/dρ where the solve succeeded, NaN where it did not (never a gradient of a failed solve)."""
        return self.grad_J if self.success else np.full(self.problem.l, np.nan)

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
        return self.problem.feedback(X, self.rho, self.value_gradient(X))

    def residual_at(self, X) -> np.ndarray:
        """The HJB residual of V̂ at the states X (N, n_aug), shape (N,): zero for the exact V
        (:func:`hjb_residual`)."""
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

    Concrete solvers are final frozen dataclasses whose fields are the solver's settings.
    What only some solvers can do is declared by the abstract classes below, which the
    outer loop tests with ``isinstance``: :class:`AlgebraicSolver` (the simultaneous
    strategy as one NLP), :class:`JointTrainingSolver` (Algorithm 1) and
    :class:`JournalledSolver` (a nested run that can be resumed).
    """

    #: The registry name used on the command line.
    name: str = ""

    @abc.abstractmethod
    def check_applicable(self, problem: Problem) -> None:
        """Raise :class:`~codesign.errors.SolverNotApplicableError` if the problem is outside the solver's class."""

    @abc.abstractmethod
    def solve(self, problem: Problem, rho, warm_start: Optional[HJBSolution] = None) -> HJBSolution:
        """Solve the HJB at the design ρ; ``warm_start`` is a previous solution."""

    def nested_ipopt_options(self) -> dict:
        """IPOPT options that suit this solver's accuracy in the nested strategy."""
        return {}


class AlgebraicSolver(HJBSolver):
    """A solver whose equations are algebraic in its unknowns z: the simultaneous strategy is one NLP in (ρ, z)."""

    @abc.abstractmethod
    def simultaneous_formulation(self, problem: Problem, rho0) -> SimultaneousNLP:
        """The NLP pieces for the simultaneous strategy (see :mod:`codesign.outer.simultaneous`)."""


class JournalledSolver(HJBSolver):
    """A solver whose inner solves are long enough to journal: a nested run keeps each trained
    solution on disk and can be resumed (:class:`~codesign.outer.callback.InnerSolveCallback`)."""

    @abc.abstractmethod
    def fingerprint(self, problem: Problem, rho0) -> dict:
        """What a journal or checkpoint must match to be resumed (options, problem)."""

    @abc.abstractmethod
    def save_journalled(self, solution: HJBSolution, folder) -> None:
        """Write an inner solution's value function into ``folder``."""

    @abc.abstractmethod
    def load_journalled(self, folder, problem: Problem) -> ValueFunction:
        """Read back what :meth:`save_journalled` wrote."""


@dataclass(frozen=True, eq=False)
class JointTrainingOutcome:
    """What a joint training run (Algorithm 1) reached, in NumPy: the outer loop makes the
    :class:`~codesign.outer.result.CoDesignResult` of it.

    Attributes
    ----------
    rho
        The design at the end, (l,).
    solution
        The inner solution there (None where training diverged).
    status, message
        :attr:`RunStatus.SUCCESS`, :attr:`RunStatus.INTERRUPTED`, :attr:`RunStatus.DIVERGED` or the
        solution's own failure status, with a human message.
    epochs
        Epochs run (the epoch of divergence, where it diverged).
    history
        One record per ``history_stride`` epochs.
    wall_time
        Seconds, summed over resumed segments.
    extra
        Fields for ``result.json`` (accuracy diagnostics, the resumed epoch).
    """

    rho: np.ndarray
    solution: Optional[HJBSolution]
    status: Status
    message: str
    epochs: int
    history: tuple[HistoryRecord, ...]
    wall_time: float
    extra: dict = field(default_factory=dict)


class NoisySolver(HJBSolver):
    """An inner solver whose ∫ωV differs from solve to solve at the same design by training
    noise (a trained network): the nested strategy measures that noise at its start and
    stops IPOPT where further steps are below it (:func:`codesign.outer.nested.solve_nested`)."""


class JointTrainingSolver(HJBSolver):
    """A solver that trains V̂(ρ, ·) and ρ together (the paper's Algorithm 1) instead of an NLP."""

    @abc.abstractmethod
    def train_jointly(self, problem: Problem, rho0, checkpoint=None, resume: bool = False) -> JointTrainingOutcome:
        """Run Algorithm 1 from ρ0; with ``checkpoint`` a file for the training state, and
        ``resume`` to continue from it."""

    @abc.abstractmethod
    def solution_at(self, solution: HJBSolution, rho) -> HJBSolution:
        """The trained V̂(ρ', ·) of ``solution`` at another design ρ' (V̂ is parametric in ρ),
        with its ∫ωV̂, gradient and residual there (:mod:`codesign.outer.polish`)."""


class RefiningSolver(HJBSolver):
    """A solver whose solution can be refined at its design once the outer loop has settled it
    (the PINN: its L-BFGS finish, at the design Algorithm 1 and the polish chose)."""

    @abc.abstractmethod
    def refined(self, solution: HJBSolution) -> HJBSolution:
        """``solution`` refined at its own design, its info recording what was done, or
        ``solution`` itself where there is nothing to do."""


#: The residual's samples hold at most about this many entries of g, σ and ∂²V together:
#: at n = 200 with 200 noise channels, 1024 points were 1.2 GB of dense arrays and 35 s
#: of an ``evaluate`` (DM conversion and an n²w product per point), 64 points take 2 s.
RESIDUAL_ENTRIES = 4e6


def residual_sample_count(problem: Problem, count: int = 1024) -> int:
    """``count``, or fewer (at least 64) where the problem's matrices per point are large."""
    n = problem.n_aug
    per_point = n * (problem.m + (problem.noise_dim + n if problem.is_stochastic else 0) + 2)
    return int(min(count, max(64, RESIDUAL_ENTRIES // per_point)))


def residual_samples(problem: Problem, count: int = 1024, seed: int = RESIDUAL_SAMPLES_SEED) -> np.ndarray:
    """Fixed samples of ω on which residuals are reported, the same for every solver: ``count``
    of them, fewer (at least 64) where the problem's matrices per point are large."""
    return problem.sample(np.random.default_rng(seed), residual_sample_count(problem, count))


def exact_value_errors(problem: Problem, rho, V: ValueFunction, count: int = 4096) -> dict:
    """Relative L² errors of V and of its feedback against the problem's exact value function
    (``exact_value``), on fixed samples of ω: ``value_rel_l2_error`` and ``control_rel_l2_error``.
    Empty for a problem without an exact value."""
    if problem.exact_value is None:
        return {}
    rho = np.asarray(rho, float)
    X = problem.sample(np.random.default_rng(ERROR_SAMPLES_SEED), count)
    Ve = problem.V_exact(X, rho)
    ue = problem.feedback(X, rho, problem.dV_exact(X, rho))
    uh = problem.feedback(X, rho, V.gradient(X))
    return {"value_rel_l2_error": float(np.linalg.norm(V.value(X) - Ve) / np.linalg.norm(Ve)),
            "control_rel_l2_error": float(np.linalg.norm(uh - ue) / max(np.linalg.norm(ue), 1e-300))}
