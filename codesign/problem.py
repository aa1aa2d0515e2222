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

import casadi as ca
import numpy as np

from .backend import CasadiOps, TorchOps
from .domains import Ball, Box
from .errors import ProblemDefinitionError

__all__ = ["Problem", "UncertainParameter", "LinearQuadraticData", "linear_quadratic"]

PointFunction = Callable[..., Any]


@dataclass(frozen=True)
class UncertainParameter:
    """An uncertain model parameter φ, uniform on [low, high] (paper Remark 1)."""

    name: str
    low: float
    high: float

    def __post_init__(self):
        if not (np.isfinite(self.low) and np.isfinite(self.high) and self.low < self.high):
            raise ProblemDefinitionError(
                f"uncertain parameter {self.name!r} needs finite low < high, got [{self.low}, {self.high}]"
            )


@dataclass(frozen=True)
class LinearQuadraticData:
    """Linear-quadratic data at one (ρ, φ) and their derivatives in ρ.

    The dynamics are dX = (A X + B U) dt + σ dW and the running cost is
    xᵀQx + q0 + uᵀRu. ``Sigma`` is σσᵀ. Each ``d*`` array has a trailing axis of
    length l: ``dA[..., i] = ∂A/∂ρ_i``.
    """

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    q0: float
    Sigma: np.ndarray
    dA: np.ndarray
    dB: np.ndarray
    dQ: np.ndarray
    dq0: np.ndarray
    dSigma: np.ndarray


def _tuple(values, what, problem_name) -> tuple[float, ...]:
    try:
        arr = np.atleast_1d(np.asarray(values, dtype=float))
    except (TypeError, ValueError):
        raise ProblemDefinitionError(f"problem {problem_name!r}: {what} must be a list of numbers, got {values!r}")
    if arr.ndim != 1:
        raise ProblemDefinitionError(f"problem {problem_name!r}: {what} must be 1-D, got shape {arr.shape}")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True, eq=False)
