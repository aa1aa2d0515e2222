"""codesign simulate against closed forms."""

import json

import pytest

from codesign.cli import main
from codesign.hjb import RiccatiSolver, TrajoptSolver
from codesign.simulation import simulate

from tolerances import LQ_CLOSED_LOOP_RTOL, OPEN_LOOP_REPLAY_RTOL


def test_lq_closed_loop_cost_is_exact(msd):
    rho = [0.7, 0.8]
    sol = RiccatiSolver().solve(msd, rho)
    sim = simulate(msd, rho, sol.value_function, J_predicted=sol.J)
    assert sim.J_sim == pytest.approx(sol.J, rel=LQ_CLOSED_LOOP_RTOL)
    lo, hi = sim.J_sim_ci95
    assert lo <= sim.J_sim <= hi and hi - lo < 1e-6
    assert sim.fraction_reached_origin == 1.0


def test_stochastic_lqr_exact_cost_lies_in_the_monte_carlo_interval(slqr5):
    """Euler–Maruyama with exit detection, d = 5, Riccati feedback."""
    rho = [0.97324755131957]
    sol = RiccatiSolver().solve(slqr5, rho)
    sim = simulate(slqr5, rho, sol.value_function, J_predicted=sol.J, samples=2000, seed=0)
    lo, hi = sim.J_sim_ci95
    assert lo <= 2.76549088673297 <= hi
    assert hi - lo < 0.1 and sim.fraction_exited == 1.0


def test_open_loop_replay_reproduces_the_trajopt_cost(planar):
    sol = TrajoptSolver(nodes_per_dim=3).solve(planar, [2.0])
    sim = simulate(planar, [2.0], sol.value_function, J_predicted=sol.J)
    assert sim.J_sim == pytest.approx(sol.J, rel=OPEN_LOOP_REPLAY_RTOL)
    assert sim.n_trajectories == 9


def test_cli_simulate_writes_simulation_json(tmp_path):
    assert main(["solve", "mass_spring_damper", "--solver", "lqr", "--strategy", "nested",
                 "--out", str(tmp_path)]) == 0
    assert main(["simulate", str(tmp_path)]) == 0
    rec = json.loads((tmp_path / "simulation.json").read_text())
    assert {"J_sim", "J_sim_ci95", "J_predicted"} <= set(rec)
    assert len(rec["J_sim_ci95"]) == 2 and rec["J_sim"] == pytest.approx(rec["J_predicted"], rel=1e-7)
    assert (tmp_path / "trajectories.png").stat().st_size > 10_000


def test_cli_simulate_galerkin_result_reloads_coefficients(tmp_path):
    assert main(["solve", "planar", "--solver", "galerkin", "--strategy", "nested", "--option", "degree=6",
                 "--out", str(tmp_path)]) == 0
    assert main(["simulate", str(tmp_path)]) == 0
    rec = json.loads((tmp_path / "simulation.json").read_text())
    # a Galerkin feedback is admissible, so its closed loop costs at least the optimum, and it
    # predicts its own cost to the accuracy of degree 6 (measured 0.5%)
    assert 0 < rec["relative_difference"] < 0.02


@pytest.mark.parametrize("bad", [["simulate", "/nonexistent/folder"], ["simulate", ".", "--samples", "1"]])
def test_cli_simulate_bad_input(bad, capsys):
    assert main(bad) == 2
    err = capsys.readouterr().err
    assert "error" in err and "Traceback" not in err
