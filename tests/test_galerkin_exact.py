"""The Galerkin solver's exact integration, sparse bases and Sobol' rule, beyond d = 5."""

import importlib.util
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from codesign import Ball, Box
from codesign.errors import SolverNotApplicableError
from codesign.hjb import GalerkinSolver
from codesign.hjb.galerkin.moments import uniform_moments
from codesign.hjb.galerkin.polynomial import NotPolynomial, expand
from codesign.loading import load_problem
from codesign.outer import solve_nested, solve_simultaneous

from tolerances import EXACT_VS_TENSOR_RTOL

_spec = importlib.util.spec_from_file_location("mixed_quartic", Path(__file__).parents[1] / "problems" / "mixed_quartic.py")
mq = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(mq)


@pytest.mark.parametrize("domain", [Box((-1.0, -0.5, 0.0), (1.0, 2.0, 3.0)), Ball(3, 1.7)])
def test_monomial_moments_match_a_cubature_that_is_exact_for_them(domain):
    """Closed-form E[x^e] against the tensor (box) or product (ball) rule of order 8, which
    integrates every monomial of degree ≤ 15 exactly (per coordinate on the box, in total on the ball)."""
    X, w = domain.quadrature(8)
    E = np.array([e for e in np.ndindex(7, 7, 7) if sum(e) <= 12])
    ref = np.array([w @ np.prod(X**e, axis=1) for e in E])
    np.testing.assert_allclose(uniform_moments(domain, E), ref, rtol=1e-11, atol=1e-13)