class Problem:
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
    params
        The parameters the problem was built with (recorded in results).
    description
        One line, with the source.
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
    params: dict = field(default_factory=dict)
    description: str = ""

    # ------------------------------------------------------------------ validation
    def __post_init__(self):
        name = self.name
        err = lambda msg: ProblemDefinitionError(f"problem {name!r}: {msg}")  # noqa: E731
        for attr in ("n", "m"):
            v = getattr(self, attr)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
                raise err(f"{attr} must be a positive integer, got {v!r}")
        if not isinstance(self.domain, (Box, Ball)):
            raise err(f"domain must be a codesign.Box or codesign.Ball, got {type(self.domain).__name__}")
        if self.domain.dim != self.n:
            raise err(f"the domain has dimension {self.domain.dim} but the state has n = {self.n}")
        for attr in ("drift", "input_matrix", "state_cost"):
            if not callable(getattr(self, attr)):
                raise err(f"{attr} must be a function (x, rho, be) -> array; got {getattr(self, attr)!r}")
        for attr in ("diffusion", "terminal_cost", "design_cost", "exact_value", "weighting"):
            v = getattr(self, attr)
            if v is not None and not callable(v):
                raise err(f"{attr} must be a function or None; got {v!r}")

        try:
            R = np.atleast_2d(np.asarray(self.control_weight, dtype=float))
        except (TypeError, ValueError):
            raise err(f"control_weight must be an (m, m) matrix of numbers, got {self.control_weight!r}")
        if R.shape != (self.m, self.m):
            raise err(f"control_weight must have shape (m, m) = ({self.m}, {self.m}), got {R.shape}")
        if not np.all(np.isfinite(R)) or not np.allclose(R, R.T):
            raise err("control_weight R must be finite and symmetric")
        eig = np.linalg.eigvalsh(R)
        if eig.min() <= 0:
            raise err(f"control_weight R must be positive definite; its eigenvalues are {np.round(eig, 6).tolist()}")
        object.__setattr__(self, "control_weight", R)

        rho0 = _tuple(self.rho0, "rho0", name)
        lo = _tuple(self.rho_lower, "rho_lower", name)
        hi = _tuple(self.rho_upper, "rho_upper", name)
        if not (len(rho0) == len(lo) == len(hi)) or len(rho0) == 0:
            raise err(f"rho0, rho_lower and rho_upper must have the same length ≥ 1, got {len(rho0)}, {len(lo)}, {len(hi)}")
        for i, (a, r, b) in enumerate(zip(lo, rho0, hi)):
            if not a < b:
                raise err(f"design parameter {i} needs rho_lower < rho_upper, got {a} and {b}")
            if not a <= r <= b:
                raise err(f"rho0[{i}] = {r} lies outside its bounds [{a}, {b}]; choose a start inside them")
        object.__setattr__(self, "rho0", np.array(rho0))
        object.__setattr__(self, "rho_lower", np.array(lo))
        object.__setattr__(self, "rho_upper", np.array(hi))
        names = self.rho_names or tuple(f"rho{i + 1}" for i in range(len(rho0)))
        if len(names) != len(rho0):
            raise err(f"rho_names has {len(names)} names for {len(rho0)} design parameters")
        object.__setattr__(self, "rho_names", tuple(names))

        if not (np.isfinite(self.discount) and self.discount >= 0):
            raise err(f"discount γ must be ≥ 0, got {self.discount}")
        for attr in ("w_p", "w_c"):
            if not np.isfinite(getattr(self, attr)):
                raise err(f"{attr} must be finite")
        if self.uncertain and not isinstance(self.domain, Box):
            raise err("uncertain parameters need a Box domain (𝕏 × Φ must be a box); a Ball is not supported")
        object.__setattr__(self, "uncertain", tuple(self.uncertain))

        sym = self.symbolic  # builds the CasADi expressions: checks shapes and callability
        self._check_finite_on_domain(sym)
        self._check_boundary_condition()

    def _err(self, msg: str) -> ProblemDefinitionError:
        return ProblemDefinitionError(f"problem {self.name!r}: {msg}")

    def _check_boundary_condition(self):
        if self.terminal_cost is None:
            if self.diffusion is not None:
                raise self._err(
                    "the regulator condition V(0) = 0 needs a deterministic problem, but a diffusion σ is given; "
                    "give terminal_cost (Dirichlet data on the boundary) for a stochastic exit-time problem"
                )
            if not bool(self.domain.contains(np.zeros(self.n))[0]):
                raise self._err("the regulator condition V(0) = 0 needs the origin inside the domain")
            z = np.zeros((1, self.n_aug))
            if self.uncertain:
                z[0, self.n:] = [0.5 * (u.low + u.high) for u in self.uncertain]
            f0 = self.evaluate("drift", z, self.rho0)
            l0 = self.evaluate("state_cost", z, self.rho0)
            if np.max(np.abs(f0)) > 1e-12 or abs(float(l0[0])) > 1e-12:
                raise self._err(
                    "the regulator condition V(0) = 0 needs the origin to be an equilibrium with zero cost, "
                    f"but f(0) = {f0.ravel().tolist()} and L̂(0) = {float(l0[0])}"
                )

    def _check_finite_on_domain(self, sym):
        rng = np.random.default_rng(0)
        X = self.sample(rng, 64)
        if isinstance(self.domain, Box):
            X = np.vstack([X, self.aug_domain.sample_boundary(rng, 16)])
        for rho in (self.rho0, self.rho_lower, self.rho_upper):
            for fname in ("drift", "input_matrix", "diffusion", "state_cost", "terminal_cost"):
                if fname in ("diffusion", "terminal_cost") and getattr(self, fname) is None:
                    continue
                vals = self.evaluate(fname, X, rho)
                if not np.all(np.isfinite(vals)):
                    bad = X[~np.all(np.isfinite(vals.reshape(len(X), -1)), axis=1)][0]
                    raise self._err(
                        f"{fname} is not finite at x = {np.round(bad, 6).tolist()}, rho = {rho.tolist()} "
                        "inside the domain; it must be finite on the whole domain and for all designs in the bounds"
                    )
        jp = self.evaluate_design_cost(self.rho0)
        if not np.isfinite(jp):
            raise self._err(f"design_cost is not finite at rho0 = {self.rho0.tolist()}")
        if self.weighting is not None:
            h = self.weight_density(X)
            if not np.all(np.isfinite(h)) or np.any(h < 0) or not np.any(h > 0):
                raise self._err("weighting h(x) must be finite, ≥ 0 on the domain and not identically zero")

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
        F = self.symbolic.functions["weighting"]
        return np.asarray(F(X.T)).reshape(len(X))

    @functools.cached_property
    def omega_rule(self) -> tuple[np.ndarray, np.ndarray]:
        """A quadrature rule for ω on 𝕏 × Φ: nodes (K, n_aug) and probability weights (K,).

        Tensor Gauss–Legendre (box) or the product cubature (ball) with the highest order
        that keeps K ≤ 2·10⁵, times h: exact for polynomial h·integrand up to that order.
        """
        dom = self.aug_domain
        k = dom.dim
        if isinstance(dom, Box):
            order = max(2, min(24, int(2e5 ** (1 / k))))
        else:
            order = max(2, min(16, int((1e5) ** (1 / k))))
        X, w = dom.quadrature(order)
        w = w * self.weight_density(X)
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
            raise self._err(f"rho must be numbers, got {rho!r}")
        if r.size != self.l:
            raise self._err(f"rho needs {self.l} value(s) ({', '.join(self.rho_names)}), got {r.size}")
        if not np.all(np.isfinite(r)):
            raise self._err(f"rho must be finite, got {r.tolist()}")
        return r

    # ------------------------------------------------------------------ CasADi
    @functools.cached_property
    def symbolic(self) -> "SymbolicProblem":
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

    def evaluate_design_cost(self, rho) -> float:
        return float(self.symbolic.functions["design_cost"](np.asarray(rho, float)))

    def objective(self, rho, integral_V: float) -> float:
        """J(ρ) = w_p J_p(ρ) + w_c ∫ωV (paper eq. (9))."""
        return self.w_p * self.evaluate_design_cost(rho) + self.w_c * integral_V

    def objective_gradient(self, rho, grad_integral_V) -> np.ndarray:
        """dJ/dρ from d∫ωV/dρ."""
        dJp = np.asarray(self.symbolic.functions["design_cost_grad"](np.asarray(rho, float))).ravel()
        return self.w_p * dJp + self.w_c * np.asarray(grad_integral_V, float)

    # ------------------------------------------------------------------ torch
    def torch(self, dtype=None, device="cpu") -> "TorchProblem":
        """Batched torch evaluators (autograd-ready) for this problem."""
        return TorchProblem(self, dtype=dtype, device=device)

    # ------------------------------------------------------------------ LQ structure
    @functools.cached_property
    def linear_quadratic_defects(self) -> tuple[str, ...]:
        """Why the problem is not linear-quadratic; empty when it is.

        Linear-quadratic means f = A(ρ)x, g and σ independent of x, L̂ = xᵀQx + q0,
        detected from the CasADi expressions.
        """
        s = self.symbolic
        x = s.x
        reasons = []
        Jf = ca.jacobian(s.f_phys, x)
        if ca.depends_on(Jf, x):
            reasons.append("the drift f is nonlinear in x")
        if ca.depends_on(s.g_phys, x):
            reasons.append("the input matrix g depends on x")
        if self.diffusion is not None and ca.depends_on(s.sigma_phys, x):
            reasons.append("the diffusion σ depends on x")
        H = ca.hessian(s.L, x)[0]
        if ca.depends_on(H, x):
            reasons.append("the state cost L̂ is not quadratic in x")
        rng = np.random.default_rng(1)
        zero = ca.Function("zero_checks", [x, s.phi, s.rho],
                           [ca.substitute(s.f_phys, x, ca.DM.zeros(self.n)),
                            ca.substitute(ca.gradient(s.L, x), x, ca.DM.zeros(self.n))])
        for _ in range(3):
            phi = self.sample(rng, 1)[0, self.n:]
            rho = rng.uniform(self.rho_lower, self.rho_upper)
            f0, gl0 = (np.asarray(v).ravel() for v in zero(np.zeros(self.n), phi, rho))
            if np.max(np.abs(f0), initial=0) > 1e-12 and "the drift f has an offset f(0) ≠ 0" not in reasons:
                reasons.append("the drift f has an offset f(0) ≠ 0")
            if np.max(np.abs(gl0), initial=0) > 1e-12 and "the state cost L̂ has a linear term" not in reasons:
                reasons.append("the state cost L̂ has a linear term")
        return tuple(reasons)

    @property
    def is_linear_quadratic(self) -> bool:
        return not self.linear_quadratic_defects

    def linear_quadratic_data(self, rho, phi=None) -> LinearQuadraticData:
        """A = ∂f/∂x, B = g, Q = ½∂²L̂/∂x², q0 = L̂, σσᵀ, all at x = 0, and their ρ-derivatives.

        Exact for a linear-quadratic problem; the linearisation at 0 otherwise.
        """
        phi = np.zeros(0) if phi is None else np.asarray(phi, float)
        out = [np.asarray(v) for v in self.symbolic.functions["lq"](phi, np.asarray(rho, float))]
        n, m, l = self.n, self.m, self.l
        A, B, Q, q0, Sig, dA, dB, dQ, dq0, dSig = out
        # CasADi's vec() stacks columns, hence order="F".
        return LinearQuadraticData(
            A=A, B=B.reshape(n, m), Q=Q, q0=float(q0.ravel()[0]), Sigma=Sig,
            dA=dA.reshape(n, n, l, order="F"), dB=dB.reshape(n, m, l, order="F"),
            dQ=dQ.reshape(n, n, l, order="F"), dq0=dq0.reshape(l), dSigma=dSig.reshape(n, n, l, order="F"),
        )


