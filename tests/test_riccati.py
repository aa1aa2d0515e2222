"""The closed-form LQR solver against closed forms and finite differences."""

import numpy as np
import pytest
import scipy.integrate as si

from codesign import Box, Problem, SolverNotApplicableError, UncertainParameter, linear_quadratic
from codesign.hjb import RiccatiSolver
from codesign.loading import load_problem
from conftest import k_closed_form
from tolerances import EXACT_RESIDUAL, FD_GRADIENT_RTOL, RICCATI_CLOSED_FORM


@pytest.mark.parametrize("d,R", [(1, 2.0), (2, 1.0), (5, 2.0), (10, 4.0)])  # d = 1: the drift stays (N, 1)
@pytest.mark.parametrize("rho", [0.3, 0.97, 3.1])
def test_stochastic_lqr_matches_closed_form_k(d, R, rho):
    pb = load_problem("stochastic_lqr", {"d": str(d), "R": str(R)})[0]
    sol = RiccatiSolver().solve(pb, [rho])
    k = k_closed_form(rho)
    P = np.array(sol.info["P"])
    np.testing.assert_allclose(P, k * np.eye(d), atol=RICCATI_CLOSED_FORM, rtol=RICCATI_CLOSED_FORM)
    assert abs(sol.info["c"]) < RICCATI_CLOSED_FORM
    assert abs(sol.integral_V - k * d * R**2 / (d + 2)) < RICCATI_CLOSED_FORM * max(1, sol.integral_V)
    assert sol.exact and sol.success and sol.residual < EXACT_RESIDUAL
    X = pb.sample(np.random.default_rng(0), 50)
    np.testing.assert_allclose(sol.value(X), pb.evaluate("exact_value", X, [rho]), rtol=1e-10)
    np.testing.assert_allclose(sol.policy(X), -k * rho * X, rtol=1e-9, atol=1e-12)


def _fd(fun, rho, h=1e-5):
    rho = np.asarray(rho, float)
    g = np.zeros_like(rho)
    for i in range(len(rho)):
        e = np.zeros_like(rho)
        e[i] = h
        g[i] = (fun(rho + e) - fun(rho - e)) / (2 * h)
    return g


@pytest.mark.parametrize("name,params,rho,solver", [
    ("stochastic_lqr", {"d": "5", "R": "2"}, [1.3], RiccatiSolver()),
    ("stochastic_lqr", {"d": "3", "R": "1", "gamma": "0.3", "p": "2"}, [0.7], RiccatiSolver()),
    ("mass_spring_damper", {}, [0.8, 1.7], RiccatiSolver()),
    ("mass_spring_damper", {"damping": "0.0"}, [2.0, 0.3], RiccatiSolver()),
    ("planar", {}, [2.2], RiccatiSolver(linearize=True)),
])
def test_gradient_matches_finite_differences(name, params, rho, solver):
    pb = load_problem(name, params)[0]
    sol = solver.solve(pb, rho)
    fd = _fd(lambda r: solver.solve(pb, r).integral_V, rho)
    np.testing.assert_allclose(sol.grad_integral_V, fd, rtol=FD_GRADIENT_RTOL, atol=1e-9)
    fdJ = _fd(lambda r: solver.solve(pb, r).J, rho)
    np.testing.assert_allclose(sol.grad_J, fdJ, rtol=FD_GRADIENT_RTOL, atol=1e-9)


def _scalar_uncertain(low=0.5, high=1.5):
    # ẋ = a x + ρ u, a ~ U[low, high], cost x² + u², V = P(a) x² with
    # 2aP − ρ²P² + 1 = 0, P = (a + √(a² + ρ²)) / ρ².
    return linear_quadratic(
        A=lambda rho, be: be.matrix([[0.0]]), B=lambda rho, be: be.matrix([[rho[0]]]),
        Q=lambda rho, be: be.eye(1), name="scalar_uncertain", n=1, m=1, domain=Box((-1.0,), (1.0,)),
        control_weight=[[1.0]], rho0=[1.0], rho_lower=[0.1], rho_upper=[5.0],
        uncertain=(UncertainParameter("a", low, high),),
    )


def test_uncertain_parameters_are_averaged_over_phi():
    base = _scalar_uncertain()
    # drift a·x with a the appended state component x[1]
    pb = Problem(**{**{f: getattr(base, f) for f in base.__dataclass_fields__},
                    "drift": lambda x, rho, be: be.vector([x[1] * x[0]])})
    rho = 1.7
    exact = si.quad(lambda a: (a + np.sqrt(a**2 + rho**2)) / rho**2, 0.5, 1.5)[0] / 1.0 * (1 / 3)
    sol = RiccatiSolver(phi_order=12).solve(pb, [rho])
    assert abs(sol.integral_V - exact) < 1e-12
    X = np.array([[0.5, 0.8]])
    assert abs(sol.value(X)[0] - 0.25 * (0.8 + np.sqrt(0.64 + rho**2)) / rho**2) < 1e-12
    fd = _fd(lambda r: RiccatiSolver(phi_order=12).solve(pb, r).integral_V, [rho])
    np.testing.assert_allclose(sol.grad_integral_V, fd, rtol=FD_GRADIENT_RTOL)


def test_nonlinear_problem_is_refused_unless_linearized(planar):
    with pytest.raises(SolverNotApplicableError, match="linearize=true"):
        RiccatiSolver().solve(planar, [2.0])
    sol = RiccatiSolver(linearize=True).solve(planar, [2.0])
    assert not sol.exact and sol.status == "approximation" and "approximation" in sol.message
    assert sol.residual > 0.1  # the linearisation does not solve the nonlinear HJB


