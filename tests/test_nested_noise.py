"""The nested strategy with a noisy inner solver (the PINN): the noise of ∫ωV̂
measured at the start sets IPOPT's stop, and the inner solves' d∫ωV/dρ is the closed loop's."""

import json

import numpy as np
import pytest

from codesign.cli import main
from codesign.hjb.base import HJBSolution, HJBSolver
from codesign.vocabulary import InnerStatus
from codesign.loading import load_problem
from codesign.outer.nested import NOISE_MULTIPLE, SCALING_FLOOR, design_scaling

TINY = ["--option", "inner.epochs=300", "--option", "inner.warm_epochs=100", "--option", "network.hidden=16,16",
        "--option", "collocation.n_interior=200", "--option", "loss.policy_update_every=100", "--option", "runtime.threads=1",
        "--ipopt", "max_iter=3", "--check", "enabled=false"]


@pytest.mark.slow  # about 30 s; two nested PINN runs stay in the default run
def test_a_nested_pinn_run_measures_its_noise_and_records_it(tmp_path):
    main(["solve", "planar", "--solver", "pinn", "--strategy", "nested", *TINY, "--out", str(tmp_path)])
    rec = json.loads((tmp_path / "result.json").read_text())
    floor = rec["noise_floor"]
    I0, I1 = floor["integral_V_solves"]
    assert floor["noise_integral_V"] == abs(I1 - I0) > 0
    pb = load_problem("planar")[0]
    J0 = pb.objective(pb.rho0, I0)
    assert floor["ipopt"]["acceptable_obj_change_tol"] == pytest.approx(
        NOISE_MULTIPLE * pb.w_c * abs(I1 - I0) / max(1.0, abs(J0)))
    assert floor["inner_solves"] == rec["nfev"] >= 3  # the repeated solve at ρ0 included
    assert len(floor["design_scaling"]) == 1 and np.log2(floor["design_scaling"][0]).is_integer()
    # the inner solves' gradient is the closed loop's; the network's is kept beside it
    assert floor["gradient"] == "closed loop"
    info = rec["inner"]["info"]
    assert len(info["grad_integral_V_network"]) == 1
    assert np.isfinite(rec["grad_J"]).all()
    journal = json.loads((tmp_path / "inner_solves" / "solves.json").read_text())["solves"]
    assert [r["again"] for r in journal[:2]] == [False, True] and journal[0]["rho"] == journal[1]["rho"]


def test_exact_inner_solvers_are_not_treated_as_noisy(tmp_path):
    main(["solve", "planar", "--solver", "galerkin", "--strategy", "nested", "--out", str(tmp_path)])
    assert "noise_floor" not in json.loads((tmp_path / "result.json").read_text())


def test_a_line_search_that_stalls_stops_ipopt_and_leaves_the_inner_solves_alone():
    """More than ``stall_trials`` inner solves within one IPOPT iteration: the next evaluation is
    NaN without a solve, and the iteration callback then stops IPOPT."""
    from codesign.hjb import RiccatiSolver
    from codesign.outer.callback import InnerSolveCallback

    pb = load_problem("stochastic_lqr", {"d": "3"})[0]
    cb = InnerSolveCallback(pb, RiccatiSolver())
    cb.stall_trials = 2
    assert np.isfinite(cb._value(np.array([1.0]))) and np.isfinite(cb._value(np.array([1.1])))
    assert not cb.stalled and cb.nsolves == 2
    assert np.isnan(cb._value(np.array([1.2]))) and cb.stalled and cb.nsolves == 2
    assert cb.next_iteration() is True
    cb.stalled = False  # a fresh iteration counts its trials afresh
    assert np.isfinite(cb._value(np.array([1.2]))) and cb.nsolves == 3


@pytest.mark.slow  # whether the tiny network's line search stalls depends on the machine's arithmetic:
# on a 2-core machine of 2026-12-25 it converges in 5 iterations at the revision before this
# mark too, so the stall it asserts is not reproducible by default
def test_a_stalled_nested_pinn_run_without_the_polish_is_not_converged(tmp_path, monkeypatch):
    import codesign.outer.nested as nested
    from codesign.outer.inner_solves import WarmStart

    monkeypatch.setattr(nested, "STALL_TRIALS", 1)
    # every warm solve kept, so that this tiny run's line search backtracks (re-solving the
    # unverified ones afresh let it converge)
    monkeypatch.setattr(WarmStart, "unverified", lambda self, sol: False)
    # and a tiny network without the quartic terms, whose inner solves are noisy enough to stall
    rc = main(["solve", "planar", "--solver", "pinn", "--strategy", "nested", *TINY[:-4], "--ipopt", "max_iter=20",
               "--option", "network.quartic=0", "--check", "enabled=false", "--polish", "steps=0",
               "--out", str(tmp_path)])
    rec = json.loads((tmp_path / "result.json").read_text())
    assert rc == 1 and rec["status"] == "not_converged" and not rec["success"]
    assert "stalled" in rec["message"] and "no polish took it on" in rec["message"]


