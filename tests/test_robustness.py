"""Robustness: no NaN reported as success, negative designs on the command line."""

import json

import numpy as np
import pytest

from codesign.cli import main
from codesign.loading import load_problem


def test_a_nan_evaluation_is_a_failure_not_a_success(tmp_path):
    """ρ = 0 leaves the stochastic LQR without actuation: J is not finite, so the run failed."""
    assert main(["evaluate", "stochastic_lqr", "--solver", "lqr", "--rho", "0", "--allow-outside-bounds",
                 "--out", str(tmp_path)]) == 1
    rec = json.loads((tmp_path / "result.json").read_text())
    assert rec["success"] is False and rec["status"] == "failed" and rec["J"] is None
    assert "non-finite" in rec["message"] and "outside the design bounds" in rec["message"]


def test_a_negative_design_in_scientific_notation_is_a_value_not_an_option(tmp_path):
    rc = main(["evaluate", "planar", "--solver", "lqr", "--option", "linearize=true", "--rho", "-1e-3",
               "--allow-outside-bounds", "--out", str(tmp_path)])
    rec = json.loads((tmp_path / "result.json").read_text())
    assert rc in (0, 1) and rec["rho"] == [-1e-3] and "outside the problem's bounds" in rec["outside_bounds"]


def test_a_reused_folder_never_pairs_one_runs_result_with_anothers_solution(tmp_path):
    """A failed run in a reused --out left the previous solution.json beside its own result."""
    out = str(tmp_path)
    assert main(["solve", "planar", "--solver", "galerkin", "--strategy", "nested", "--option", "degree=4",
                 "--out", out]) in (0, 1)
    assert (tmp_path / "solution.json").is_file()
    # a second run into the same folder that fails without a solution (one Galerkin iteration)
    assert main(["evaluate", "planar", "--solver", "galerkin", "--option", "max_iter=1", "--rho", "2.0",
                 "--out", out]) == 1
    rec = json.loads((tmp_path / "result.json").read_text())
    assert rec["success"] is False and not (tmp_path / "solution.json").exists()
    assert main(["simulate", out]) == 2  # nothing to simulate, said so


def test_mismatched_result_and_solution_files_are_refused(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["evaluate", "planar", "--solver", "galerkin", "--option", "degree=4", "--rho", "2.0",
                 "--out", str(a)]) in (0, 1)
    assert main(["evaluate", "planar", "--solver", "galerkin", "--option", "degree=4", "--rho", "2.5",
                 "--out", str(b)]) in (0, 1)
    (a / "solution.json").write_text((b / "solution.json").read_text())
    assert main(["simulate", str(a)]) == 2


def test_an_output_folder_that_is_a_file_is_refused_before_any_work(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["solve", "planar", "--solver", "galerkin", "--strategy", "nested", "--out", str(f)]) == 2


@pytest.mark.parametrize("args", [["--seed", "-1"], ["--seed", str(2 ** 32)], ["--seed", "1.5"]])
def test_a_bad_seed_is_a_usage_error(args, tmp_path, capsys):
    rc = main(["evaluate", "planar", "--solver", "lqr", "--option", "linearize=true", "--rho", "2",
               "--out", str(tmp_path), *args])
    assert rc == 2 and "a seed is a whole number" in capsys.readouterr().err


@pytest.mark.parametrize("setting,reason", [
    ("bogus=1", "No such IPOPT option: bogus"), ("mu_strategy=weird", "not a valid setting for Option: mu_strategy"),
    ("max_iter=-3", "not a valid setting for Option: max_iter"), ("tol=abc", "type mismatch"),
    ("tol=inf", "must be finite"), ("tol=nan", "must be finite")])
def test_bad_ipopt_options_are_refused_before_the_run(setting, reason, tmp_path, capsys):
    """Exit 2 with IPOPT's reason, before any inner solve (no result folder is written)."""
    out = tmp_path / "run"
    assert main(["solve", "planar", "--solver", "galerkin", "--strategy", "nested", "--option", "degree=4",
                 "--ipopt", setting, "--out", str(out)]) == 2
    assert reason in capsys.readouterr().err
    assert not (out / "result.json").exists()


def test_result_files_are_readable_by_others_like_any_file(tmp_path):
    """JSON was written 0600 (mkstemp's mode); now the umask's default, as for the figures."""
    import os

    assert main(["evaluate", "planar", "--solver", "lqr", "--option", "linearize=true", "--rho", "2",
                 "--out", str(tmp_path)]) == 0
    mask = os.umask(0o022)
    os.umask(mask)
    assert (tmp_path / "result.json").stat().st_mode & 0o777 == 0o666 & ~mask


def test_a_problem_file_that_exits_is_a_problem_definition_error(tmp_path, capsys):
    bad = tmp_path / "exits.py"
    bad.write_text("import sys\nsys.exit(0)\n")
    assert main(["evaluate", str(bad), "--solver", "lqr", "--rho", "1", "--out", str(tmp_path / "o")]) == 2
    assert "called sys.exit(0)" in capsys.readouterr().err


