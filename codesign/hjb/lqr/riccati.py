"""Closed-form inner solver: the discounted algebraic Riccati equation.

For dX = (AX + BU) dt + σ dW, running cost xᵀQx + q0 + uᵀRu and discount γ, the
value function is V = xᵀPx + c with P the stabilising solution of

    (A − γ/2 I)ᵀP + P(A − γ/2 I) − P B R⁻¹ Bᵀ P + Q = 0,

and γc = q0 + tr(σσᵀP). Then u* = −R⁻¹BᵀPx and ∫ωV = tr(P E_ω[xxᵀ]) + c exactly.
On a bounded domain this is the exact value function of the exit-time problem only
when the Dirichlet data is M = xᵀPx + c on ∂𝕏 (checked), and of the regulator when
V(0) = c = 0. With γ = 0 and noise, q0 + tr(σσᵀP) must vanish and c follows from M.

dJ/dρ is exact: differentiating the Riccati equation gives the Lyapunov equation
A_clᵀ dP + dP A_cl + N = 0, A_cl = A − γ/2 I − BK, K = R⁻¹BᵀP, and the adjoint Y of
A_cl Y + Y A_clᵀ + W = 0 gives tr(dP W) = tr(N Y) for every ρ_i at once.

With uncertain parameters φ, V(x, φ) = xᵀP(φ)x + c(φ) and ∫ωV is averaged over a
tensor Gauss–Legendre rule in φ (``phi_order`` nodes per parameter).
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass
from typing import Optional, final

import casadi as ca
import numpy as np
import scipy.linalg as sla

from ...domains import gauss_legendre_box
from ...errors import SettingError, SolverNotApplicableError
from ...problem import LinearQuadraticData, Problem
from ...vocabulary import InnerStatus
from .bound import limit_binds, refuse_bounded_simultaneous
from ..base import AlgebraicSolver, HJBSolution, SimultaneousNLP, hjb_residual, residual_samples
from .quadratic_value import QuadraticValue

__all__ = ["RiccatiSolver", "QuadraticValue", "discounted_care", "lqr_gain", "lqr_of_linearisation", "riccati_constraints"]


#: The largest Riccati equation solved: SciPy's Schur method on the 2n × 2n Hamiltonian pencil
#: grows like n³ (measured 2026-12-18 on a shared 2-core machine: 250 states 1.2 s, 500 7.6 s,
#: 1000 86 s), so 2000 states take about 12 minutes and 5000 about 4 hours.
MAX_RICCATI_STATES = 2000


def refuse_riccati_size(n: int) -> None:
    """Refuse, before any work, a Riccati equation too large to solve in reasonable time."""
    if n > MAX_RICCATI_STATES:
        hours = 86.0 * (n / 1000.0) ** 3 / 3600.0
        raise SolverNotApplicableError(
            f"the Riccati equation of the linearisation has {n} states, more than the {MAX_RICCATI_STATES} this "
            f"library solves (SciPy's Schur method grows like n³: about {hours:.2g} hours here, and "
            f"{8 * 10 * (2 * n) ** 2 / 1e9:.3g} GB); reduce the state dimension")


def discounted_care(d: LinearQuadraticData, R, gamma: float, regularisation: float = 0.0) -> np.ndarray:
    """The stabilising P of the discounted CARE (the one place it is solved numerically)

        (A − γ/2·I)ᵀP + P(A − γ/2·I) − P B R⁻¹ Bᵀ P + Q + εI = 0,

    from the LQ data ``d`` (A, B, Q), with ε = ``regularisation`` (a tiny ε makes a
    semidefinite Q safe for the solver). Raises ``LinAlgError`` or ``ValueError`` where
    no stabilising solution exists. Not symmetrised.
    """
    n = d.A.shape[0]
    refuse_riccati_size(n)
    Q = d.Q + regularisation * np.eye(n) if regularisation else d.Q
    return sla.solve_continuous_are(d.A - 0.5 * gamma * np.eye(n), d.B, Q, R)


def lqr_gain(problem: Problem, B, P) -> np.ndarray:
    """K = R⁻¹BᵀP of the LQR u = −Kx (the HJB's u* = −½R⁻¹gᵀ∂ₓV with V = xᵀPx)."""
    return np.linalg.solve(problem.control_weight, np.asarray(B).T @ np.asarray(P))


def lqr_of_linearisation(problem: Problem, rho, phi=None, regularisation: float = 1e-12) -> np.ndarray:
    """P of the LQR of the linearisation at x = 0 (φ at the mid-point of Φ by default); raises as
    :func:`discounted_care` does."""
    phi = problem.uncertain_midpoint if phi is None else list(phi)
    d = problem.linear_quadratic_data(rho, phi)
    return discounted_care(d, problem.control_weight, problem.discount, regularisation)


def riccati_constraints(A, B, Q, R_inv, gamma: float, name: str, sym=ca.SX):
    """The discounted Riccati equation as NLP constraints on P = LLᵀ.

    L is lower triangular with its entries (row-major ``np.tril_indices`` order) the new
    symbols ``lv``; with diag(L) ≥ 0 (``lower``) P is positive semidefinite, which for
    (Q^½, A) detectable selects the stabilising solution. Returns (lv, P, residual, lower),
    the residual being the upper triangle of (A − γ/2)ᵀP + P(A − γ/2) − PBR⁻¹BᵀP + Q.
    """
    n = A.shape[0]
    il, iu = np.tril_indices(n), np.triu_indices(n)
    lv = sym.sym(name, len(il[0]))
    L = sym.zeros(n, n)
    for k, (a, b) in enumerate(zip(*il)):
        L[a, b] = lv[k]
    P = L @ L.T
    Ag = A - 0.5 * gamma * ca.DM.eye(n)
    Ric = Ag.T @ P + P @ Ag - P @ B @ R_inv @ B.T @ P + Q
    return lv, P, ca.vertcat(*[Ric[a, b] for a, b in zip(*iu)]), np.where(il[0] == il[1], 0.0, -np.inf)


@dataclass(frozen=True)
class _NodeSolution:
    P: np.ndarray
    c: float
    K: np.ndarray
    A_cl: np.ndarray
    integral: float
    grad: np.ndarray
    boundary_mismatch: float
    riccati_residual: float


#: Above this state dimension the simultaneous (Riccati-constrained) NLP warns of its cost.
SIMULTANEOUS_WARN_ABOVE = 20


@final
@dataclass(frozen=True)
class RiccatiSolver(AlgebraicSolver):
    """Exact LQR inner solver (discounted algebraic Riccati equation).

    Parameters
    ----------
    linearize
        For a problem that is not linear-quadratic, solve the LQR of its linearisation
        at x = 0 instead of refusing. The result is labelled an approximation
        (``exact = False``) and its residual is that of the full nonlinear HJB.
    phi_order
        Gauss–Legendre nodes per uncertain parameter for ∫ over Φ.
    boundary_rtol
        Relative tolerance of the check M = xᵀPx + c on ∂𝕏.
    simultaneous_limit_s
        The simultaneous (Riccati-constrained) NLP is refused where its estimated time
        (about 3.9 s · (n/20)⁵ on a 2-core CPU) is over this (600 s); raise it to run anyway.

    Examples
    --------
    The stochastic LQR, whose value is known in closed form:

    >>> import codesign, numpy as np
    >>> problem, _ = codesign.load_problem("stochastic_lqr", {"d": 3})
    >>> sol = codesign.RiccatiSolver().solve(problem, np.array([1.0]))
    >>> X = problem.sample(np.random.default_rng(0), 5)
    >>> exact = [float(problem.exact_value(x, np.array([1.0]), np)) for x in X]
    >>> sol.status == "exact", np.allclose(sol.value(X), exact, rtol=1e-10)
    (True, True)
    """

    linearize: bool = False
    phi_order: int = 8
    boundary_rtol: float = 1e-8
    simultaneous_limit_s: float = 600.0

    name = "lqr"

    def __post_init__(self):
        """Settings that no problem could make right are refused when the solver is built."""
        if not isinstance(self.phi_order, (int, np.integer)) or self.phi_order < 1:
            raise SettingError(f"lqr: phi_order must be an integer ≥ 1, got {self.phi_order!r}")
        if not (self.boundary_rtol > 0 and self.simultaneous_limit_s > 0):
            raise SettingError(f"lqr: boundary_rtol and simultaneous_limit_s must be positive, got "
                             f"{self.boundary_rtol!r} and {self.simultaneous_limit_s!r}")

    def check_applicable(self, problem: Problem) -> None:
        if not problem.is_linear_quadratic and not self.linearize:
            raise SolverNotApplicableError(
                f"the lqr solver needs a linear-quadratic problem, but in problem {problem.name!r} "
                + "; ".join(problem.linear_quadratic_defects)
                + ". Set the option linearize=true (RiccatiSolver(linearize=True)) for the LQR of the "
                "linearisation at x = 0, which is an approximation, or use the galerkin or pinn solver."
            )
        if problem.uncertain and problem.weighting is not None:
            raise SolverNotApplicableError(
                "the lqr solver averages over φ with the uniform law; a non-uniform weighting together with "
                "uncertain parameters is not supported by it (use the galerkin solver)")

    # ------------------------------------------------------------------ one φ node
    def _solve_node(self, problem: Problem, rho, phi, with_gradient=True) -> _NodeSolution:
        d = problem.linear_quadratic_data(rho, phi)
        n, gamma = problem.n, problem.discount
        Ag = d.A - 0.5 * gamma * np.eye(n)
        R = problem.control_weight
        try:
            P = discounted_care(d, R, gamma)
        except (np.linalg.LinAlgError, ValueError) as e:
            raise _NodeFailure(
                f"the Riccati equation has no stabilising solution at rho = {np.round(rho, 8).tolist()} "
                f"(is (A − γ/2·I, B) stabilisable?): {e}"
            )
        P = 0.5 * (P + P.T)
        K = np.linalg.solve(R, d.B.T @ P)
        A_cl = Ag - d.B @ K
        if np.max(np.linalg.eigvals(A_cl).real) >= 0:
            raise _NodeFailure(f"the Riccati solution at rho = {rho.tolist()} is not stabilising")
        res = Ag.T @ P + P @ Ag - P @ d.B @ K + d.Q
        S = problem.second_moment()

        # The constant c and the weight W with ∫ωV = tr(P W) + const.
        tr_sig = float(np.sum(d.Sigma * P))
        xb = None
        if gamma > 0:
            c = (d.q0 + tr_sig) / gamma
            W = S + d.Sigma / gamma
        elif problem.is_regulator or (not problem.is_stochastic and abs(d.q0) <= 1e-12 and problem.terminal_cost is None):
            if abs(d.q0) > 1e-12:
                raise _NodeFailure(f"L̂(0) = {d.q0} ≠ 0 without discount: the cost is infinite")
            c, W = 0.0, S
        else:
            if abs(d.q0 + tr_sig) > 1e-9 * max(1.0, abs(d.q0)):
                raise _NodeFailure(
                    "with γ = 0 a quadratic V needs q0 + tr(σσᵀP) = 0, but it is "
                    f"{d.q0 + tr_sig:.3e}; V is not quadratic on this domain"
                )
            xb = np.concatenate([problem.domain.boundary_point(), phi])
            c = float(problem.M(xb[None], rho)[0]) - xb[: n] @ P @ xb[: n]
            W = S - np.outer(xb[: n], xb[: n])
        integral = float(np.sum(P * S) + c)

        mismatch = 0.0
        if problem.terminal_cost is not None:
            rng = np.random.default_rng(7)
            Xb = problem.domain.sample_boundary(rng, 32)
            Xa = np.hstack([Xb, np.tile(phi, (len(Xb), 1))])
            M = problem.M(Xa, rho)
            Vq = np.einsum("ni,ij,nj->n", Xb, P, Xb) + c
            mismatch = float(np.max(np.abs(M - Vq)) / max(1.0, np.max(np.abs(M))))

        grad = np.full(problem.l, np.nan)
        if with_gradient:
            grad = self._gradient(problem, d, P, K, A_cl, W, rho, xb, gamma)
        return _NodeSolution(P, float(c), K, A_cl, integral, grad, mismatch,
                             float(np.max(np.abs(res)) / max(1.0, np.max(np.abs(d.Q)))))

    @staticmethod
    def _gradient(problem, d: LinearQuadraticData, P, K, A_cl, W, rho, xb, gamma):
        Y = sla.solve_continuous_lyapunov(A_cl, -W)
        grad = np.zeros(problem.l)
        for i in range(problem.l):
            dA, dB = d.dA[..., i], d.dB[..., i]
            N = dA.T @ P + P @ dA - P @ dB @ K - K.T @ dB.T @ P + d.dQ[..., i]
            grad[i] = np.sum(N * Y)
            if gamma > 0:
                grad[i] += (np.sum(d.dSigma[..., i] * P) + d.dq0[i]) / gamma
        if xb is not None:
            grad += problem.dM_drho(xb[None], rho)[0]
        return grad

    def _phi_rule(self, problem: Problem):
        if not problem.uncertain:
            return np.zeros((1, 0)), np.ones(1)
        lo = [u.low for u in problem.uncertain]
        hi = [u.high for u in problem.uncertain]
        return gauss_legendre_box(lo, hi, self.phi_order)

    # ------------------------------------------------------------------ interface
    def solve(self, problem: Problem, rho, warm_start: Optional[HJBSolution] = None) -> HJBSolution:
        self.check_applicable(problem)
        rho = problem.check_rho(rho)
        nodes, weights = self._phi_rule(problem)
        exact = problem.is_linear_quadratic
        try:
            sols = [self._solve_node(problem, rho, phi) for phi in nodes]
        except _NodeFailure as e:
            return HJBSolution.failed(problem, rho, InnerStatus.FAILED, str(e), self.name)
        integral = float(sum(w * s.integral for w, s in zip(weights, sols)))
        grad = sum(w * s.grad for w, s in zip(weights, sols))
        mismatch = max(s.boundary_mismatch for s in sols)
        if mismatch > self.boundary_rtol:
            if not self.linearize:
                raise SolverNotApplicableError(
                    f"in problem {problem.name!r} the Dirichlet data M differs from xᵀPx + c on the boundary "
                    f"(relative mismatch {mismatch:.2e}), so the quadratic is not the exact value function "
                    "of the exit-time problem. Use the galerkin or pinn solver, or the option linearize=true "
                    "for the quadratic as an approximation."
                )
            exact = False

        binds = limit_binds(problem, rho, sols) if problem.is_bounded else None
        if binds is not None:
            if not self.linearize:
                raise SolverNotApplicableError(
                    f"in problem {problem.name!r} at rho = {np.round(rho, 6).tolist()} the LQR feedback would command "
                    f"{binds}, so the bounded problem's value function is not the quadratic. Use the galerkin, pinn "
                    "or trajopt solver, or RiccatiSolver(linearize=True) for the unbounded LQR as an approximation")
            exact = False
        key = lambda phi: tuple(np.asarray(phi).tolist())  # noqa: E731
        V = QuadraticValue(problem.n, functools.partial(self.P_and_c, problem, rho),
                           {key(phi): (s.P, s.c) for phi, s in zip(nodes, sols)})
        Xr = residual_samples(problem)
        residual = float(np.sqrt(np.mean(hjb_residual(problem, rho, V, Xr) ** 2)))
        if binds is not None:
            message = (f"approximation: the unbounded LQR, whose feedback would command {binds} (RMS HJB "
                       f"residual {residual:.3g} on samples of ω); not the bounded problem's value function")
        elif exact:
            message = "exact: stabilising solution of the algebraic Riccati equation" + (
                "; the input's bound never binds where the optimal paths from ω go" if problem.is_bounded else "")
        else:
            message = (f"approximation: LQR of the linearisation at x = 0 (RMS HJB residual {residual:.3g} "
                       "on samples of ω); not the solution of the nonlinear HJB")
        info = {"riccati_residual": max(s.riccati_residual for s in sols),
                "boundary_mismatch": mismatch, "phi_nodes": len(nodes)}
        if not problem.uncertain:
            info.update(P=sols[0].P.tolist(), c=sols[0].c, K=sols[0].K.tolist())
        return HJBSolution(problem=problem, rho=rho, integral_V=integral, grad_integral_V=np.asarray(grad, float),
                           value_function=V, residual=residual,
                           status=InnerStatus.EXACT if exact else InnerStatus.APPROXIMATION, message=message,
                           exact=exact, solver=self.name, nit=1, info=info)

    def P_and_c(self, problem, rho, phi):
        """(P, c) of the closed form V = xᵀPx + c at one node φ."""
        s = self._solve_node(problem, rho, np.asarray(phi), with_gradient=False)
        return s.P, s.c

    # ------------------------------------------------------------------ simultaneous
    def simultaneous_formulation(self, problem: Problem, rho0) -> SimultaneousNLP:
        """Unknowns z = (L_j, c_j) at each φ node with P_j = L_j L_jᵀ; constraints: the Riccati equations.

        P = LLᵀ with diag(L) ≥ 0 keeps P positive semidefinite. For Q ≻ 0 (more
        generally (Q^½, A) detectable) the stabilising solution is the only PSD one,
        so this constraint selects it; the start z0 is the stabilising solution at ρ0,
        and ``finish`` compares the result with the closed-form solve at ρ*.
        """
        self.check_applicable(problem)
        rho0 = problem.check_rho(rho0)
        refuse_bounded_simultaneous(problem)
        if problem.n > SIMULTANEOUS_WARN_ABOVE:
            estimate = 3.9 * (problem.n / 20) ** 5
            why = (f"lqr simultaneous: the NLP has n(n+1)/2 = {problem.n * (problem.n + 1) // 2} Cholesky unknowns per "
                   f"φ node and its cost grows like n⁵ (measured on a 2-core CPU: 3.9 s at n = 20, 33 s at n = 30; "
                   f"n = {problem.n} extrapolates to about {estimate:.0f} s). The nested strategy "
                   "(strategy nested) solves the same co-design exactly in seconds")
            if estimate > self.simultaneous_limit_s:
                raise SolverNotApplicableError(
                    f"{why}; refused, since that is over simultaneous_limit_s = {self.simultaneous_limit_s:g} s "
                    f"(the option simultaneous_limit_s={10 ** math.ceil(math.log10(estimate)):g} runs it anyway)")
            warnings.warn(why + ".", RuntimeWarning, stacklevel=2)
        s = problem.symbolic
        n, gamma = problem.n, problem.discount
        A, B, Q, q0, Sig = s.lq_expressions
        nodes, weights = self._phi_rule(problem)
        S = ca.DM(problem.second_moment())
        R_inv = ca.DM(np.linalg.inv(problem.control_weight))
        il = np.tril_indices(n)
        nv = len(il[0])
        diag = il[0] == il[1]
        start = self.solve(problem, rho0)
        if not start.success:
            raise SolverNotApplicableError(f"no stabilising Riccati solution at rho0: {start.message}")
        zs, cons, z0, zlo = [], [], [], []
        integral = 0
        for j, (phi, w) in enumerate(zip(nodes, weights)):
            sub = (lambda e: ca.substitute(e, s.phi, ca.DM(phi))) if problem.p else (lambda e: e)
            Aj, Bj, Qj, q0j, Sj = (sub(e) for e in (A, B, Q, q0, Sig))
            lv, P, ric, _ = riccati_constraints(Aj, Bj, Qj, R_inv, gamma, f"L{j}")
            cons.append(ric)
            Pj0, cj0 = start.value_function._nodes[tuple(np.asarray(phi).tolist())]
            L0 = np.linalg.cholesky(Pj0 + 1e-14 * np.eye(n))
            z0.extend(L0[il].tolist())
            zlo.extend(np.where(diag, 0.0, -np.inf).tolist())
            zs.append(lv)
            trSP = ca.sum1(ca.sum2(S * P))
            if gamma > 0:
                cj = ca.SX.sym(f"c{j}")
                cons.append(gamma * cj - q0j - ca.sum1(ca.sum2(Sj * P)))
                zs.append(cj)
                z0.append(cj0)
                zlo.append(-np.inf)
            elif problem.terminal_cost is not None:
                xb = np.concatenate([problem.domain.boundary_point(), phi])
                Mxb = ca.substitute(s.M, ca.vertcat(s.x, s.phi), ca.DM(xb))
                cj = Mxb - ca.bilin(P, ca.DM(xb[:n]), ca.DM(xb[:n]))
            else:
                cj = 0
            integral = integral + float(w) * (trSP + cj)

        def finish(rho, z):
            sol = self.solve(problem, rho)
            if not sol.success:
                return sol
            L = np.zeros((n, n))
            L[il] = np.asarray(z[:nv]).ravel()
            P_ref = sol.value_function._nodes[tuple(np.asarray(nodes[0]).tolist())][0]
            gap = float(np.max(np.abs(L @ L.T - P_ref)) / max(1.0, np.max(np.abs(P_ref))))
            if gap > 1e-6:
                return sol.rejected(InnerStatus.NOT_STABILISING,
                                    "the simultaneous NLP reached a Riccati solution that is not the stabilising "
                                    f"one (they differ by {gap:.2e})", self.name)
            return sol

        return SimultaneousNLP(rho=s.rho, z=ca.vertcat(*zs), constraints=ca.vertcat(*cons),
                               integral_V=integral, z0=np.array(z0), finish=finish, z_lower=np.array(zlo))


class _NodeFailure(Exception):
    """Internal: the Riccati solve failed at one φ node."""