class _WarmBiased(HJBSolver):
    """A solver whose warm-started solves come out 6% high (as the plant's warm chain did) and
    whose fresh ones are right: ∫ωV = 1 + ρ² fresh, 1.06(1 + ρ²) warm."""

    name = "warm_biased"

    def __init__(self):
        self.calls = []

    def check_applicable(self, problem):
        pass

    def solve(self, problem, rho, warm_start=None):
        rho = np.asarray(rho, float)
        self.calls.append("warm" if warm_start is not None else "fresh")
        value = (1.0 + float(rho @ rho)) * (1.06 if warm_start is not None else 1.0)
        return HJBSolution(problem=problem, rho=rho, integral_V=value, grad_integral_V=2.0 * rho, value_function=None,
                           residual=0.0, status=InnerStatus.TRAINED, message="ok", solver=self.name, nit=10)


def test_a_warm_solve_its_closed_loop_contradicts_is_solved_afresh():
    """The closed loop (here: realising 1 + ρ², the truth) disagrees with a warm solve's ∫ωV by
    6%, beyond a 2% tolerance: the solve is repeated from scratch and its record says why; within
    a 10% tolerance the warm solve stands; the noise floor's repeated solve is never redone."""
    from codesign.outer.callback import InnerSolveCallback
    from codesign.outer.polish import ClosedLoopGradient

    pb = load_problem("stochastic_lqr", {"d": "3"})[0]
    for tolerance, kept in ((0.02, False), (0.10, True)):
        solver = _WarmBiased()
        cb = InnerSolveCallback(pb, solver)
        cb.gradient = lambda sol: ClosedLoopGradient(2.0 * sol.rho, 1.0 + float(sol.rho @ sol.rho), sol.integral_V)
        cb.verify_tolerance = tolerance
        first = cb.solution_at(np.array([1.0]))
        assert first.integral_V == pytest.approx(2.0) and solver.calls == ["fresh"]
        again = cb.resolve(np.array([1.0]))  # the noise measurement: warm, kept whatever it says
        assert again.integral_V == pytest.approx(2.12) and solver.calls == ["fresh", "warm"]
        sol = cb.solution_at(np.array([2.0]))
        if kept:
            assert sol.integral_V == pytest.approx(5.3) and solver.calls == ["fresh", "warm", "warm"]
        else:
            assert sol.integral_V == pytest.approx(5.0) and solver.calls == ["fresh", "warm", "warm", "fresh"]
            record = sol.info["warm_start_unverified"]
            assert record["integral_V"] == pytest.approx(5.3) and record["relative_difference"] == pytest.approx(5 / 5.3 - 1)
            assert sol.info["closed_loop"]["relative_difference"] == pytest.approx(0.0) and sol.nit == 20


@pytest.mark.parametrize("polish, status", [([], None), (["--polish", "steps=0"], "maximum_iterations_exceeded")])
def test_a_nested_pinn_run_at_ipopts_iteration_limit_is_handed_to_the_polish(tmp_path, polish, status):
    """IPOPT stopped by its iteration limit (here 1): the polish takes its iterate on (its
    rounds are recorded and the status is the polish's); with the polish off the run keeps
    IPOPT's status."""
    rc = main(["solve", "planar", "--solver", "pinn", "--strategy", "nested", *TINY[:-4], "--ipopt", "max_iter=1",
               "--check", "enabled=false", *polish, "--out", str(tmp_path)])
    rec = json.loads((tmp_path / "result.json").read_text())
    assert "IPOPT reached its limit of 1 iterations" in rec["message"]
    if status is None:
        assert rec["polish_rounds"] and rec["status"] in ("success", "not_converged")
        assert rc == (0 if rec["status"] == "success" else 1)
    else:
        assert rc == 1 and rec["status"] == status and "no polish took it on" in rec["message"]


def test_the_design_scaling_is_jacobi_in_powers_of_two():
    """D_i = 2^k ≈ 1/√H_ii: D H D has a diagonal within [1/2, 2], ρ = D·(ρ / D) holds bit for bit,
    a flat or concave parameter is scaled as if its curvature were SCALING_FLOOR of the largest,
    and a Hessian without positive curvature leaves the design unscaled."""
    H = np.array([[2389.0, 3.0, 0.0], [3.0, 21.7, 0.0], [0.0, 0.0, -4.0]])
    D = design_scaling(H)
    assert np.all(np.log2(D) == np.round(np.log2(D)))
    assert np.all((np.diag(D[:, None] * H * D[None, :])[:2] >= 0.5) & (np.diag(D[:, None] * H * D[None, :])[:2] <= 2))
    assert D[2] ** 2 * SCALING_FLOOR * 2389.0 == pytest.approx(1.0, rel=1.0)  # within a factor 2
    rho = np.array([1.2345678901234567, 19.99999999, 0.27688])
    assert np.array_equal((rho / D) * D, rho)
    assert np.array_equal(design_scaling(-np.eye(2)), np.ones(2))
    assert np.array_equal(design_scaling(np.full((2, 2), np.nan)), np.ones(2))
