"""The self-check: a result whose feedback does not realise the cost V̂ predicts is
not reported as a success."""

import json

import numpy as np
import pytest

from codesign.outer.polish import Polish

from codesign.cli import main
from codesign.errors import UsageError
from codesign.hjb import GalerkinSolver, PINNSolver, RiccatiSolver
from codesign.outer import solve_nested, solve_simultaneous
from codesign.loading import load_problem
from codesign.selfcheck import SelfCheck, check_solution
from tolerances import NOISY_OSCILLATOR_J_069, NOISY_OSCILLATOR_J_RTOL, SELFCHECK_ACCURATE_AGREEMENT


def test_an_accurate_solution_passes_and_records_both_numbers(planar):
    res = solve_nested(planar, GalerkinSolver(degree=10))
    chk = res.extra["self_check"]
    assert res.success and res.status == "success" and chk["passed"]
    assert abs(chk["realised"] - chk["predicted"]) <= SELFCHECK_ACCURATE_AGREEMENT * chk["predicted"]
    assert chk["samples"] == 64 and "self-check passed" in res.message


def test_the_lqr_of_a_linearisation_is_caught_on_a_nonlinear_plant(planar):
    """Its V = xᵀPx predicts 5.49/4 for ∫ωV at ρ = 2.42; its feedback realises about 13% less."""
    res = solve_nested(planar, RiccatiSolver(linearize=True))
    chk = res.extra["self_check"]
    assert not res.success and res.status == "unverified" and not chk["passed"]
    assert chk["relative_difference"] < -0.05
    assert f"{chk['realised']:.6g}" in res.message and f"{chk['predicted']:.6g}" in res.message


def test_an_under_trained_algorithm_1_run_is_not_a_success(planar):
    """200 epochs of a small network: the run ends, but V̂ is far from the cost its feedback realises
    (the polish is not let solve the network again beyond its reach, which would train it on)."""
    res = solve_simultaneous(planar, PINNSolver(epochs=200, seed=0, design={"warmup": 50}, network={"hidden": (8, 8)},
                                                collocation={"n_interior": 100}, stop={"enabled": False}),
                             polish=Polish(recentre=0))
    chk = res.extra["self_check"]
    assert not res.success and res.status == "unverified" and not chk["passed"]
    assert abs(chk["relative_difference"]) > chk["tolerance"]


def test_exact_solutions_skip_the_simulation(slqr5):
    res = solve_nested(slqr5, RiccatiSolver())
    assert res.success and res.extra["self_check"] == "exact solution"


def test_the_check_on_a_stochastic_problem_allows_for_its_monte_carlo_error(slqr5):
    """The Riccati feedback is exact: the paired difference is Monte Carlo and time-step error only."""
    sol = RiccatiSolver().solve(slqr5, [0.97324755131957])
    out = check_solution(slqr5, sol.rho, sol.value_function, SelfCheck(seed=1))
    assert out.samples == SelfCheck().paths == 128  # paths, for a stochastic problem
    assert out.passed and out.standard_error > 0
    assert abs(out.realised - out.predicted) <= 0.02 * out.predicted + 2 * out.standard_error


def test_the_martingale_control_variate_has_mean_zero_and_removes_most_of_the_noise(slqr5):
    """Σ e^{−γt}∂ₓV̂ᵀσΔW over each path has mean zero (to 3 standard errors), and for the exact V
    (the Riccati solution) cost − V(x₀) − martingale varies far less than cost − V(x₀)."""
    from codesign.simulation import simulate

    sol = RiccatiSolver().solve(slqr5, [0.97324755131957])
    sim = simulate(slqr5, sol.rho, sol.value_function, samples=512, seed=3, dt=2e-3)
    X0, w0, cost = sim.trajectories
    N, mart = len(cost), sim.martingale
    assert mart.shape == cost.shape and np.all(np.isfinite(mart)) and np.std(mart) > 0
    assert abs(mart.mean()) <= 3 * np.std(mart, ddof=1) / np.sqrt(N)
    raw = N * w0 * (cost - sol.value_function.value(X0))
    assert np.std(raw - N * w0 * mart) <= 0.25 * np.std(raw)


