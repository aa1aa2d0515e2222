"""The open-loop trajectory-optimisation baseline."""

import dataclasses
import json

import numpy as np
import pytest

from codesign.cli import main
from codesign.hjb import GalerkinSolver, RiccatiSolver, TrajoptSolver
from codesign.outer import solve_nested, solve_simultaneous

from tolerances import FD_GRADIENT_RTOL, TRAJOPT_LQ_RTOL, TRAJOPT_PLANAR_J_TOL, TRAJOPT_PLANAR_RHO_TOL, TRAJOPT_SHOOTING_RTOL


@pytest.fixture(scope="module")
def galerkin10(planar):
    return solve_nested(planar, GalerkinSolver(degree=10))


@pytest.mark.parametrize("strategy", ["nested", pytest.param("simultaneous", marks=pytest.mark.slow)])
def test_planar_trajopt_reaches_the_galerkin_optimum(planar, galerkin10, strategy):
    run = solve_nested if strategy == "nested" else solve_simultaneous
    # the nested run is self-checked (its quadrature and time grid re-solved); the simultaneous one,
    # which reaches the same NLP, is not checked a second time
    res = run(planar, TrajoptSolver(), **({} if strategy == "nested" else {"check": None}))
    assert res.success, res.message
    assert abs(res.rho[0] - galerkin10.rho[0]) <= TRAJOPT_PLANAR_RHO_TOL
    assert abs(res.fun - galerkin10.fun) <= TRAJOPT_PLANAR_J_TOL


def test_envelope_gradient_matches_finite_differences(planar):
    s = TrajoptSolver(intervals=30, nodes_per_dim=4)
    h = 1e-5
    g = s.solve(planar, [1.7]).grad_integral_V[0]
    fd = (s.solve(planar, [1.7 + h]).integral_V - s.solve(planar, [1.7 - h]).integral_V) / (2 * h)
    assert g == pytest.approx(fd, rel=1e3 * FD_GRADIENT_RTOL)  # IPOPT's tol 1e-10 bounds the FD noise


def test_linear_quadratic_open_loop_cost_is_the_riccati_cost(msd):
    """Deterministic LQ: the optimal open-loop cost from x0 is x0ᵀPx0, and ∫ωV = tr(P)/3."""
    rho = [0.7, 0.8]
    exact = RiccatiSolver().solve(msd, rho)
    ol = TrajoptSolver().solve(msd, rho)
    assert ol.success
    X = ol.value_function.nodes
    np.testing.assert_allclose(ol.value_function.values, exact.value_function.value(X), rtol=TRAJOPT_LQ_RTOL)
    assert ol.integral_V == pytest.approx(exact.integral_V, rel=TRAJOPT_LQ_RTOL)
    np.testing.assert_allclose(ol.grad_integral_V, exact.grad_integral_V, rtol=1e-4)


def _deterministic_lq_ball(d=2, R=2.0, gamma=1.0):
    """ẋ = ρu in a ball, cost ‖x‖² + ‖u‖², boundary cost kR²: V = k‖x‖² (paths never exit)."""
    from codesign import Ball, Problem

    def k(r, be):
        return (be.sqrt(gamma**2 + 4 * r[0] ** 2) - gamma) / (2 * r[0] ** 2)

    return Problem(name="det_lq_ball", n=d, m=d, domain=Ball(dim=d, radius=R), drift=lambda x, r, be: be.zeros(d),
                   input_matrix=lambda x, r, be: r[0] * be.eye(d), state_cost=lambda x, r, be: be.sum(x * x),
                   terminal_cost=lambda x, r, be: k(r, be) * R**2, control_weight=np.eye(d).tolist(),
                   discount=gamma, rho0=[1.0], rho_lower=[0.1], rho_upper=[5.0],
                   exact_value=lambda x, r, be: k(r, be) * be.sum(x * x))


def test_exit_time_shooting_matches_the_closed_form():
    pb = _deterministic_lq_ball()
    s = TrajoptSolver(nodes_per_dim=4)
    sol = s.solve(pb, [1.3])
    assert sol.success and "RK4" in sol.message
    X = sol.value_function.nodes
    np.testing.assert_allclose(sol.value_function.values, pb.evaluate("exact_value", X, [1.3]), rtol=TRAJOPT_SHOOTING_RTOL)
    h = 1e-5
    fd = (s.solve(pb, [1.3 + h]).integral_V - s.solve(pb, [1.3 - h]).integral_V) / (2 * h)
    assert sol.grad_integral_V[0] == pytest.approx(fd, rel=1e-4)


