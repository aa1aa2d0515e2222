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

⟨a, b⟩ = ∫ ω a b is computed exactly from monomial moments where the problem is polynomial
in the state, else by tensor Gauss cubature (``quadrature_order`` nodes per coordinate,
default ⌈(3·degree + 5)/2⌉, exact for polynomial integrands of that order) or, where that
would not fit, a scrambled Sobol' set with its error estimated (:mod:`.galerkin_plan`).
The basis is of total degree ≤ ``degree`` or, with ``index_set="hyperbolic"``, the
hyperbolic cross Π(1 + e_i) ≤ degree + 1 (Kalise & Kunisch 2018), which grows far slower
with the dimension.

dJ/dρ is exact for the projected equations: with r(c*, ρ) = 0 and I(c, ρ) = ⟨1, V_c⟩,
dI/dρ = ∂I/∂ρ − λᵀ ∂r/∂ρ with ∂r/∂cᵀ λ = ∂I/∂c (implicit differentiation; CasADi AD).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Literal, Optional, final

import numpy as np

from ...domains import Ball, Box
from ...errors import SettingError, SolverNotApplicableError
from ...heartbeat import stage
from ...problem import Problem
from ...vocabulary import InnerStatus
from ...settings import check_choices
from ..base import AlgebraicSolver, HJBSolution, SimultaneousNLP, residual_samples
from .basis import GalerkinValue, is_symmetric, monomial_exponents
from .exact import MomentSystem
from .lsq import (RELATIVE_RESIDUAL, LeastSquaresSystem, checked_root, lsq_points,
                           spurious_root_message)
from .nodal import NumericNodalSystem
from .plan import Plan, basis_size, plan, refuse_basis_size
from .simultaneous import galerkin_simultaneous
from .system import build_system, sobol_rule
from ..lqr.riccati import discounted_care, lqr_gain

__all__ = ["GalerkinSolver", "GalerkinValue", "monomial_exponents"]

