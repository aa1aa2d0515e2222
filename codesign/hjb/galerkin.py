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

import itertools
import math
import os
from dataclasses import dataclass, field
from typing import Optional

import casadi as ca
import numpy as np
import scipy.linalg as sla

from ..domains import Ball, Box, gauss_legendre_box
from ..errors import SolverNotApplicableError
from ..problem import Problem
from .base import HJBSolution, HJBSolver, SimultaneousNLP, ValueFunction, hjb_residual, residual_samples

__all__ = ["GalerkinSolver", "GalerkinValue", "monomial_exponents"]

#: Refuse to build a system whose quadrature × basis work exceeds this many entries.
MAX_WORK = 2e8
#: Peak memory of a build per entry of that work (nodes × basis × (n_aug + 1)): measured
#: 390–520 bytes on the stochastic LQR (d = 3…6, degree 2…6), mostly CasADi's per-node work
#: vectors of the mapped residual; 600 leaves a margin.
BYTES_PER_WORK_ENTRY = 600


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


def monomial_exponents(n: int, degrees, n_phi: int = 0, phi_degree: int = 0) -> list[tuple[int, ...]]:
    """Exponents of monomials in (x, φ): x-part of total degree in ``degrees``, φ-part ≤ ``phi_degree``.

    Sorted by degree, then lexicographically (descending), e.g. x1², x1x2, x2² for n = 2, degree 2.
    """
    out = []
    for d in sorted(set(degrees)):
        xs = sorted((e for e in itertools.product(range(d + 1), repeat=n) if sum(e) == d), reverse=True)
        for dp in range(phi_degree + 1):
            ps = sorted((e for e in itertools.product(range(dp + 1), repeat=n_phi) if sum(e) == dp),
                        reverse=True) if n_phi else [()]
            out.extend(ex + ep for ex in xs for ep in ps)
    return out


def _value_expression(problem: Problem, exps, c):
    """V = M + Σ c_j β(x) x^{e_j} as SX in (xa, ρ, c), the basis χ = β·x^e and the bubble kind."""
    s = problem.symbolic
    x, dom = s.x, problem.domain
    mono = ca.vertcat(*[_monomial(s.xa, e) for e in exps])
    if problem.is_regulator:
        bubble, kind = ca.SX(1.0), "none"
    elif isinstance(dom, Ball):
        xc = x - ca.DM(dom.center)
        bubble, kind = dom.radius**2 - ca.dot(xc, xc), "ball"
    else:
        bubble = ca.SX(1.0)
        for i in range(problem.n):
            bubble = bubble * (x[i] - dom.lower[i]) * (dom.upper[i] - x[i])
        kind = "box"
    chi = bubble * mono
    V = ca.dot(c, chi) + (s.M if s.M is not None else 0)
    return V, chi, kind


def _value_functions(problem: Problem, V, c) -> dict:
    """Compiled V, ∂ₓV and ∂²ₓV of (X, ρ, c), X the augmented state."""
    s = problem.symbolic
    xs = ca.SX.sym("X", problem.n_aug)
    Vx = ca.substitute(V, s.xa, xs) if problem.p else ca.substitute(V, s.x, xs)
    Hx = ca.hessian(Vx, xs)[0]
    return {"V": ca.Function("V", [xs, s.rho, c], [Vx]),
            "dV": ca.Function("dV", [xs, s.rho, c], [ca.gradient(Vx, xs)]),
            "d2V": ca.Function("d2V", [xs, s.rho, c], [Hx])}


def _count_monomials(n, degrees) -> int:
    return sum(math.comb(d + n - 1, n - 1) for d in set(degrees))