def test_inconsistent_dirichlet_data_is_refused():
    base = load_problem("stochastic_lqr", {"d": "2", "R": "1"})[0]
    fields = {f: getattr(base, f) for f in base.__dataclass_fields__}
    fields["terminal_cost"] = lambda x, rho, be: 1.0 + 0.0 * rho[0]
    pb = Problem(**fields)
    with pytest.raises(SolverNotApplicableError, match="Dirichlet data"):
        RiccatiSolver().solve(pb, [1.0])
    approx = RiccatiSolver(linearize=True).solve(pb, [1.0])
    assert not approx.exact


def test_unstabilisable_design_is_a_failed_solution_not_a_crash():
    # An undamped spring with no actuator (gain b = 0) cannot be stabilised.
    und = load_problem("mass_spring_damper", {"damping": "0.0"})[0]
    fields = {f: getattr(und, f) for f in und.__dataclass_fields__}
    fields.update(rho_lower=[0.01, -1.0])
    sol = RiccatiSolver().solve(Problem(**fields), [1.0, 0.0])
    assert not sol.success and sol.status == "failed" and "stabilis" in sol.message
    assert np.isnan(sol.integral_V)


def test_non_uniform_weighting_uses_its_moments(msd):
    # ω ∝ x1² on [−1, 1]²: E_ω[x1²] = E[x1⁴]/E[x1²] = 3/5, E_ω[x2²] = 1/3, E_ω[x1x2] = 0.
    fields = {f: getattr(msd, f) for f in msd.__dataclass_fields__}
    fields["weighting"] = lambda x, be: x[0] ** 2
    pb = Problem(**fields)
    np.testing.assert_allclose(pb.second_moment(), np.diag([0.6, 1 / 3]), atol=1e-13)
    sol = RiccatiSolver().solve(pb, [0.8, 1.1])
    P = np.array(sol.info["P"])
    assert abs(sol.integral_V - (0.6 * P[0, 0] + P[1, 1] / 3)) < 1e-13
    from codesign.hjb import GalerkinSolver
    g = GalerkinSolver(degree=2).solve(pb, [0.8, 1.1])
    assert abs(g.integral_V - sol.integral_V) < 1e-11
    np.testing.assert_allclose(g.grad_integral_V, sol.grad_integral_V, rtol=1e-8)


def test_large_simultaneous_nlp_warns_of_its_cost_and_still_solves():
    """Above n = 20 the Riccati-constrained NLP warns (its cost grows like n⁵) and points to
    nested; it still returns the nested (exact) optimum."""
    from codesign.outer import solve_nested, solve_simultaneous
    pb = load_problem("stochastic_lqr", {"d": "21", "R": "4"})[0]
    with pytest.warns(RuntimeWarning, match="nested strategy"):
        sim = solve_simultaneous(pb, RiccatiSolver())
    ref = solve_nested(pb, RiccatiSolver())
    assert sim.success and sim.rho[0] == pytest.approx(ref.rho[0], rel=1e-6)


def test_a_simultaneous_nlp_estimated_over_its_limit_is_refused_with_the_estimate(tmp_path, capsys):
    """d = 200 was estimated at about 390000 s and started anyway; now exit 2
    with the estimate, the nested alternative and the option that forces it."""
    from codesign.cli import main

    rc = main(["solve", "stochastic_lqr", "--param", "d=200", "--solver", "lqr", "--strategy", "simultaneous",
               "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 2 and "about 390000 s" in err and "strategy nested" in err and "simultaneous_limit_s" in err


@pytest.mark.parametrize("name", ["load_positioning", "planar", "nevistic_primbs", "stochastic_lqr"])
def test_riccati_sensitivity_matches_finite_differences(name):
    """∂P/∂ρ from the Lyapunov equation, and the Cholesky factor's derivative, against central
    differences of the Schur-method CARE; the Newton–Kleinman warm start against the Schur method."""
    from codesign.hjb.lqr.sensitivity import cholesky_sensitivity, riccati_sensitivity

    pb, _ = load_problem(name)
    rho = np.asarray(pb.rho0, float)
    P, dP = riccati_sensitivity(pb, rho)
    L, dL = cholesky_sensitivity(P, dP)
    np.testing.assert_allclose(L @ L.T, P, rtol=1e-12, atol=1e-12 * np.abs(P).max())
    for k in range(pb.l):
        h = 1e-6 * max(1.0, abs(rho[k]))
        e = np.zeros(pb.l)
        e[k] = h
        Pp, Pm = riccati_sensitivity(pb, rho + e)[0], riccati_sensitivity(pb, rho - e)[0]
        scale = np.abs(dP[k]).max()
        assert np.abs((Pp - Pm) / (2 * h) - dP[k]).max() <= FD_GRADIENT_RTOL * scale
        dL_fd = (np.linalg.cholesky(Pp) - np.linalg.cholesky(Pm)) / (2 * h)
        assert np.abs(dL_fd - dL[k]).max() <= FD_GRADIENT_RTOL * np.abs(dL[k]).max()
    moved = rho * 1.01
    cold = riccati_sensitivity(pb, moved)
    warm = riccati_sensitivity(pb, moved, guess=P)
    np.testing.assert_allclose(warm[0], cold[0], rtol=0, atol=1e-11 * np.abs(cold[0]).max())
    np.testing.assert_allclose(warm[1], cold[1], rtol=0, atol=1e-10 * np.abs(cold[1]).max())