class SymbolicProblem:
    """CasADi SX expressions of a :class:`Problem` and compiled float64 evaluators.

    Symbols: ``x`` (n), ``phi`` (p), ``rho`` (l); ``xa = [x; phi]``. Expressions with
    ``_phys`` are the user's (n rows); the others are padded with zero rows for φ.
    """

    _MATRIX_VALUED = ("input_matrix", "diffusion")
    _SCALAR_VALUED = ("state_cost", "terminal_cost", "exact_value")

    def __init__(self, problem: Problem):
        self.problem = pb = problem
        be = CasadiOps()
        self.x = x = ca.SX.sym("x", pb.n)
        self.phi = phi = ca.SX.sym("phi", pb.p)
        self.rho = rho = ca.SX.sym("rho", pb.l)
        self.xa = xa = ca.vertcat(x, phi)
        n, m, p = pb.n, pb.m, pb.p

        self.f_phys = self._call("drift", xa, rho, be, expect=(n, 1))
        self.g_phys = self._call("input_matrix", xa, rho, be, expect=(n, m))
        self.L = self._call("state_cost", xa, rho, be, expect=(1, 1))
        self.f = ca.vertcat(self.f_phys, ca.SX.zeros(p, 1))
        self.g = ca.vertcat(self.g_phys, ca.SX.zeros(p, m))
        if pb.diffusion is not None:
            self.sigma_phys = self._call("diffusion", xa, rho, be, expect=(n, None))
            self.sigma = ca.vertcat(self.sigma_phys, ca.SX.zeros(p, self.sigma_phys.shape[1]))
        else:
            self.sigma_phys = self.sigma = None
        self.M = self._call("terminal_cost", xa, rho, be, expect=(1, 1)) if pb.terminal_cost is not None else None
        self.V_exact = self._call("exact_value", xa, rho, be, expect=(1, 1)) if pb.exact_value else None
        if pb.design_cost is not None:
            self.Jp = self._call_design_cost(rho, be)
        else:
            self.Jp = ca.SX(0.0)

        args = [x, phi, rho] if p else [x, rho]
        fns = {"drift": ca.Function("drift", args, [self.f]),
               "input_matrix": ca.Function("input_matrix", args, [self.g]),
               "state_cost": ca.Function("state_cost", args, [self.L])}
        if self.sigma is not None:
            fns["diffusion"] = ca.Function("diffusion", args, [self.sigma])
        if self.M is not None:
            fns["terminal_cost"] = ca.Function("terminal_cost", args, [self.M])
            fns["terminal_cost_drho"] = ca.Function("terminal_cost_drho", args, [ca.gradient(self.M, rho)])
        if self.V_exact is not None:
            fns["exact_value"] = ca.Function("exact_value", args, [self.V_exact])
        fns["design_cost"] = ca.Function("design_cost", [rho], [self.Jp])
        if pb.weighting is not None:
            try:
                h = ca.SX(pb.weighting(xa, be))
            except Exception as e:
                raise ProblemDefinitionError(
                    f"problem {pb.name!r}: weighting(x, be) raised {type(e).__name__}: {e}") from None
            if h.shape != (1, 1) or ca.depends_on(h, rho):
                raise ProblemDefinitionError(
                    f"problem {pb.name!r}: weighting must return a scalar of x alone, got shape {h.shape}")
            fns["weighting"] = ca.Function("weighting", [xa], [h])
        fns["design_cost_grad"] = ca.Function("design_cost_grad", [rho], [ca.gradient(self.Jp, rho)])

        z = ca.DM.zeros(n)
        at0 = lambda e: ca.substitute(e, x, z)  # noqa: E731
        A = at0(ca.jacobian(self.f_phys, x))
        B = at0(self.g_phys)
        Q = at0(0.5 * ca.hessian(self.L, x)[0])
        q0 = at0(self.L)
        Sig = at0(self.sigma_phys @ self.sigma_phys.T) if self.sigma is not None else ca.SX.zeros(n, n)
        d = lambda e: ca.jacobian(ca.vec(e), rho)  # noqa: E731
        #: SX expressions of (A, B, Q, q0, σσᵀ) at x = 0, functions of (phi, rho).
        self.lq_expressions = (A, B, Q, q0, Sig)
        fns["lq"] = ca.Function("lq", [phi, rho], [A, B, Q, q0, Sig, d(A), d(B), d(Q), d(q0), d(Sig)])
        self.functions = fns
        self._uses_phi = bool(p)

    def _call(self, fname, xa, rho, be, expect):
        pb = self.problem
        fn = getattr(pb, fname)
        try:
            out = fn(xa, rho, be)
        except Exception as e:  # the user's code: report it with the problem's name
            raise ProblemDefinitionError(
                f"problem {pb.name!r}: {fname}(x, rho, be) raised {type(e).__name__}: {e}. "
                f"It is called per point with x of length {pb.n_aug} and rho of length {pb.l}, "
                "using be.vector/be.matrix/be.sin... from codesign.backend"
            ) from None
        try:
            out = ca.SX(out)
        except Exception:
            raise ProblemDefinitionError(
                f"problem {pb.name!r}: {fname} returned {type(out).__name__}, not an array of numbers or expressions"
            ) from None
        rows, cols = expect
        shape = out.shape
        ok = shape[0] == rows and (cols is None or shape[1] == cols)
        if not ok and cols == 1 and shape == (1, rows):
            out, ok = out.T, True
        if not ok:
            want = f"({rows}, {cols if cols is not None else 'w'})" if cols != 1 or rows == 1 else f"({rows},)"
            if expect == (1, 1):
                want = "a scalar"
            raise ProblemDefinitionError(
                f"problem {pb.name!r}: {fname} must return {want}, but returned shape {shape}"
            )
        return out

    def _call_design_cost(self, rho, be):
        pb = self.problem
        try:
            out = ca.SX(pb.design_cost(rho, be))
        except Exception as e:
            raise ProblemDefinitionError(
                f"problem {pb.name!r}: design_cost(rho, be) raised {type(e).__name__}: {e}"
            ) from None
        if out.shape != (1, 1):
            raise ProblemDefinitionError(f"problem {pb.name!r}: design_cost must return a scalar, got shape {out.shape}")
        return out

    def evaluate(self, fname, X, rho):
        pb = self.problem
        if fname not in self.functions:
            raise ValueError(f"problem {pb.name!r} has no function {fname!r}")
        F = self.functions[fname]
        X = np.atleast_2d(np.asarray(X, dtype=float))
        N = X.shape[0]
        R = np.asarray(rho, dtype=float)
        R = R.reshape(-1, 1) if R.ndim == 1 else R.T
        args = [X[:, : pb.n].T, X[:, pb.n:].T, R] if self._uses_phi else [X.T, R]
        out = np.asarray(F(*args))
        rows = F.size1_out(0)
        cols = F.size2_out(0)
        if fname in self._SCALAR_VALUED:
            return out.reshape(N)
        if fname not in self._MATRIX_VALUED:  # vectors stay (N, rows), also for one row (n = 1, l = 1)
            return out.T.reshape(N, rows)
        return out.reshape(rows, N, cols).transpose(1, 0, 2)