def test_a_corrupt_checkpoint_is_named_without_torchs_unsafe_advice(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "checkpoint.pt").write_bytes(b"not a checkpoint")
    rc = main(["solve", "planar", "--solver", "pinn", "--strategy", "simultaneous", "--option", "epochs=5",
               "--check", "enabled=false", "--resume", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "truncated, corrupt or not a codesign checkpoint" in err and "weights_only" not in err


def test_resume_with_nothing_to_resume_is_refused_before_any_work(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["solve", "planar", "--solver", "pinn", "--strategy", "simultaneous", "--option", "epochs=5",
               "--option", "design.warmup=1", "--check", "enabled=false", "--resume", "--out", str(out)])
    assert rc == 2 and "nothing to resume" in capsys.readouterr().err and not (out / "result.json").exists()


def test_a_wrong_input_matrix_shape_names_the_shape_it_must_have():
    from codesign import Box, Problem, ProblemDefinitionError

    with pytest.raises(ProblemDefinitionError, match=r"input_matrix must return an \(n, m\) = \(2, 1\) matrix"):
        Problem(name="bad_g", n=2, m=1, domain=Box((-1, -1), (1, 1)),
                drift=lambda x, rho, be: be.vector([x[1], -x[0]]),
                input_matrix=lambda x, rho, be: be.matrix([[0.0, 1.0], [1.0, 0.0]]),
                state_cost=lambda x, rho, be: x[0] ** 2 + x[1] ** 2, control_weight=[[1.0]],
                rho0=[1.0], rho_lower=[0.5], rho_upper=[2.0]).symbolic


def test_a_drift_that_is_nan_on_a_small_disc_is_refused_when_defined():
    """NaN on the disc |x − (0.5, 0.5)| < 0.1 (0.8% of the square) passed the 80-point check."""
    from codesign.errors import ProblemDefinitionError
    from codesign.loading import load_problem
    from codesign import Problem

    planar = load_problem("planar", {})[0]
    fields = {f: getattr(planar, f) for f in planar.__dataclass_fields__}
    base = planar.drift
    # (1e-12·sqrt: CasADi folds 0·sqrt to 0; outside the disc this adds at most 1e-12)
    fields["drift"] = lambda x, rho, be: base(x, rho, be) + 1e-12 * be.sqrt((x[0] - 0.5) ** 2 + (x[1] - 0.5) ** 2 - 0.01)
    with pytest.raises(ProblemDefinitionError, match="drift is not finite at x"):
        Problem(**fields)


def test_a_solution_with_a_non_finite_residual_is_never_a_success():
    """Whichever solver builds it, an HJBSolution that claims success with NaN is a failure."""
    import numpy as np

    from codesign.hjb.base import HJBSolution
    from codesign.loading import load_problem
    from codesign.vocabulary import InnerStatus

    pb = load_problem("planar", {})[0]
    ok = HJBSolution(problem=pb, rho=np.array([2.0]), integral_V=1.0, grad_integral_V=np.array([0.1]),
                     value_function=None, residual=0.2, status=InnerStatus.CONVERGED, message="fine", solver="x")
    assert ok.success
    for integral, grad, res in [(float("nan"), [0.1], 0.2), (1.0, [float("inf")], 0.2)]:
        sol = HJBSolution(problem=pb, rho=np.array([2.0]), integral_V=integral, grad_integral_V=np.array(grad),
                          value_function=None, residual=res, status=InnerStatus.CONVERGED, message="fine", solver="x")
        assert not sol.success and sol.status == InnerStatus.FAILED and "non-finite" in sol.message


@pytest.mark.parametrize(("args", "reason"), [(["--horizon", "0"], "--horizon: must be positive"),
                                              (["--horizon", "-1"], "--horizon: must be positive"),
                                              (["--horizon", "inf"], "--horizon: must be a finite number"),
                                              (["--dt", "inf"], "--dt: must be a finite number"),
                                              (["--dt", "0.5", "--horizon", "1"], "less than 10 steps")])
def test_simulate_settings_that_would_check_nothing_are_refused_before_any_work(args, reason, tmp_path, capsys):
    """A zero horizon gave J_sim = the prediction by construction and overwrote simulation.json."""
    out = str(tmp_path)
    assert main(["solve", "stochastic_lqr", "--solver", "lqr", "--strategy", "nested", "--param", "d=2",
                 "--out", out]) == 0
    before = (tmp_path / "simulation.json").read_text() if (tmp_path / "simulation.json").exists() else None
    assert main(["simulate", out, *args]) == 2
    assert reason in capsys.readouterr().err
    after = (tmp_path / "simulation.json").read_text() if (tmp_path / "simulation.json").exists() else None
    assert before == after


def test_high_dimensional_diagnostics_stay_small():
    """At d = 200 the residual's 1024 samples were 1.2 GB of g and σ and 35 s of an
    evaluate, and result.json held Riccati's P and K (1.2 MB): the samples are capped by the
    size of the matrices per point (64 at d = 200, all 1024 up to d = 20) and large info
    arrays are named by their shape (they are in solution.json)."""
    from codesign.hjb.base import residual_samples
    from codesign.runs import _compact

    assert len(residual_samples(load_problem("stochastic_lqr", {"d": "200"})[0])) == 64
    assert len(residual_samples(load_problem("stochastic_lqr", {"d": "20"})[0])) == 1024
    info = _compact({"P": np.zeros((200, 200)).tolist(), "c": 1.5, "small": [1.0, 2.0]})
    assert info == {"P": "array of shape [200, 200]: see solution.json", "c": 1.5, "small": [1.0, 2.0]}
