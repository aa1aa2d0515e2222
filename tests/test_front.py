"""The front door (codesign.solve, codesign.evaluate): the README's example runs, results match
the references, and bad input is refused in the caller's terms (no command-line flag)."""

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

import codesign
from codesign.errors import SolverNotApplicableError, UsageError
from codesign.runs import load_run

from tolerances import (ALGORITHM_1_PLANAR_RHO_ATOL, BOUNDED_PLANAR_RHO_ATOL, PLANAR_DEGREE_8_RHO_ATOL,
                        PLANAR_RHO_STAR, PLANAR_SATURATED_RHO_STAR, SELFCHECK_ACCURATE_AGREEMENT)

README = Path(__file__).resolve().parents[1] / "README.md"


def test_solve_by_name_reaches_the_planar_optimum():
    res = codesign.solve("planar", "galerkin")
    assert res.success, res.message
    assert abs(res.rho[0] - PLANAR_RHO_STAR) <= PLANAR_DEGREE_8_RHO_ATOL, res.rho


def test_solve_writes_the_folder_the_command_line_writes(tmp_path):
    res = codesign.solve("planar", codesign.GalerkinSolver(degree=6), out=tmp_path / "run")
    problem, record, vf = load_run(tmp_path / "run")
    assert record["solver"] == "galerkin" and record["options"]["degree"] == 6
    assert record["rho"] == res.rho.tolist() and record["J"] == res.fun
    X = problem.sample(np.random.default_rng(0), 50)
    np.testing.assert_array_equal(vf.value(X), res.solution.value_function.value(X))


def test_evaluate_takes_typed_parameters_and_options():
    """The stochastic LQR's closed form at a fixed design: J(ρ) by Riccati, exact."""
    res = codesign.evaluate("stochastic_lqr", [1.0], "lqr", params={"d": 3, "R": 1.5})
    problem, _ = codesign.load_problem("stochastic_lqr", {"d": 3, "R": 1.5})
    exact = codesign.evaluate(problem, [1.0], codesign.RiccatiSolver())
    assert res.success and res.fun == exact.fun


def test_simulate_a_result_its_folder_and_a_value_function(tmp_path):
    """The closed loop of planar's Galerkin-8 feedback realises the J it predicts (an independent
    integration of the plant), and the three ways to name what to simulate give the same run."""
    res = codesign.solve("planar", "galerkin", out=tmp_path / "run", check=None, polish=None)
    sim = codesign.simulate("planar", res)
    assert abs(sim.relative_difference) <= SELFCHECK_ACCURATE_AGREEMENT, sim.summary()
    assert sim.fraction_diverged == 0
    assert codesign.simulate(tmp_path / "run").J_sim == sim.J_sim
    by_value = codesign.simulate("planar", res.solution.value_function, rho=res.rho)
    assert by_value.J_sim == sim.J_sim and by_value.J_predicted is None


def test_evaluate_several_designs_returns_one_result_each(tmp_path):
    """Two designs: one result per design, the folder's result the better one (planar's J at
    2.0 is below J at 1.5: J is convex with its minimum at ρ* = 2.127)."""
    rows = codesign.evaluate("planar", [[1.5], [2.0]], "galerkin", options={"degree": 6}, out=tmp_path / "ev")
    assert [float(r.rho[0]) for r in rows] == [1.5, 2.0]
    assert rows[1].fun < rows[0].fun
    record = codesign.load_run(tmp_path / "ev")[1]
    assert record["rho"] == [2.0] and len(record["evaluations"]) == 2


def test_the_readme_example_runs():
    """Every ```python block of the README's Python API section, in order, in one namespace."""
    section = README.read_text().split("## Python\n", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert blocks, "the README has no Python example"
    namespace = {}
    for block in blocks:
        exec(compile(block, str(README), "exec"), namespace)  # noqa: S102
    res, alg1, sat = namespace["res"], namespace["alg1"], namespace["sat"]
    assert res.success and abs(res.rho[0] - PLANAR_RHO_STAR) <= 1e-3, res.rho
    assert alg1.success and abs(alg1.rho[0] - PLANAR_RHO_STAR) <= ALGORITHM_1_PLANAR_RHO_ATOL, alg1.rho
    assert sat.success and abs(sat.rho[0] - PLANAR_SATURATED_RHO_STAR) <= BOUNDED_PLANAR_RHO_ATOL, sat.rho


def test_residual_at_is_the_hjb_residual_of_the_solution():
    """The Riccati solution of the stochastic LQR is exact: its residual is round-off, and that
    of a perturbed design's value function is not."""
    problem, _ = codesign.load_problem("stochastic_lqr", {"d": 3, "R": 1.5})
    X = problem.sample(np.random.default_rng(1), 200)
    sol = codesign.RiccatiSolver().solve(problem, np.array([1.0]))
    scale = np.max(np.abs(sol.value(X)))
    assert np.max(np.abs(sol.residual_at(X))) <= 1e-10 * scale
    other = codesign.RiccatiSolver().solve(problem, np.array([1.3]))
    wrong = dataclasses.replace(sol, value_function=other.value_function)
    assert np.max(np.abs(wrong.residual_at(X))) > 1e-3 * scale


BAD_CALLS = [
    (lambda: codesign.solve("planar", "galerkn"), UsageError, "unknown solver"),
    (lambda: codesign.solve("planar", "galerkin", "nestd"), UsageError, "strategy"),
    (lambda: codesign.solve("planar", "galerkin", options={"degre": 4}), UsageError, "no option degre"),
    (lambda: codesign.solve("no_such_plant"), UsageError, "no_such_plant"),
    (lambda: codesign.solve("stochastic_lqr", params={"dim": 3}), UsageError, "no parameter dim"),
    (lambda: codesign.solve(codesign.load_problem("planar")[0], params={"q": 2}), UsageError, "params"),
    (lambda: codesign.solve("planar", codesign.GalerkinSolver(), options={"degree": 4}), UsageError, "options"),
    (lambda: codesign.solve(42), UsageError, "problem must be"),
    (lambda: codesign.solve("planar", "lqr"), SolverNotApplicableError, "nonlinear"),
    (lambda: codesign.evaluate("planar", [50.0]), UsageError, "outside its bounds"),
    (lambda: codesign.evaluate("planar", [1.0, 2.0]), UsageError, "rho needs 1"),
    (lambda: codesign.solve("planar", "galerkin", options={"degree": -2}), UsageError, "degree"),
    (lambda: codesign.TrajoptSolver(intervals=-1), UsageError, "intervals must"),
    (lambda: codesign.RiccatiSolver(phi_order=0), UsageError, "phi_order must"),
    (lambda: codesign.PINNSolver(epochs=0), UsageError, "epochs"),
    (lambda: codesign.simulate("planar"), UsageError, "result folder"),
    (lambda: codesign.simulate("planar", 42), UsageError, "CoDesignResult"),
    (lambda: codesign.simulate("planar", codesign.solve("planar", "galerkin", check=None,
                                                        polish=None).solution.value_function), UsageError, "rho"),
    (lambda: codesign.solve("planar", "pinn", "simultaneous", resume=True), UsageError, "out"),
    (lambda: codesign.solve("planar", reference="galerkn"), UsageError, "names no solver"),
]


@pytest.mark.parametrize("call, error, text", BAD_CALLS, ids=[b[2] for b in BAD_CALLS])
def test_bad_input_is_refused_in_the_callers_terms(call, error, text):
    with pytest.raises(error) as info:
        call()
    message = str(info.value)
    assert text in message, message
    assert not re.search(r"(^|\s)--[a-z]", message), f"the message names a command-line flag: {message}"