class TorchProblem:
    """Batched torch evaluators of a :class:`Problem` (``torch.func.vmap`` of the per-point code).

    Every method takes X of shape (N, n_aug) and ρ of shape (l,) (shared) or (N, l)
    (one per point, as with exploration noise), and supports autograd.
    """

    def __init__(self, problem: Problem, dtype=None, device="cpu"):
        import torch

        self.problem = problem
        self.torch = torch
        self.dtype = dtype or torch.get_default_dtype()
        self.device = torch.device(device)
        self.ops = TorchOps(self.dtype, self.device)
        self.R = torch.as_tensor(problem.control_weight, dtype=self.dtype, device=self.device)
        self.R_inv = torch.linalg.inv(self.R)
        self._vmapped = {}

    def _mapped(self, fname, per_point_rho: bool):
        key = (fname, per_point_rho)
        if key not in self._vmapped:
            fn, ops = getattr(self.problem, fname), self.ops

            def point(x, r):
                return ops._t(fn(x, r, ops))

            self._vmapped[key] = self.torch.func.vmap(point, in_dims=(0, 0 if per_point_rho else None))
        return self._vmapped[key]

    def _map(self, fname, X, rho, pad_rows: bool):
        torch, pb = self.torch, self.problem
        out = self._mapped(fname, rho.ndim == 2)(X, rho)
        if pad_rows and pb.p:
            pad = torch.zeros(out.shape[0], pb.p, *out.shape[2:], dtype=out.dtype, device=out.device)
            out = torch.cat([out, pad], dim=1)
        return out

    def drift_input_cost(self, X, rho):
        """(f, g, L̂) of the physical state in one vmapped call: (N, n), (N, n, m), (N,)."""
        key = ("_fgL", rho.ndim == 2)
        if key not in self._vmapped:
            pb, ops = self.problem, self.ops

            def point(x, r):
                return (ops._t(pb.drift(x, r, ops)), ops._t(pb.input_matrix(x, r, ops)),
                        ops._t(pb.state_cost(x, r, ops)))

            self._vmapped[key] = self.torch.func.vmap(point, in_dims=(0, 0 if rho.ndim == 2 else None))
        f, g, L = self._vmapped[key](X, rho)
        N, pb = X.shape[0], self.problem
        return f.reshape(N, pb.n), g.reshape(N, pb.n, pb.m), L.reshape(N)

    def drift(self, X, rho):
        """f, (N, n_aug)."""
        return self._map("drift", X, rho, True).reshape(X.shape[0], -1)

    def input_matrix(self, X, rho):
        """g, (N, n_aug, m)."""
        pb = self.problem
        g = self._map("input_matrix", X, rho, False).reshape(X.shape[0], pb.n, pb.m)
        if pb.p:
            g = self.torch.cat([g, g.new_zeros(X.shape[0], pb.p, pb.m)], dim=1)
        return g

    def diffusion(self, X, rho):
        """σ, (N, n_aug, w)."""
        pb = self.problem
        s = self._map("diffusion", X, rho, False).reshape(X.shape[0], pb.n, -1)
        if pb.p:
            s = self.torch.cat([s, s.new_zeros(X.shape[0], pb.p, s.shape[2])], dim=1)
        return s

    def state_cost(self, X, rho):
        return self._map("state_cost", X, rho, False).reshape(X.shape[0])

    def terminal_cost(self, X, rho):
        return self._map("terminal_cost", X, rho, False).reshape(X.shape[0])

    def exact_value(self, X, rho):
        return self._map("exact_value", X, rho, False).reshape(X.shape[0])

    def design_cost(self, rho):
        pb = self.problem
        if pb.design_cost is None:
            return rho.new_zeros(())
        return self.ops._t(pb.design_cost(rho, self.ops)).reshape(())