def test_the_cli_reports_unverified_with_exit_1_and_can_skip_the_check(tmp_path):
    base = ["solve", "planar", "--solver", "lqr", "--strategy", "nested", "--option", "linearize=true"]
    assert main(base + ["--out", str(tmp_path / "a")]) == 1
    rec = json.loads((tmp_path / "a" / "result.json").read_text())
    assert rec["status"] == "unverified" and rec["success"] is False and not rec["self_check"]["passed"]
    assert main(base + ["--check", "enabled=false", "--out", str(tmp_path / "b")]) == 0
    assert main(base + ["--check", "tolerance=0.5", "--out", str(tmp_path / "c")]) == 0
    assert main(base + ["--check", "samples=1", "--out", str(tmp_path / "d")]) == 2
    assert main(base + ["--check", "nonsense=1", "--out", str(tmp_path / "e")]) == 2


@pytest.mark.parametrize("bad", [{"samples": 1}, {"paths": 0}, {"tolerance": 0.0}, {"tolerance": float("nan")}, {"dt": -1.0},
                                 {"horizon": float("inf")}])
def test_bad_settings_are_refused(bad):
    with pytest.raises(UsageError):
        SelfCheck(**bad)


def test_the_check_sees_a_feedback_that_diverges(planar):
    """A feedback 25 times too strong and of the wrong sign: a cost thousands of times V̂, never a pass."""
    sol = GalerkinSolver(degree=4).solve(planar, [2.0])
    vf = sol.value_function

    class Flipped(type(vf)):
        def gradient(self, X):
            return -50.0 * super().gradient(X)

    flipped = Flipped(planar, vf.rho, vf.coefficients, vf.exponents, vf.bubble_kind, vf._fns)
    out = check_solution(planar, [2.0], flipped, SelfCheck(samples=8))
    assert not out.passed and (not np.isfinite(out.realised) or out.realised > 100 * out.predicted)


def test_state_dependent_noise_is_simulated_point_by_point():
    """Multiplicative noise dX = u dt + s·X dW on (−1, 1) with the exact V = a x², u = −a x and
    L = a(a − s²)x² (the HJB: ½s²x²·2a + L − a²x² = 0), M = a on the boundary. The realised cost
    must be V's (Euler–Maruyama at dt = 2e-3 biases it by about a·dt ≈ 0.4%); σ taken as
    constant (its value at 0 is 0) would realise 1.875x² instead of 2x², 6% low."""
    from codesign import Ball, Problem
    from codesign.hjb.lqr.quadratic_value import QuadraticValue

    a, s = 2.0, 0.5
    pb = Problem(name="geometric_noise", n=1, m=1, domain=Ball(dim=1, radius=1.0),
                 drift=lambda x, rho, be: be.zeros(1), input_matrix=lambda x, rho, be: be.eye(1),
                 state_cost=lambda x, rho, be: a * (a - s**2) * x[0] * x[0], control_weight=np.eye(1),
                 rho0=[1.0], rho_lower=[0.5], rho_upper=[2.0],
                 diffusion=lambda x, rho, be: s * be.vector([x[0]]).reshape((1, 1)),
                 terminal_cost=lambda x, rho, be: a + 0 * x[0])
    vf = QuadraticValue(1, None, {(): (np.array([[a]]), 0.0)})
    out = check_solution(pb, [1.0], vf, SelfCheck(tolerance=0.01, horizon=3.0))
    assert out.passed, out.message
    assert abs(out.relative_difference) <= 0.01


class _TorchQuadratic:
    """V = k(ρ₀)‖x‖² of the stochastic LQR at a fixed design ρ₀, as a torch value function
    (the design check runs for networks): exact at ρ₀, whichever ρ₀ it is."""

    def __new__(cls, problem, rho0):
        import torch

        from codesign.hjb.base import TorchValueFunction

        X1 = np.eye(problem.n)[:1]
        k = float(problem.V_exact(X1, rho0)[0])

        class V(TorchValueFunction):
            def torch_value(self, rho, x):
                return k * (x * x).sum(1)

            def value(self, X):
                return k * (np.asarray(X) ** 2).sum(1)

            def gradient(self, X):
                return 2 * k * np.asarray(X)

            def hessian(self, X):
                return np.broadcast_to(2 * k * np.eye(problem.n), (len(X), problem.n, problem.n))

            def to_dict(self):
                return {"kind": "test"}

        del torch
        return V()


