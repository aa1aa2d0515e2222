"""Polynomial Galerkin inner solver: successive Galerkin approximation (Beard, Saridis & Wen 1997).

The value function is sought as

    V_c(x) = M(x; ρ) + Σ_j c_j χ_j(x),     χ_j = β(x) φ_j(x),

with φ_j monomials and β a bubble that vanishes on ∂𝕏 (β = R² − ‖x − x_c‖² on a ball,
Π (x_i − l_i)(u_i − x_i) on a box) for exit-time problems, so that V = M on ∂𝕏 holds
exactly; for regulators M = 0, β = 1 and the monomials have degree ≥ 2, so V(0) = 0 and
∂ₓV(0) = 0. ``degree`` bounds the total polynomial degree of Σ c_j χ_j. Where the problem
is symmetric (f odd, g, σσᵀ, L̂ and M even in x, on a symmetric domain) V is even and only
even monomials are used, as in Hoshino et al. 2023.

Successive approximation (Beard 1997 eqs. (14)–(15)): for a policy u_k, solve the
projected generalised HJB, linear in c,

    Σ_j c_j ⟨χ_n, 𝓛_{u_k} χ_j⟩ = −⟨χ_n, 𝓛_{u_k} M + L̂ + u_kᵀ R u_k⟩,
    𝓛_u h = ½ tr(σσᵀ ∂²h) + (f + g u)ᵀ ∂h − γ h,

then set u_{k+1} = −½ R⁻¹ gᵀ ∂ₓV_{c}. Because ∂/∂c of −¼ ∂Vᵀ g R⁻¹ gᵀ ∂V is (g u)ᵀ ∂χ_j,
this iteration *is* Newton's method on the projected HJB r(c, ρ) = ⟨χ_n, F(V_c)⟩ = 0, with
F the HJB residual of :func:`~codesign.hjb.base.hjb_residual` (Kleinman's observation for
the Riccati equation). It converges quadratically and stops when r is solved to ``tol``.
It starts from the LQR of the linearisation at 0, which must be stabilising.

⟨a, b⟩ = ∫ ω a b is computed by tensor Gauss–Legendre on boxes and a product Gauss–Jacobi
cubature on balls, with ``quadrature_order`` nodes per coordinate: exact for polynomial
integrands of degree ≤ 2·order − 1 per coordinate (box) or in total (ball). The default
order, ⌈(3·degree + 5)/2⌉, makes the integrals exact when f has degree ≤ 3, g degree ≤ 1
and L̂, M degree ≤ 2·degree (both paper examples); otherwise it is a high-order rule.

dJ/dρ is exact for the projected equations: with r(c*, ρ) = 0 and I(c, ρ) = ⟨1, V_c⟩,
dI/dρ = ∂I/∂ρ − λᵀ ∂r/∂ρ with ∂r/∂cᵀ λ = ∂I/∂c (implicit differentiation; CasADi AD).
"""

from __future__ import annotations

import math
import os
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Optional, final

import casadi as ca
import numpy as np
import scipy.linalg as sla

from ..domains import Ball, Box
from ..errors import SolverNotApplicableError
from ..problem import Problem
from ..vocabulary import Status
from .base import AlgebraicSolver, HJBSolution, SimultaneousNLP, hjb_residual, residual_samples
from .galerkin_basis import GalerkinValue, count_monomials, is_symmetric, monomial_exponents
from .galerkin_system import ProjectedSystem, build_system
from .riccati import discounted_care

__all__ = ["GalerkinSolver", "GalerkinValue", "monomial_exponents"]

#: Refuse to build a system whose quadrature × basis work exceeds this many entries.
MAX_WORK = 2e8
#: Peak memory of a build per entry of that work (nodes × basis × (n_aug + 1)): measured
#: 390–520 bytes on the stochastic LQR (d = 3…6, degree 2…6), mostly CasADi's per-node work
#: vectors of the mapped residual; 600 leaves a margin.
BYTES_PER_WORK_ENTRY = 600
#: Compiled projected systems kept per solver (one per problem).
_CACHED_SYSTEMS = 4