def linear_quadratic(*, A: PointFunction, B: PointFunction, Q: PointFunction,
                     sigma: Optional[PointFunction] = None, q0: Optional[PointFunction] = None,
                     **problem_fields) -> Problem:
    """Declare a linear-quadratic problem by its matrices; f, g, σ, L̂ follow from them.

    ``A(rho, be) -> (n, n)``, ``B(rho, be) -> (n, m)``, ``Q(rho, be) -> (n, n)``,
    ``sigma(rho, be) -> (n, w)`` and ``q0(rho, be) -> scalar``. The dynamics are
    dX = (A X + B U) dt + σ dW and L̂(x) = xᵀQx + q0. The remaining fields are those
    of :class:`Problem`.
    """
    n = problem_fields["n"]

    def drift(x, rho, be):
        return A(rho, be) @ x[:n]

    def input_matrix(x, rho, be):
        return B(rho, be)

    def state_cost(x, rho, be):
        xs = x[:n]
        return be.quad(xs, Q(rho, be)) + (q0(rho, be) if q0 is not None else 0.0)

    diffusion = None
    if sigma is not None:
        def diffusion(x, rho, be):
            return sigma(rho, be)

    return Problem(drift=drift, input_matrix=input_matrix, state_cost=state_cost,
                   diffusion=diffusion, **problem_fields)
