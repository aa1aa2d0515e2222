"""The L-BFGS finish of a fixed-design PINN solve (codesign/hjb/pinn/finish.py), against
closed forms and an independent finite-difference reference."""

import pytest

from codesign.hjb import PINNSolver
from codesign.hjb.pinn.finish import TARGET
from codesign.loading import load_problem

from tolerances import FINISHED_VALUE_RTOL, NOISY_OSCILLATOR_J_069, NOISY_OSCILLATOR_J_RTOL


@pytest.fixture(scope="module")
def slqr3():
    return load_problem("stochastic_lqr", {"d": "3", "R": "1.5"})[0]


def test_the_finish_takes_a_short_solve_to_the_closed_form(slqr3):
    """300 Adam epochs leave V̂ about 2% off the Riccati value; the finish removes it."""
    short = PINNSolver(seed=0, inner={"epochs": 300, "finish_iterations": 0}).solve(slqr3, [1.2])
    done = PINNSolver(seed=0, inner={"epochs": 300}).solve(slqr3, [1.2])
    rec = done.info["finish"]
    assert rec["applied"] and rec["kept"], rec
    assert rec["held_out_relative_before"] > TARGET >= rec["held_out_relative_after"], rec
    assert short.info["value_rel_l2_error"] > 5 * FINISHED_VALUE_RTOL  # the finish had work to do
    assert done.info["value_rel_l2_error"] <= FINISHED_VALUE_RTOL, done.info
    assert done.info["control_rel_l2_error"] <= 2 * FINISHED_VALUE_RTOL, done.info


def test_no_finish_where_adam_meets_the_target(slqr3):
    """Where Adam's network already meets the target the solve is Adam's, bit for bit."""
    on = PINNSolver(seed=0, inner={"epochs": 1500}).solve(slqr3, [1.2])
    off = PINNSolver(seed=0, inner={"epochs": 1500, "finish_iterations": 0}).solve(slqr3, [1.2])
    assert on.info["finish"]["applied"] is False and on.info["finish"]["held_out_relative_before"] <= TARGET
    assert "finish" not in off.info
    assert on.integral_V == off.integral_V


def test_no_finish_with_the_hutchinson_estimate(slqr3):
    sol = PINNSolver(seed=0, inner={"epochs": 50}, loss={"laplacian": "hutchinson"}).solve(slqr3, [1.2])
    assert sol.info["finish"]["applied"] is False and "Hutchinson" in sol.info["finish"]["reason"]


def test_a_bad_finish_setting_is_refused():
    from codesign import SolverNotApplicableError

    with pytest.raises(SolverNotApplicableError, match="finish_iterations"):
        PINNSolver(inner={"finish_iterations": -1})


@pytest.mark.slow
def test_the_noisy_oscillator_near_its_optimum():
    """Adam alone ends 7% high at ρ = 0.69 (J 2.40–2.43); with the finish J is within 0.5% of
    the finite-difference reference (benchmarks/noisy_oscillator_reference.py's scheme,
    extrapolated from h = 0.04, 0.02, 0.01)."""
    pb = load_problem("noisy_oscillator")[0]
    sol = PINNSolver(seed=0).solve(pb, [0.69])
    J = sol.integral_V + 0.3 * 0.69 ** 2
    assert abs(J / NOISY_OSCILLATOR_J_069 - 1) <= NOISY_OSCILLATOR_J_RTOL, (J, sol.info["finish"])