class GalerkinValue(ValueFunction):
    """V(x) = M(x; ρ) + Σ c_j β(x) x^{e_j}, evaluated through compiled CasADi functions."""

    def __init__(self, problem: Problem, rho, coefficients, exponents, bubble_kind: str, fns):
        self.problem = problem
        self.rho = np.asarray(rho, float)
        self.coefficients = np.asarray(coefficients, float)
        self.exponents = [tuple(e) for e in exponents]
        self.bubble_kind = bubble_kind
        self._fns = fns

    def _eval(self, name, X):
        pb = self.problem
        X = np.atleast_2d(np.asarray(X, float))
        out = np.asarray(self._fns[name](X.T, self.rho, self.coefficients))
        N = len(X)
        if name == "V":
            return out.reshape(N)
        if name == "dV":
            return out.T.reshape(N, pb.n_aug)
        return out.reshape(pb.n_aug, N, pb.n_aug).transpose(1, 0, 2)

    def value(self, X):
        return self._eval("V", X)

    def gradient(self, X):
        return self._eval("dV", X)

    def hessian(self, X):
        return self._eval("d2V", X)

    def to_dict(self):
        return {"kind": "galerkin", "rho": self.rho.tolist(), "coefficients": self.coefficients.tolist(),
                "exponents": [list(e) for e in self.exponents], "bubble": self.bubble_kind}

    @classmethod
    def from_dict(cls, d: dict, problem: Problem) -> "GalerkinValue":
        """Rebuild from :meth:`to_dict` (the basis is rebuilt from the exponents)."""
        exps = [tuple(e) for e in d["exponents"]]
        c = ca.SX.sym("c", len(exps))
        V, _, kind = _value_expression(problem, exps, c)
        if kind != d["bubble"]:
            raise ValueError(f"the saved Galerkin solution has a {d['bubble']!r} bubble, this problem needs {kind!r}")
        return cls(problem, d["rho"], d["coefficients"], exps, kind, _value_functions(problem, V, c))


@dataclass
class _System:
    """The compiled projected equations of one (problem, basis, quadrature)."""

    exponents: list
    bubble_kind: str
    n_nodes: int
    residual: ca.Function          # (c, ρ) -> r, I  (MX, for the simultaneous NLP)
    policy_evaluation: ca.Function  # (c, ρ, K) -> r_K (linear in c), ∂r_K/∂c
    values: ca.Function            # (c, ρ) -> V at the nodes
    value_fns: dict
    node_all: ca.Function          # per-node F, V and their c- and ρ-gradients, mapped over the nodes
    nodes: np.ndarray              # (n_aug, N)
    weights: np.ndarray            # (N,) projection weights (uniform law)
    omega_weights: np.ndarray      # (N,) weights of ω, for ∫ωV
    Psi: np.ndarray                # χ_n at the nodes, (nb, N)

    def evaluate(self, c, rho):
        """r, ∂r/∂c, ∂r/∂ρ, I, ∂I/∂c, ∂I/∂ρ in float64, from one mapped evaluation."""
        F, V, dFdc, dFdr, dVdr = (np.asarray(v) for v in self.node_all(self.nodes, rho, c))
        Pw = self.Psi * self.weights
        w = self.omega_weights
        return (Pw @ F.ravel(), Pw @ dFdc.T, Pw @ dFdr.T, float(w @ V.ravel()), self.Psi @ w, dVdr @ w)


