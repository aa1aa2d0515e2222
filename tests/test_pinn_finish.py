"""The L-BFGS finish of a fixed-design PINN solve (codesign/hjb/pinn/finish.py), against
closed forms and an independent finite-difference reference."""

import pytest

from codesign.hjb import PINNSolver
from codesign.hjb.pinn.finish import TARGET
from codesign.loading import load_problem

from tolerances import FINISHED_VALUE_RTOL, NOISY_OSCILLATOR_J_069, NOISY_OSCILLATOR_J_RTOL, REFINED_VALUE_RTOL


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


def test_the_finish_points_outnumber_the_weights_within_their_memory():
    """On fewer points than weights L-BFGS fits the points' own noise: the finish takes as many
    points as the network has weights, at least 4 · n_interior, at most MAX_ENTRIES' worth."""
    from codesign.hjb.pinn import finish as F
    from codesign.hjb.pinn.trainer import Trainer

    for d, hidden in ((3, (16, 16)), (20, (64, 64, 64))):
        pb = load_problem("mixed_quartic", {"d": str(d)})[0]
        tr = Trainer(PINNSolver(seed=0, network={"hidden": hidden}), pb, [1.0])
        weights = sum(p.numel() for p in tr.net.parameters())
        assert F.finish_points(tr) == max(weights, 4 * 1000)
    cap = int(F.MAX_ENTRIES // (pb.n_aug * 3 * 64))
    assert F.finish_points(Trainer(PINNSolver(seed=0, collocation={"n_interior": 10 ** 6}), pb, [1.0])) == cap


@pytest.fixture(scope="module")
def quartic3():
    return load_problem("mixed_quartic", {"d": "3"})[0]


def test_a_network_moved_to_another_design_is_refined_there(quartic3):
    """A network trained at ρ = 1 and evaluated at 1.05 (as the polish does) is fitted there by
    the finish: its held-out residual reaches the finish's target and its error against the
    closed form V* = W(Qx)/ρ is at most half what it was and within REFINED_VALUE_RTOL; the
    solution given is not changed, and a second refinement does nothing."""
    solver = PINNSolver(seed=0, inner={"epochs": 600, "finish_iterations": 0})
    moved = solver.solution_at(solver.solve(quartic3, [1.0]), [1.05])
    before = moved.info["value_rel_l2_error"]
    done = PINNSolver(seed=0).refined(moved)
    rec = done.info["finish"]
    assert rec["applied"] and rec["kept"] and rec["rho"] == [1.05], rec
    assert rec["held_out_relative_after"] <= TARGET < rec["held_out_relative_before"], rec
    assert done.info["value_rel_l2_error"] <= min(REFINED_VALUE_RTOL, before / 2), (before, done.info)
    assert moved.value_function.net is not done.value_function.net
    assert moved.info["value_rel_l2_error"] == before
    assert PINNSolver(seed=0).refined(done) is done
    assert PINNSolver(seed=0, inner={"finish_iterations": 0}).refined(moved) is moved


def test_algorithm_1_reports_the_network_refined_at_its_final_design(quartic3):
    """A short Algorithm 1 run leaves a residual above the refinement's start; the result's
    network is refined at its final (polished) design, its J and ∫ωV̂ are that network's, and
    the errors it reports are those of that network against the closed form."""
    from codesign.outer import solve_simultaneous

    res = solve_simultaneous(quartic3, PINNSolver(seed=0, epochs=500, stop={"enabled": False}))
    rec = res.solution.info["finish"]
    assert rec["kept"] and rec["rho"] == list(res.rho), rec
    assert rec["held_out_relative_after"] <= TARGET < rec["held_out_relative_before"], rec
    assert "refined at the design" in res.message
    assert res.integral_V == res.solution.integral_V and res.fun == res.solution.J
    assert res.extra["value_rel_l2_error"] == res.solution.info["value_rel_l2_error"] <= REFINED_VALUE_RTOL