def _available_memory() -> float:
    """Bytes of memory available to a new allocation (MemAvailable; physical memory where
    /proc/meminfo cannot be read; infinity where neither can)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return float(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):
        return math.inf


@final
@dataclass(frozen=True)
class GalerkinSolver(AlgebraicSolver):
    """Successive Galerkin approximation of the HJB equation with a polynomial basis.

    Parameters
    ----------
    degree
        Maximum total degree of the polynomial part of V (default 8: planar ρ* within
        0.002 of the degree-10 value).
    basis
        ``auto`` (even monomials when the problem is symmetric, all otherwise), ``even``
        or ``full``.
    quadrature_order
        Nodes per coordinate; default ⌈(3·degree + 5)/2⌉ (see the module docstring).
    phi_degree
        Degree in the uncertain parameters φ of each basis function.
    tol
        Stop when ‖r‖∞ ≤ tol·(1 + ‖b‖∞) and the Newton step is ≤ tol·(1 + ‖c‖).
    max_iter
        Successive-approximation (Newton) iterations.
    warm_start
        Start from the previous design's coefficients instead of the LQR control. Off by
        default: Newton from a warm start can land on a non-stabilising root, while the
        LQR start converges in about five iterations anyway.
    """

    degree: int = 8
    basis: str = "auto"
    quadrature_order: Optional[int] = None
    phi_degree: int = 2
    tol: float = 1e-12
    max_iter: int = 50
    warm_start: bool = False

    name = "galerkin"
    #: The compiled systems of the most recent problems (at most ``_CACHED_SYSTEMS``).
    _cache: OrderedDict = field(init=False, repr=False, compare=False, default_factory=OrderedDict)

    # ------------------------------------------------------------------ set-up
    def check_applicable(self, problem: Problem) -> None:
        if not isinstance(self.degree, int) or self.degree < 1:
            raise SolverNotApplicableError(f"galerkin: degree must be a positive integer, got {self.degree!r}")
        if self.basis not in ("auto", "even", "full"):
            raise SolverNotApplicableError(f"galerkin: basis must be auto, even or full, got {self.basis!r}")
        if self.quadrature_order is not None and self.quadrature_order < 1:
            raise SolverNotApplicableError("galerkin: quadrature_order must be ≥ 1")
        if problem.is_regulator and self.degree < 2:
            raise SolverNotApplicableError("galerkin: a regulator needs degree ≥ 2 (V is at least quadratic at 0)")
        if not problem.is_regulator:
            bdeg = self._bubble_degree(problem)
            if self.degree < bdeg:
                raise SolverNotApplicableError(
                    f"galerkin: on this domain the boundary factor has degree {bdeg}, so degree must be ≥ {bdeg} "
                    f"(got {self.degree})"
                )
        self._sizes(problem)  # refuses bases that are too large

    @staticmethod
    def _bubble_degree(problem: Problem) -> int:
        return 2 if isinstance(problem.domain, Ball) else 2 * problem.n

    def _order(self) -> int:
        return self.quadrature_order or math.ceil((3 * self.degree + 5) / 2)

    def _degrees(self, problem: Problem, even: bool) -> list[int]:
        if problem.is_regulator:
            lo, hi = 2, self.degree
        else:
            lo, hi = 0, self.degree - self._bubble_degree(problem)
        return [d for d in range(lo, hi + 1) if not even or d % 2 == 0]

    def _sizes(self, problem: Problem):
        nb = count_monomials(problem.n, self._degrees(problem, self._use_even(problem)))
        nb *= count_monomials(problem.p, range(self.phi_degree + 1)) if problem.p else 1
        q = self._order()
        if isinstance(problem.domain, Box):
            nodes = q ** problem.n
        else:
            nodes = q ** (problem.n - 1) * 2 * q  # as Ball.quadrature builds it, n = 1 included
        nodes *= q ** problem.p
        work = float(nodes) * nb * (problem.n_aug + 1)
        need, available = work * BYTES_PER_WORK_ENTRY, _available_memory()
        if nb == 0 or work > MAX_WORK or need > 0.8 * available:
            raise SolverNotApplicableError(
                f"galerkin: degree {self.degree} in dimension {problem.n_aug} needs {nb} basis functions and "
                f"{nodes:.3g} quadrature nodes; building it would take about {need / 1e9:.1f} GB of memory "
                f"(this machine has {available / 1e9:.1f} GB available; the solver's work limit is "
                f"{MAX_WORK:.0e} entries, this needs {work:.3g}). Lower the degree or quadrature_order, "
                "or use the pinn solver"
            )
        return nb, nodes

    def _use_even(self, problem: Problem) -> bool:
        if self.basis != "auto":
            return self.basis == "even"
        return is_symmetric(problem)

    def _system(self, problem: Problem) -> ProjectedSystem:
        key = id(problem)
        hit = self._cache.get(key)
        if hit is not None and hit[0] is problem:
            self._cache.move_to_end(key)
            return hit[1]
        system = self._build(problem)
        self._cache[key] = (problem, system)
        while len(self._cache) > _CACHED_SYSTEMS:
            self._cache.popitem(last=False)
        return system

    def _build(self, problem: Problem) -> ProjectedSystem:
        even = self._use_even(problem)
        exps = monomial_exponents(problem.n, self._degrees(problem, even), problem.p,
                                  self.phi_degree if problem.p else 0)
        return build_system(problem, exps, self._order())

    # ------------------------------------------------------------------ solve
    def _initial_gain(self, problem: Problem, rho) -> np.ndarray:
        d = problem.linear_quadratic_data(rho, problem.uncertain_midpoint)
        try:
            P = discounted_care(d, problem.control_weight, problem.discount, regularisation=1e-12)
        except (np.linalg.LinAlgError, ValueError):
            raise _Failure(Status.NOT_STABILISING,
                           "no stabilising initial control: the linearisation at 0 is not stabilisable, so "
                           "the LQR gain cannot start the successive approximation")
        return np.linalg.solve(problem.control_weight, d.B.T @ P)

    def solve(self, problem: Problem, rho, warm_start: Optional[HJBSolution] = None) -> HJBSolution:
        self.check_applicable(problem)
        rho = problem.check_rho(rho)
        sysm = self._system(problem)
        try:
            c, nit, rnorm = self._iterate(problem, sysm, rho, warm_start)
        except _Failure as e:
            return HJBSolution(problem, rho, float("nan"), np.full(problem.l, np.nan), None, float("nan"),
                               False, e.status, e.message, False, self.name)
        return self._finish(problem, sysm, rho, c, nit, rnorm)

    def _iterate(self, problem, sysm, rho, warm_start):
        nb = len(sysm.exponents)
        c = None
        initial_failure = None
        if (self.warm_start and warm_start is not None and warm_start.success
                and isinstance(warm_start.value_function, GalerkinValue)
                and len(warm_start.value_function.coefficients) == nb):
            c = warm_start.value_function.coefficients.copy()
        if c is None:
            K = self._initial_gain(problem, rho)
            r0, J0 = (np.asarray(v) for v in sysm.policy_evaluation(np.zeros(nb), rho, K))
            try:
                c = -np.linalg.solve(J0, r0.ravel())
            except np.linalg.LinAlgError:
                raise _Failure(Status.NOT_STABILISING,
                               "the generalised HJB of the initial control is singular on this basis: "
                               "the initial control is not admissible")
            # A negative dip of the initial control's projected value need not mean that the
            # control is inadmissible: on a coarse basis the projection of its (non-polynomial)
            # value can dip below zero while the control stabilises the domain (measured on
            # problems/nevistic_primbs.py: degree 4 dips to −0.023 at ρ = 4.08, degrees 2, 6 and 8
            # do not, and all four iterate to the exact V*). The iteration goes on; the converged
            # value function must pass the same checks, and if the iteration fails, the initial
            # control's failed check is the reason reported.
            try:
                self._check_admissible(problem, sysm, rho, c, "the initial LQR control")
            except _Failure as e:
                initial_failure = e
        try:
            return self._newton(problem, sysm, rho, c)
        except _Failure as e:
            if initial_failure is not None:
                raise _Failure(initial_failure.status,
                               f"{initial_failure.message}; the successive approximation from it then failed: "
                               f"{e.message}") from None
            raise

    def _newton(self, problem, sysm, rho, c):
        nb = len(sysm.exponents)
        rnorm = np.inf
        scale = 1.0 + np.max(np.abs(sysm.evaluate(np.zeros(nb), rho)[0]))
        for it in range(1, self.max_iter + 1):
            r, Jc = sysm.evaluate(c, rho)[:2]
            rnorm = float(np.max(np.abs(r)))
            if not np.all(np.isfinite(r)) or not np.all(np.isfinite(Jc)):
                raise _Failure(Status.DIVERGED, f"the successive approximation diverged at iteration {it} (non-finite residual)")
            try:
                step = np.linalg.solve(Jc, r)
            except np.linalg.LinAlgError:
                raise _Failure(Status.DIVERGED, f"singular generalised HJB at iteration {it}: the policy is not admissible")
            c = c - step
            if not np.all(np.isfinite(c)) or np.max(np.abs(c)) > 1e12:
                raise _Failure(Status.DIVERGED, f"the successive approximation diverged at iteration {it}")
            small_step = np.max(np.abs(step)) <= self.tol * (1 + np.max(np.abs(c))) * 10
            # An ill-conditioned basis leaves round-off in the step; a residual at the
            # round-off level is converged whatever the step says.
            if rnorm <= 1e3 * self.tol * scale and (small_step or rnorm <= self.tol * scale):
                self._check_admissible(problem, sysm, rho, c, "the converged value function")
                return c, it, float(np.max(np.abs(sysm.evaluate(c, rho)[0])))
        raise _Failure(Status.NOT_CONVERGED,
                       f"the successive approximation did not converge in {self.max_iter} iterations "
                       f"(projected residual {rnorm:.3e}); raise max_iter or lower the degree")

    @staticmethod
    def _check_admissible(problem, sysm, rho, c, what):
        """For regulators: V ≥ 0 at the nodes and a Hurwitz linearisation of the feedback at 0."""
        if not problem.is_regulator:
            return
        V = np.asarray(sysm.values(c, rho)).ravel()
        if np.min(V) < -1e-9 * max(1.0, np.max(np.abs(V))):
            raise _Failure(Status.NOT_STABILISING,
                           f"{what} gives a value function that is negative on the domain (min {np.min(V):.3g}): "
                           "the control is not stabilising on the domain")
        n = problem.n
        phi = [0.5 * (u.low + u.high) for u in problem.uncertain]
        x0 = np.concatenate([np.zeros(n), phi])
        P2 = 0.5 * np.asarray(sysm.value_fns["d2V"](x0, rho, c))[:n, :n]
        d = problem.linear_quadratic_data(rho, phi)
        A_cl = d.A - 0.5 * problem.discount * np.eye(n) - d.B @ np.linalg.solve(problem.control_weight, d.B.T @ P2)
        if np.max(np.linalg.eigvals(A_cl).real) >= 0:
            raise _Failure(Status.NOT_STABILISING,
                           f"{what} is not stabilising: its linearisation at 0 has eigenvalues "
                           f"{np.round(np.linalg.eigvals(A_cl), 4).tolist()}")

    def _finish(self, problem, sysm, rho, c, nit, rnorm) -> HJBSolution:
        _, dr_dc, dr_drho, I, dI_dc, dI_drho = sysm.evaluate(c, rho)
        lam = np.linalg.solve(dr_dc.T, dI_dc)
        grad = dI_drho - lam @ dr_drho
        V = GalerkinValue(problem, rho, c, sysm.exponents, sysm.bubble_kind, sysm.value_fns)
        Xr = residual_samples(problem)
        res = float(np.sqrt(np.mean(hjb_residual(problem, rho, V, Xr) ** 2)))
        info = {"basis_size": len(c), "quadrature_nodes": sysm.n_nodes, "projected_residual": rnorm,
                "even_basis": self._use_even(problem), "degree": self.degree, "quadrature_order": self._order()}
        msg = (f"converged in {nit} iterations; {len(c)} basis functions, {sysm.n_nodes} quadrature nodes; "
               f"RMS HJB residual {res:.3g} on samples of ω")
        return HJBSolution(problem, rho, I, grad, V, res, True, Status.CONVERGED, msg,
                           False, self.name, nit=nit, info=info)

    # ------------------------------------------------------------------ simultaneous
    def simultaneous_formulation(self, problem: Problem, rho0) -> SimultaneousNLP:
        """z = c (and a Lyapunov certificate); h(ρ, z) = r(c, ρ), the projected HJB.

        The start is the converged SGA solution at ρ0. The projected HJB has other,
        non-stabilising roots; for regulators a Lyapunov certificate that the feedback's
        linearisation at 0 is Hurwitz excludes them. ``finish`` re-solves from the LQR
        start at ρ* and compares the coefficients.
        """
        self.check_applicable(problem)
        rho0 = problem.check_rho(rho0)
        start = self.solve(problem, rho0)
        if not start.success:
            raise SolverNotApplicableError(f"galerkin: no solution at rho0 to start from: {start.message}")
        sysm = self._system(problem)
        s = problem.symbolic
        nb, n = len(sysm.exponents), problem.n
        c = ca.SX.sym("c", nb)
        r, I = sysm.residual(c, s.rho)
        # Precondition: r̃ = J0⁻¹ r with J0 = ∂r/∂c at the start. The feasible set is the
        # same, but the monomial basis's ill-conditioning no longer reaches IPOPT.
        J0 = sysm.evaluate(start.value_function.coefficients, rho0)[1]
        r = ca.DM(np.linalg.inv(J0)) @ r
        z, z0, zlo, cons, ineq = c, list(start.value_function.coefficients), [-np.inf] * nb, [r], None
        if problem.is_regulator:
            ineq = sysm.values(c, s.rho).T  # V ≥ 0 at the quadrature nodes
            # A Lyapunov certificate that the feedback's linearisation at 0 is Hurwitz:
            # A_cl Y + Y A_clᵀ + I = 0 with Y = LLᵀ. A PSD solution exists only for a
            # Hurwitz A_cl, so this excludes the non-stabilising roots of r = 0.
            phi_mid = [0.5 * (u.low + u.high) for u in problem.uncertain]
            x0 = ca.DM(np.concatenate([np.zeros(n), phi_mid]))
            P2 = 0.5 * sysm.value_fns["d2V"](x0, s.rho, c)[:n, :n]
            A, B = (ca.substitute(e, s.phi, ca.DM(phi_mid)) if problem.p else e for e in s.lq_expressions[:2])
            Rinv = ca.DM(np.linalg.inv(problem.control_weight))
            A_cl = A - 0.5 * problem.discount * ca.DM.eye(n) - B @ Rinv @ B.T @ P2
            il, iu = np.tril_indices(n), np.triu_indices(n)
            lv = ca.SX.sym("L", len(il[0]))
            L = ca.SX.zeros(n, n)
            for k, (a, b) in enumerate(zip(*il)):
                L[a, b] = lv[k]
            Y = L @ L.T
            lyap = A_cl @ Y + Y @ A_cl.T + ca.DM.eye(n)
            cons.append(ca.vertcat(*[lyap[a, b] for a, b in zip(*iu)]))
            f0 = ca.Function("acl", [s.rho, c], [A_cl])
            A0 = np.asarray(f0(rho0, start.value_function.coefficients))
            Y0 = sla.solve_continuous_lyapunov(A0, -np.eye(n))
            z = ca.vertcat(c, lv)
            z0 += np.linalg.cholesky(Y0)[il].tolist()
            zlo += np.where(il[0] == il[1], 0.0, -np.inf).tolist()

        def finish(rho, z):
            sol = self.solve(problem, rho)
            if not sol.success:
                return sol
            cz = np.asarray(z[:nb])
            gap = float(np.max(np.abs(sol.value_function.coefficients - cz)) / (1 + np.max(np.abs(cz))))
            if gap > 1e-6:
                return HJBSolution(problem, sol.rho, sol.integral_V, sol.grad_integral_V, sol.value_function,
                                   sol.residual, False, "not_stabilising",
                                   "the simultaneous NLP reached a root of the projected HJB that is not the "
                                   f"stabilising one (coefficients differ by {gap:.2e})", False, self.name)
            return sol

        # Exact Hessians of the projected HJB are strongly indefinite away from the start and
        # let IPOPT's first steps jump to other roots; L-BFGS steps stay on the branch.
        return SimultaneousNLP(rho=s.rho, z=z, constraints=ca.vertcat(*cons), integral_V=I,
                               z0=np.array(z0), finish=finish, z_lower=np.array(zlo), inequalities=ineq,
                               ipopt_options={"hessian_approximation": "limited-memory"})


class _Failure(Exception):
    def __init__(self, status, message):
        super().__init__(message)
        self.status, self.message = status, message