def test_expansion_is_exact_and_refuses_what_is_not_polynomial():
    x, rho = ca.SX.sym("x", 2), ca.SX.sym("rho", 1)
    e = (x[0] * rho[0] + ca.sin(rho[0])) ** 3 / rho[0] - x[1] ** 2 * x[0] / 4 + ca.exp(rho[0])
    (p,) = expand([e], x, rho)
    F = ca.Function("F", [x, rho], [e])
    r = 1.3
    Xs = np.random.default_rng(0).uniform(-2, 2, (20, 2))
    coef = {k: float(ca.Function("c", [rho], [ca.SX(v)])(r)) for k, v in p.items()}
    for xx in Xs:
        val = sum(c * xx[0] ** (k % 64) * xx[1] ** (k // 64) for k, c in coef.items())
        assert abs(val - float(F(xx, r))) < 1e-11 * (1 + abs(val))
    for bad, what in [(ca.cos(x[0]), "cos"), (1 / (1 + x[0]), "division"), (ca.sqrt(x[1]), "sqrt"),
                      (x[0] ** 2.5, "power")]:
        with pytest.raises(NotPolynomial, match=what):
            expand([bad], x, rho)


@pytest.mark.parametrize(("name", "params", "degree"), [("planar", {}, 8), ("load_positioning", {}, 4),
                                                         ("stochastic_lqr", {"d": "3"}, 4),
                                                         ("planar_uncertain", {}, 4)])
def test_exact_integration_agrees_with_the_tensor_rule(name, params, degree):
    pb = load_problem(name, params)[0]
    ex = GalerkinSolver(degree=degree).solve(pb, pb.rho0)
    te = GalerkinSolver(degree=degree, integration="tensor").solve(pb, pb.rho0)
    assert ex.success and te.success
    assert ex.info["integration"] == "exact" and te.info["integration"] == "tensor"
    assert abs(ex.integral_V / te.integral_V - 1) < EXACT_VS_TENSOR_RTOL
    np.testing.assert_allclose(ex.grad_integral_V, te.grad_integral_V, rtol=1e-8,
                               atol=1e-10 * np.max(np.abs(te.grad_integral_V)))
    np.testing.assert_allclose(ex.value_function.coefficients, te.value_function.coefficients, rtol=1e-7,
                               atol=1e-9 * np.max(np.abs(te.value_function.coefficients)))


def test_non_polynomial_problems_use_a_rule_and_say_why():
    pb = load_problem("nevistic_primbs", {})[0]
    sol = GalerkinSolver(degree=2).solve(pb, [2.0])
    assert sol.info["integration"] == "tensor" and "cos" in sol.info["integration_reason"]
    with pytest.raises(SolverNotApplicableError, match="needs a polynomial problem"):
        GalerkinSolver(degree=2, integration="exact").solve(pb, [2.0])


def test_sobol_rule_recovers_a_value_in_the_basis():
    """V* = (x1²/2 + x2²)/ρ lies in the degree-2 span and solves the HJB pointwise, so any rule
    (here 4096 scrambled Sobol' points) gives it."""
    pb = load_problem("nevistic_primbs", {})[0]
    sol = GalerkinSolver(degree=2, integration="sobol").solve(pb, [2.0])
    assert sol.success and sol.info["integration"] == "sobol" and sol.info["quadrature_nodes"] == 4096
    X = pb.sample(np.random.default_rng(0), 1000)
    np.testing.assert_allclose(sol.value(X), pb.V_exact(X, [2.0]), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("points", [1024, 4096])
def test_sobol_error_estimate_bounds_the_error(points):
    """Planar degree 6 (V not in the basis) on a Sobol' rule against the exact integration:
    the reported estimate is within a factor 3 of the error (measured 0.7–1.5×)."""
    pb = load_problem("planar", {})[0]
    exact = GalerkinSolver(degree=6).solve(pb, [2.0])
    sol = GalerkinSolver(degree=6, integration="sobol", sobol_points=points).solve(pb, [2.0])
    err, est = abs(sol.integral_V - exact.integral_V), sol.info["integral_error_estimate"]
    assert sol.success and est > 0
    assert est / 3 < err < 3 * est


def test_hyperbolic_cross_basis():
    """Π(1 + e_i) ≤ degree + 1: for an even degree-4 regulator basis {x_i², x_i⁴, x_i x_j}."""
    pb = load_problem("problems/mixed_quartic.py", {"d": "6"})[0]
    sol = GalerkinSolver(degree=4, index_set="hyperbolic").solve(pb, [1.3])
    assert sol.info["basis_size"] == 6 + 6 + 15
    # it lacks x_i² x_j², which V* = W(Qx)/ρ has: an approximation (∫ωV measured 1.2% low), not V*,
    # whose HJB residual (22% of the equation's terms) is too large to call it converged
    assert not sol.success and sol.status == "not_converged" and "basis too coarse" in sol.message
    X = pb.sample(np.random.default_rng(0), 2000)
    Ve = pb.V_exact(X, [1.3])
    assert np.linalg.norm(sol.value_function.value(X) - Ve) / np.linalg.norm(Ve) > 1e-2
    assert abs(sol.integral_V / (mq.constant(6) / 1.3) - 1) < 0.05
    lqr = load_problem("stochastic_lqr", {"d": "6", "R": "2"})[0]  # V − M is the bubble: in any basis
    s2 = GalerkinSolver(degree=4, index_set="hyperbolic").solve(lqr, [1.0])
    Xb = lqr.sample(np.random.default_rng(0), 500)
    np.testing.assert_allclose(s2.value(Xb), lqr.V_exact(Xb, [1.0]), rtol=1e-9, atol=1e-10)


def test_mixed_quartic_closed_form():
    """The converse-HJB construction: V* solves the HJB to round-off, and ∫ωV* = C/ρ."""
    from codesign.hjb.base import hjb_residual

    pb = load_problem("problems/mixed_quartic.py", {"d": "5"})[0]
    Q = mq.mixing_matrix(5)
    np.testing.assert_allclose(Q @ Q.T, np.eye(5), atol=1e-14)

    class Exact:
        def gradient(self, X):
            return pb.dV_exact(X, [1.7])

        def value(self, X):
            return pb.V_exact(X, [1.7])

    X = pb.sample(np.random.default_rng(3), 3000)
    assert np.max(np.abs(hjb_residual(pb, [1.7], Exact(), X))) < 1e-12
    assert np.min(pb.L(X, [1.7])) >= 0
    Xq, wq = pb.domain.quadrature(4)  # degree-4 V: the order-4 Gauss rule is exact
    assert abs(wq @ pb.V_exact(Xq, [1.0]) - mq.constant(5)) < 1e-13


@pytest.mark.parametrize("d", [8, pytest.param(10, marks=pytest.mark.slow)])
def test_nested_galerkin_reaches_the_closed_form_optimum_in_high_dimension(d):
    """Degree 4, nested, ρ within 1e-4 (relative) of the closed form."""
    pb = load_problem("problems/mixed_quartic.py", {"d": str(d)})[0]
    res = solve_nested(pb, GalerkinSolver(degree=4), check=None)
    rho_star, J_star = mq.optimum(d)
    assert res.success, res.message
    assert abs(res.rho[0] / rho_star - 1) < 1e-4
    assert abs(res.fun / J_star - 1) < 1e-8
    assert res.solution.info["integration"] == "exact"


def test_simultaneous_galerkin_in_six_dimensions():
    pb = load_problem("problems/mixed_quartic.py", {"d": "6"})[0]
    res = solve_simultaneous(pb, GalerkinSolver(degree=4), check=None)
    assert res.success, res.message
    assert abs(res.rho[0] / mq.optimum(6)[0] - 1) < 1e-6


def test_exact_integration_with_a_polynomial_weighting():
    """ω ∝ (x1² + ½) on planar's square: the exact ω-moments against the tensor rule's."""
    from codesign import Problem

    planar = load_problem("planar", {})[0]
    fields = {f: getattr(planar, f) for f in planar.__dataclass_fields__}
    fields["weighting"] = lambda x, be: x[0] ** 2 + 0.5
    pb = Problem(**fields)
    ex = GalerkinSolver(degree=6).solve(pb, [2.0])
    te = GalerkinSolver(degree=6, integration="tensor").solve(pb, [2.0])
    assert ex.info["integration"] == "exact"
    assert abs(ex.integral_V / te.integral_V - 1) < EXACT_VS_TENSOR_RTOL
    np.testing.assert_allclose(ex.grad_integral_V, te.grad_integral_V, rtol=1e-8)
    unweighted = GalerkinSolver(degree=6).solve(planar, [2.0])
    assert abs(ex.integral_V / unweighted.integral_V - 1) > 1e-3  # the weighting matters


def test_sobol_rule_in_six_dimensions_recovers_the_closed_form():
    """A deterministic problem on a Sobol' rule (the NumPy nodal system): V* = W(Qx)/ρ is in the
    degree-4 span and solves the HJB pointwise, so the coefficients are exact for any rule; ∫ωV
    carries the rule's integration error, which the reported estimate covers."""
    pb = load_problem("problems/mixed_quartic.py", {"d": "6"})[0]
    sol = GalerkinSolver(degree=4, integration="sobol").solve(pb, [1.3])
    ref = GalerkinSolver(degree=4).solve(pb, [1.3])
    assert sol.success and sol.info["integration"] == "sobol"
    np.testing.assert_allclose(sol.value_function.coefficients, ref.value_function.coefficients, rtol=1e-8,
                               atol=1e-10)
    err = abs(sol.integral_V - mq.constant(6) / 1.3)
    assert err <= 1.5 * sol.info["integral_error_estimate"]