@dataclass(frozen=True)
class GalerkinSolver(HJBSolver):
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
    _cache: dict = field(init=False, repr=False, compare=False, default_factory=dict)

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
        nb = _count_monomials(problem.n, self._degrees(problem, self._use_even(problem)))
        nb *= _count_monomials(problem.p, range(self.phi_degree + 1)) if problem.p else 1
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
        return _is_symmetric(problem)

    def _system(self, problem: Problem) -> _System:
        key = id(problem)
        hit = self._cache.get(key)
        if hit is not None and hit[0] is problem:
            return hit[1]
        system = self._build(problem)
        self._cache[key] = (problem, system)
        return system

    def _build(self, problem: Problem) -> _System:
        s = problem.symbolic
        n, p = problem.n, problem.p
        even = self._use_even(problem)
        exps = monomial_exponents(n, self._degrees(problem, even), p, self.phi_degree if p else 0)
        xa, x, rho = s.xa, s.x, s.rho
        dom = problem.domain
        c = ca.SX.sym("c", len(exps))
        V, chi, kind = _value_expression(problem, exps, c)
        dV = ca.gradient(V, x)
        Rinv = ca.DM(np.linalg.inv(problem.control_weight))
        G = s.g_phys @ Rinv @ s.g_phys.T
        gamma = problem.discount
        second = 0
        if s.sigma_phys is not None:
            H = ca.hessian(V, x)[0]
            second = 0.5 * ca.sum1(ca.sum2((s.sigma_phys @ s.sigma_phys.T) * H))
        F = second + ca.dot(s.f_phys, dV) - 0.25 * ca.bilin(G, dV, dV) + s.L - gamma * V
        # policy evaluation of u = −K x (linear in c), for the initial stabilising control
        K = ca.SX.sym("K", problem.m, n)
        u0 = -K @ x
        F0 = (second + ca.dot(s.f_phys + s.g_phys @ u0, dV) + ca.bilin(ca.DM(problem.control_weight), u0, u0)
              + s.L - gamma * V)

        # quadrature on 𝕏 × Φ
        q = self._order()
        Xq, wq = dom.quadrature(q)
        if p:
            Pq, wp = gauss_legendre_box([u.low for u in problem.uncertain], [u.high for u in problem.uncertain], q)
            Xq = np.hstack([np.repeat(Xq, len(Pq), axis=0), np.tile(Pq, (len(wq), 1))])
            wq = np.outer(wq, wp).ravel()
        N = len(wq)
        # ∫ω V uses ω = h·uniform; the projection ⟨·,·⟩ keeps the uniform weights.
        wI = wq * problem.weight_density(Xq)
        wI = wI / wI.sum()
        chi_f = ca.Function("chi", [xa], [chi])
        Psi = np.asarray(chi_f(Xq.T))  # (nb, N)
        Psi_w = ca.DM(Psi * wq[None, :])
        W = ca.DM(wI[None, :])

        node = ca.Function("node", [xa, rho, c], [F, V])
        node_all = ca.Function("node_all", [xa, rho, c],
                               [F, V, ca.gradient(F, c), ca.gradient(F, rho), ca.gradient(V, rho)]).map(N)
        node0 = ca.Function("node0", [xa, rho, c, K], [F0])
        cm, rm, Km = ca.MX.sym("c", len(exps)), ca.MX.sym("rho", problem.l), ca.MX.sym("K", problem.m, n)
        nodes = ca.DM(Xq.T)
        Fq, Vq = node.map(N)(nodes, rm, cm)
        F0q = node0.map(N)(nodes, rm, cm, Km)
        r = ca.mtimes(Psi_w, Fq.T)
        I = ca.mtimes(W, Vq.T)
        r0 = ca.mtimes(Psi_w, F0q.T)
        residual = ca.Function("galerkin_r", [cm, rm], [r, I])
        policy_eval = ca.Function("galerkin_pe", [cm, rm, Km], [r0, ca.jacobian(r0, cm)])
        values = ca.Function("galerkin_V", [cm, rm], [Vq])

        value_fns = _value_functions(problem, V, c)
        return _System(exps, kind, N, residual, policy_eval, values, value_fns,
                       node_all=node_all, nodes=Xq.T, weights=wq, omega_weights=wI, Psi=Psi)

    # ------------------------------------------------------------------ solve
    def _initial_gain(self, problem: Problem, rho) -> np.ndarray:
        phi = [0.5 * (u.low + u.high) for u in problem.uncertain]
        d = problem.linear_quadratic_data(rho, phi)
        Ag = d.A - 0.5 * problem.discount * np.eye(problem.n)
        try:
            P = sla.solve_continuous_are(Ag, d.B, d.Q + 1e-12 * np.eye(problem.n), problem.control_weight)
        except (np.linalg.LinAlgError, ValueError):
            raise _Failure("not_stabilising",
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
                raise _Failure("not_stabilising",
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
                raise _Failure("diverged", f"the successive approximation diverged at iteration {it} (non-finite residual)")
            try:
                step = np.linalg.solve(Jc, r)
            except np.linalg.LinAlgError:
                raise _Failure("diverged", f"singular generalised HJB at iteration {it}: the policy is not admissible")
            c = c - step
            if not np.all(np.isfinite(c)) or np.max(np.abs(c)) > 1e12:
                raise _Failure("diverged", f"the successive approximation diverged at iteration {it}")
            small_step = np.max(np.abs(step)) <= self.tol * (1 + np.max(np.abs(c))) * 10
            # An ill-conditioned basis leaves round-off in the step; a residual at the
            # round-off level is converged whatever the step says.
            if rnorm <= 1e3 * self.tol * scale and (small_step or rnorm <= self.tol * scale):
                self._check_admissible(problem, sysm, rho, c, "the converged value function")
                return c, it, float(np.max(np.abs(sysm.evaluate(c, rho)[0])))
        raise _Failure("not_converged",
                       f"the successive approximation did not converge in {self.max_iter} iterations "
                       f"(projected residual {rnorm:.3e}); raise max_iter or lower the degree")

    @staticmethod
    def _check_admissible(problem, sysm, rho, c, what):
        """For regulators: V ≥ 0 at the nodes and a Hurwitz linearisation of the feedback at 0."""
        if not problem.is_regulator:
            return
        V = np.asarray(sysm.values(c, rho)).ravel()
        if np.min(V) < -1e-9 * max(1.0, np.max(np.abs(V))):
            raise _Failure("not_stabilising",
                           f"{what} gives a value function that is negative on the domain (min {np.min(V):.3g}): "
                           "the control is not stabilising on the domain")
        n = problem.n
        phi = [0.5 * (u.low + u.high) for u in problem.uncertain]
        x0 = np.concatenate([np.zeros(n), phi])
        P2 = 0.5 * np.asarray(sysm.value_fns["d2V"](x0, rho, c))[:n, :n]
        d = problem.linear_quadratic_data(rho, phi)
        A_cl = d.A - 0.5 * problem.discount * np.eye(n) - d.B @ np.linalg.solve(problem.control_weight, d.B.T @ P2)
        if np.max(np.linalg.eigvals(A_cl).real) >= 0:
            raise _Failure("not_stabilising",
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
        return HJBSolution(problem, rho, I, grad, V, res, True, "converged", msg,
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


def _monomial(xa, e):
    term = ca.SX(1.0)
    for i, k in enumerate(e):
        if k:
            term = term * xa[i] ** k
    return term


def _is_symmetric(problem: Problem) -> bool:
    """f(−x) = −f(x), g(−x) = g(x), σσᵀ, L̂ and M even, on a domain symmetric about 0 (φ unchanged)."""
    dom = problem.domain
    if isinstance(dom, Box):
        if not np.allclose(np.array(dom.lower), -np.array(dom.upper)):
            return False
    elif np.any(np.array(dom.center) != 0):
        return False
    rng = np.random.default_rng(3)
    X = problem.sample(rng, 24)
    Xm = X.copy()
    Xm[:, : problem.n] *= -1
    rho = problem.rho0

    def close(a, b):
        return np.allclose(a, b, rtol=1e-10, atol=1e-12)

    ev = lambda f, Z: problem.evaluate(f, Z, rho)  # noqa: E731
    if not close(ev("drift", Xm), -ev("drift", X)):
        return False
    if not close(ev("input_matrix", Xm), ev("input_matrix", X)) or not close(ev("state_cost", Xm), ev("state_cost", X)):
        return False
    if problem.is_stochastic:
        s1, s2 = ev("diffusion", X), ev("diffusion", Xm)
        if not close(np.einsum("niw,njw->nij", s1, s1), np.einsum("niw,njw->nij", s2, s2)):
            return False
    if problem.terminal_cost is not None and not close(ev("terminal_cost", Xm), ev("terminal_cost", X)):
        return False
    return True