#: Compiled projected systems kept per solver (one per problem).
_CACHED_SYSTEMS = 4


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
    index_set
        ``total`` (total degree ≤ degree) or ``hyperbolic`` (Π(1 + e_i) ≤ degree + 1).
    integration
        ``auto``, ``exact``, ``tensor`` or ``sobol`` (see the module docstring); the choice
        made is in ``solution.info["integration"]``.
    quadrature_order
        Tensor nodes per coordinate; default ⌈(3·degree + 5)/2⌉.
    sobol_points
        Points of the Sobol' rule; default the power of two ≥ 16 per basis function, ≥ 4096.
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

    Examples
    --------
    >>> import codesign
    >>> res = codesign.solve("planar", codesign.GalerkinSolver(degree=6))
    >>> round(float(res.rho[0]), 3)      # the published degree-6 optimum: 2.117
    2.117
    """

    degree: int = 8
    basis: Literal["auto", "even", "full"] = "auto"
    index_set: Literal["total", "hyperbolic"] = "total"
    integration: Literal["auto", "exact", "tensor", "sobol"] = "auto"
    quadrature_order: Optional[int] = None
    sobol_points: Optional[int] = None
    phi_degree: int = 2
    tol: float = 1e-12
    max_iter: int = 50
    warm_start: bool = False

    name = "galerkin"
    #: The compiled systems of the most recent problems (at most ``_CACHED_SYSTEMS``).
    _cache: OrderedDict = field(init=False, repr=False, compare=False, default_factory=OrderedDict)
    _lsq: OrderedDict = field(init=False, repr=False, compare=False, default_factory=OrderedDict)
    #: The integration plans of the most recent problems.
    _plans: OrderedDict = field(init=False, repr=False, compare=False, default_factory=OrderedDict)

    # ------------------------------------------------------------------ set-up
    def __post_init__(self):
        """Settings that no problem could make right are refused when the solver is built."""
        if not isinstance(self.degree, int) or self.degree < 1:
            raise SettingError(f"galerkin: degree must be a positive integer, got {self.degree!r}")
        check_choices(self, "galerkin")
        if self.quadrature_order is not None and self.quadrature_order < 1:
            raise SettingError("galerkin: quadrature_order must be ≥ 1")
        if self.sobol_points is not None and (not isinstance(self.sobol_points, int) or self.sobol_points < 16):
            raise SettingError(f"galerkin: sobol_points must be an integer ≥ 16, got {self.sobol_points!r}")

    def check_applicable(self, problem: Problem) -> None:
        if problem.is_regulator and self.degree < 2:
            raise SolverNotApplicableError("galerkin: a regulator needs degree ≥ 2 (V is at least quadratic at 0)")
        if not problem.is_regulator:
            bdeg = self._bubble_degree(problem)
            if self.degree < bdeg:
                raise SolverNotApplicableError(
                    f"galerkin: on this domain the boundary factor has degree {bdeg}, so degree must be ≥ {bdeg} "
                    f"(got {self.degree})"
                )
        self._plan(problem)  # refuses bases that are too large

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

    def _exponents(self, problem: Problem) -> list:
        degrees = self._degrees(problem, self._use_even(problem))
        phi_degree = self.phi_degree if problem.p else 0
        limit = self.degree + 1 if self.index_set == "hyperbolic" else None
        refuse_basis_size(problem, basis_size(problem.n, degrees, problem.p, phi_degree, limit), self.degree)
        return monomial_exponents(problem.n, degrees, problem.p, phi_degree, hyperbolic=limit)

    def _tensor_nodes(self, problem: Problem) -> int:
        q = self._order()
        nodes = q ** problem.n if isinstance(problem.domain, Box) else q ** (problem.n - 1) * 2 * q
        return nodes * q ** problem.p

    def _plan(self, problem: Problem) -> Plan:
        return _cached(self._plans, problem, lambda: self._make_plan(problem))

    def _make_plan(self, problem: Problem) -> Plan:
        exps = self._exponents(problem)
        if not exps:
            raise SolverNotApplicableError(f"galerkin: degree {self.degree} leaves no basis functions")
        return plan(problem, exps, len(exps), self.integration, self._tensor_nodes(problem), self.sobol_points,
                    self.degree)

    def _sizes(self, problem: Problem):
        """(basis size, nodes) of the chosen integration (nodes 0 for exact); refuses what does not fit."""
        p = self._plan(problem)
        return p.basis_size, p.nodes

    def _use_even(self, problem: Problem) -> bool:
        if self.basis != "auto":
            return self.basis == "even"
        return is_symmetric(problem)

    def _system(self, problem: Problem) -> object:
        return _cached(self._cache, problem, lambda: self._build(problem))

    def _build(self, problem: Problem):
        p = self._plan(problem)
        exps = self._exponents(problem)
        info = {"integration": p.integration, "integration_reason": p.reason}
        if p.integration == "exact":
            system = MomentSystem(problem, exps, p.data, check_order=self._order(), universe=p.universe)
            system.info.update(info)
            return system
        if p.integration == "tensor":
            q = self._order()
            X, w = problem.aug_domain.quadrature(q)
            rule = (X, w, problem.omega_quadrature(q)[1])
            info["quadrature_order"] = q
        else:
            rule = sobol_rule(problem, p.nodes)
        info["quadrature_nodes"] = p.nodes
        if not problem.is_stochastic:
            return NumericNodalSystem(problem, exps, rule, info)
        return build_system(problem, exps, rule, info)

    # ------------------------------------------------------------------ solve
    def _initial_gain(self, problem: Problem, rho) -> np.ndarray:
        d = problem.linear_quadratic_data(rho, problem.uncertain_midpoint)
        try:
            P = discounted_care(d, problem.control_weight, problem.discount, regularisation=1e-12)
        except (np.linalg.LinAlgError, ValueError):
            raise _Failure(InnerStatus.NOT_STABILISING,
                           "no stabilising initial control: the linearisation at 0 is not stabilisable, so "
                           "the LQR gain cannot start the successive approximation")
        return lqr_gain(problem, d.B, P)

    def solve(self, problem: Problem, rho, warm_start: Optional[HJBSolution] = None) -> HJBSolution:
        self.check_applicable(problem)
        rho = problem.check_rho(rho)
        stage(f"galerkin at ρ = {np.round(rho, 6).tolist()}: the initial control" if _is_cached(self._cache, problem)
              else f"galerkin: building the degree-{self.degree} system")
        sysm = self._system(problem)
        try:
            c, nit, rnorm = self._iterate(problem, sysm, rho, warm_start)
        except _Failure as e:
            return HJBSolution.failed(problem, rho, e.status, e.message, self.name)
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
            r0, J0 = (np.asarray(v) for v in sysm.policy_evaluation(rho, K))
            try:
                c = -np.linalg.solve(J0, r0.ravel())
            except np.linalg.LinAlgError:
                raise _Failure(InnerStatus.NOT_STABILISING,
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
            stage(f"galerkin at ρ = {np.round(rho, 6).tolist()}: iteration {it} of at most {self.max_iter}, "
                  f"projected residual {rnorm:.3e}")
            if not np.all(np.isfinite(r)) or not np.all(np.isfinite(Jc)):
                raise _Failure(InnerStatus.DIVERGED, f"the successive approximation diverged at iteration {it} (non-finite residual)")
            try:
                step = np.linalg.solve(Jc, r)
            except np.linalg.LinAlgError:
                raise _Failure(InnerStatus.DIVERGED, f"singular generalised HJB at iteration {it}: the policy is not admissible")
            c = c - step
            if not np.all(np.isfinite(c)) or np.max(np.abs(c)) > 1e12:
                raise _Failure(InnerStatus.DIVERGED, f"the successive approximation diverged at iteration {it}")
            small_step = np.max(np.abs(step)) <= self.tol * (1 + np.max(np.abs(c))) * 10
            # An ill-conditioned basis leaves round-off in the step; a residual at the
            # round-off level is converged whatever the step says.
            if rnorm <= 1e3 * self.tol * scale and (small_step or rnorm <= self.tol * scale):
                self._check_admissible(problem, sysm, rho, c, "the converged value function")
                return c, it, float(np.max(np.abs(sysm.evaluate(c, rho)[0])))
        raise _Failure(InnerStatus.NOT_CONVERGED,
                       f"the successive approximation did not converge in {self.max_iter} iterations "
                       f"(projected residual {rnorm:.3e}); raise max_iter or lower the degree")

    @staticmethod
    def _check_admissible(problem, sysm, rho, c, what):
        """For regulators: V ≥ 0 at the nodes and a Hurwitz linearisation of the feedback at 0."""
        if not problem.is_regulator:
            return
        V = sysm.check_values(c, rho)
        if np.min(V) < -1e-9 * max(1.0, np.max(np.abs(V))):
            raise _Failure(InnerStatus.NOT_STABILISING,
                           f"{what} gives a value function that is negative on the domain (min {np.min(V):.3g}): "
                           "the control is not stabilising on the domain")
        n = problem.n
        phi = [0.5 * (u.low + u.high) for u in problem.uncertain]
        x0 = np.concatenate([np.zeros(n), phi])
        P2 = 0.5 * np.asarray(sysm.value_fns["d2V"](x0, rho, c))[:n, :n]
        d = problem.linear_quadratic_data(rho, phi)
        A_cl = d.A - 0.5 * problem.discount * np.eye(n) - d.B @ np.linalg.solve(problem.control_weight, d.B.T @ P2)
        if np.max(np.linalg.eigvals(A_cl).real) >= 0:
            raise _Failure(InnerStatus.NOT_STABILISING,
                           f"{what} is not stabilising: its linearisation at 0 has eigenvalues "
                           f"{np.round(np.linalg.eigvals(A_cl), 4).tolist()}")

    def _checked_root(self, problem, sysm, rho, c, Xr):
        """:func:`~.galerkin_lsq.checked_root` with this solver's cached least-squares systems."""
        def admissible(coefficients):
            try:
                self._check_admissible(problem, sysm, rho, coefficients, "the least-squares value function")
            except _Failure as e:
                return e.message
            return None

        return checked_root(problem, sysm, rho, c, Xr, lambda: self._least_squares(problem, sysm), admissible)

    def _least_squares(self, problem, sysm):
        return _cached(self._lsq, problem,
                       lambda: LeastSquaresSystem(problem, sysm.exponents, lsq_points(len(sysm.exponents))))

    def _finish(self, problem, sysm, rho, c, nit, rnorm) -> HJBSolution:
        Xr = residual_samples(problem)
        c, V, res, rel, lsq, stationarity = self._checked_root(problem, sysm, rho, c, Xr)
        _, dr_dc, dr_drho, I, dI_dc, dI_drho = sysm.evaluate(c, rho)
        if stationarity is not None:  # c solves ∇_cΦ = 0, not the projected equations
            _, dr_dc, dr_drho = stationarity
        lam = np.linalg.solve(dr_dc.T, dI_dc)
        grad = dI_drho - lam @ dr_drho
        if not np.isfinite(res):  # f, g, σ or L̂ not finite somewhere on 𝕏
            return HJBSolution(problem=problem, rho=rho, integral_V=I, grad_integral_V=grad, value_function=V,
                               residual=res, status=InnerStatus.FAILED,
                               message=f"converged in {nit} iterations, but the HJB residual is non-finite on samples "
                               "of ω: the problem's functions are not finite somewhere on the domain",
                               solver=self.name, nit=nit)
        info = {"basis_size": len(c), "quadrature_nodes": sysm.n_nodes, "projected_residual": rnorm,
                "even_basis": self._use_even(problem), "degree": self.degree, "index_set": self.index_set,
                "relative_residual": rel, **sysm.info}
        if lsq is not None:
            info["least_squares"] = lsq
        if rel > RELATIVE_RESIDUAL:
            return HJBSolution(problem=problem, rho=rho, integral_V=I, grad_integral_V=grad, value_function=V,
                               residual=res, status=InnerStatus.NOT_CONVERGED,
                               message=spurious_root_message(rnorm, rel, res, lsq), solver=self.name, nit=nit,
                               info=info)
        if sysm.integration == "sobol":
            # two estimates, the larger reported: the first-order effect of the rule on c and ∫ωV
            # (its two half-nets), and ∫ωV of the same V on an independently scrambled set
            info.update(sysm.error_estimate(c, rho))
            X2, _, w2 = sobol_rule(problem, sysm.n_nodes, seed=1)
            I2 = float(w2 @ V.value(X2))
            info["integral_independent_rule"] = I2
            info["integral_error_estimate"] = max(info["integral_error_estimate"], abs(I - I2))
        how = (f"exact integrals ({sysm.info['monomials']} monomials)" if sysm.integration == "exact"
               else f"{sysm.n_nodes} {sysm.integration} nodes")
        msg = (f"converged in {nit} iterations; {len(c)} basis functions, {how}; "
               f"RMS HJB residual {res:.3g} on samples of ω ({rel:.2%} of the equation's terms)")
        if lsq is not None:
            msg += (f"; the projected equations' root left {lsq['root_relative_residual']:.1%}, so c minimises the "
                    f"squared residual on {lsq['points']} Sobol' points")
        return HJBSolution(problem=problem, rho=rho, integral_V=I, grad_integral_V=grad, value_function=V,
                           residual=res, status=InnerStatus.CONVERGED, message=msg, solver=self.name, nit=nit,
                           info=info)

    def nested_ipopt_options(self) -> dict:
        """J and dJ/dρ are exact for the projected equations up to round-off. Where IPOPT reaches
        that floor before its ``tol``, its line search backtracks through designs whose J differs
        in round-off only (load_positioning_sized at degree 10: 964 trials in one iteration, and
        a run of over 50 minutes). So a line search takes its trial after four backtracking
        steps (a step there moves ρ by about 1e-8), and three consecutive acceptable iterates
        whose J changed by at most 1e-12 (relative) end the run, as solved to acceptable level."""
        return {"acceptable_iter": 3, "acceptable_obj_change_tol": 1e-12, "accept_after_max_steps": 4}

    # ------------------------------------------------------------------ simultaneous
    def simultaneous_formulation(self, problem: Problem, rho0) -> SimultaneousNLP:
        """z = c (and a Lyapunov certificate); h(ρ, z) = r(c, ρ), the projected HJB
        (:func:`~codesign.hjb.galerkin.simultaneous.galerkin_simultaneous`)."""
        self.check_applicable(problem)
        rho0 = problem.check_rho(rho0)
        start = self.solve(problem, rho0)
        if not start.success:
            raise SolverNotApplicableError(f"galerkin: no solution at rho0 to start from: {start.message}")
        return galerkin_simultaneous(problem, self._system(problem), start, rho0,
                                     lambda rho: self.solve(problem, rho))


def _is_cached(store: OrderedDict, problem: Problem) -> bool:
    hit = store.get(id(problem))
    return hit is not None and hit[0] is problem


def _cached(store: OrderedDict, problem: Problem, build):
    """``build()`` for ``problem``, kept in ``store`` (the last :data:`_CACHED_SYSTEMS` problems)."""
    if _is_cached(store, problem):
        store.move_to_end(id(problem))
        return store[id(problem)][1]
    value = build()
    store[id(problem)] = (problem, value)
    while len(store) > _CACHED_SYSTEMS:
        store.popitem(last=False)
    return value


class _Failure(Exception):
    def __init__(self, status, message):
        super().__init__(message)
        self.status, self.message = status, message