def test_the_paths_design_gradient_is_dV_drho_by_the_envelope_theorem(slqr5):
    """Each path's Σ e^{−γt}∂_ρH Δt + e^{−γτ}∂_ρM has mean ∂_ρV(x₀) for the exact V: against the
    closed form's ρ-derivative (central difference of V_exact), within 3 standard errors plus
    the Euler–Maruyama and stride error (1% of it)."""
    from codesign.simulation import simulate

    rho = np.array([0.8])
    sim = simulate(slqr5, rho, _TorchQuadratic(slqr5, rho), samples=512, seed=5, dt=2e-3, design_gradient=True)
    X0, w0, _ = sim.trajectories
    G = sim.design_gradient[:, 0]
    h = 1e-6
    want = (slqr5.V_exact(X0, rho + h) - slqr5.V_exact(X0, rho - h)) / (2 * h)
    N = len(G)
    se = np.std(N * w0 * (G - want), ddof=1) / np.sqrt(N)
    assert abs(np.sum(w0 * G) - np.sum(w0 * want)) <= 3 * se + 0.01 * abs(np.sum(w0 * want))
    assert abs(np.sum(w0 * want)) > 10 * se  # the test can tell a wrong gradient


def test_a_network_exact_at_a_design_that_is_not_optimal_fails_the_design_check(slqr5):
    """V exact at ρ = 0.6 passes the cost comparison but not the design check (ρ* = 0.97325);
    at ρ* the design check passes."""
    off = check_solution(slqr5, [0.6], _TorchQuadratic(slqr5, [0.6]), SelfCheck())
    assert abs(off.relative_difference) <= 0.02 + 2 * off.standard_error / off.predicted
    assert not off.passed and off.design_gain > 0.02 and off.design_gradient[0] < 0
    assert "design check failed" in off.message
    at = check_solution(slqr5, [0.97324755131957], _TorchQuadratic(slqr5, [0.97324755131957]), SelfCheck())
    assert at.passed and at.design_gain <= 0.02, at.message
    assert abs(at.design_gradient[0]) <= 3 * at.design_gradient_se[0] + 0.01


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_algorithm_1_on_the_noisy_oscillator_is_polished_to_the_reference(seed):
    """problems/noisy_oscillator.py: the network's ∂V̂/∂ρ has the wrong sign and Algorithm 1
    ends on the lower bound (0.1), 7% above the optimum; the stochastic polish follows the
    closed loop's measured dJ/dρ from there (codesign.outer.stochastic_polish), each solve
    finished by L-BFGS (codesign.hjb.pinn.finish). The reference is finite differences
    (benchmarks/noisy_oscillator_reference.py: ρ* = 0.6964 at h = 0.01, 0.695 extrapolated;
    J at 0.69 extrapolated 2.2617, tolerances.py; Galerkin-8: 0.69406, 2.25732). The required
    result: success, ρ within 0.02 and J within 0.5%. Measured 2026-12-21, seed 0:
    ρ = 0.6874, J = 2.26338 (+0.07%), 392 s."""
    pb = load_problem("noisy_oscillator")[0]
    res = solve_simultaneous(pb, PINNSolver(seed=seed))
    assert res.extra["polish"]["kind"] == "stochastic" and len(res.extra["polish"]["steps"]) >= 3
    assert res.success, res.message
    assert abs(res.rho[0] - 0.695) <= 0.02, res.rho
    assert abs(res.fun / NOISY_OSCILLATOR_J_069 - 1) <= NOISY_OSCILLATOR_J_RTOL, res.fun


@pytest.mark.slow
def test_a_nested_pinn_run_on_the_noisy_oscillator_reaches_the_reference():
    """The nested strategy with the PINN, its inner d∫ωV/dρ measured on the closed loop and
    each inner solve finished by L-BFGS, then the stochastic polish. Measured 2026-12-21:
    ρ = 0.6934, J = 2.26570 (+0.18%), success, 17 min beside other runs."""
    pb = load_problem("noisy_oscillator")[0]
    res = solve_nested(pb, PINNSolver(seed=0))
    assert res.success, res.message
    assert abs(res.rho[0] - 0.695) <= 0.02, res.rho
    assert abs(res.fun / NOISY_OSCILLATOR_J_069 - 1) <= NOISY_OSCILLATOR_J_RTOL, res.fun