def test_stochastic_sample_average_gradient_matches_finite_differences():
    """The open-loop sample average on the stochastic LQR (d = 2): L-BFGS to tol 1e-8, so 1e-3."""
    from codesign.loading import load_problem

    pb = load_problem("stochastic_lqr", {"d": "2", "R": "1"})[0]
    s = TrajoptSolver(n_states=4, n_scenarios=3, intervals=60)
    sol = s.solve(pb, [0.8])
    assert sol.success and "Euler–Maruyama" in sol.message and sol.info["n_scenarios"] == 3
    h = 1e-4
    fd = (s.solve(pb, [0.8 + h]).integral_V - s.solve(pb, [0.8 - h]).integral_V) / (2 * h)
    assert sol.grad_integral_V[0] == pytest.approx(fd, rel=1e-3)


def test_cli_writes_the_open_loop_solution(tmp_path):
    assert main(["solve", "planar", "--solver", "trajopt", "--strategy", "nested", "--option", "nodes_per_dim=3",
                 "--option", "intervals=20", "--out", str(tmp_path)]) == 0
    sol = json.loads((tmp_path / "solution.json").read_text())
    vf = sol["value_function"]
    assert vf["kind"] == "trajopt" and len(vf["nodes"]) == 9 and len(vf["controls"][0]) == 21


def test_an_nlp_too_large_to_build_is_refused(slqr5, tmp_path, capsys):
    code = main(["solve", "stochastic_lqr", "--solver", "trajopt", "--strategy", "nested", "--option",
                 "n_states=5000", "--option", "n_scenarios=64", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and "NLP variables" in err and "lower" in err and "Traceback" not in err


# ---------------------------------------------------------------------- what an open-loop result rests on
def test_a_coarse_quadrature_is_named_unverified(planar):
    """4 initial states put J 4% high; the independent rule of 4 nodes per dimension shows it."""
    from codesign.outer import solve_nested

    res = solve_nested(planar, TrajoptSolver(nodes_per_dim=2))
    assert res.status == "unverified"
    assert "not confirmed by its quadrature" in res.message
    assert res.extra["self_check"]["open_loop"]["failed"] == ["quadrature"]


def test_a_coarse_time_grid_is_checked_not_replayed(planar):
    """8 intervals: J +0.02%, within the time-grid check's tolerance; the replay, which would drift
    by e^(λT) on this unstable plant, is skipped and says why."""
    from codesign.outer import solve_nested

    res = solve_nested(planar, TrajoptSolver(intervals=8))
    check = res.extra["self_check"]
    grid = check["open_loop"]["parts"]["discretisation"]
    if res.success:
        assert abs(grid["relative_difference"]) <= check["tolerance"]
    else:
        assert "discretisation" in check["open_loop"]["failed"]
    assert "replay skipped" in check["open_loop"]["parts"]["replay"]["skipped"]
    assert check["open_loop"]["parts"]["replay"]["amplification"] > 100


@pytest.mark.slow  # about 2 minutes
def test_inverted_pendulum_trajopt_agrees_with_galerkin():
    """problems/inverted_pendulum.py (unstable, sin θ, a vector design): trajopt with the defaults is
    a success, and its J agrees with Galerkin-12's within 1e-6 (measured 1.1e-7)."""
    from codesign.hjb import GalerkinSolver
    from codesign.loading import load_problem
    from codesign.outer import solve_nested

    pb, _ = load_problem("inverted_pendulum")
    gal = solve_nested(pb, GalerkinSolver(degree=12))
    # trajopt's own nested run, started at Galerkin's optimum (from rho0 it takes longer to the same point)
    traj = solve_nested(dataclasses.replace(pb, rho0=gal.rho), TrajoptSolver())
    assert traj.success, traj.message
    assert gal.success
    assert abs(traj.fun / gal.fun - 1) < 1e-6
    assert np.allclose(traj.rho, gal.rho, rtol=1e-5)
