"""Robustness (issue #19, first items): no NaN reported as success, negative designs on the command line."""

import json

from codesign.cli import main


def test_a_nan_evaluation_is_a_failure_not_a_success(tmp_path):
    """ρ = 0 leaves the stochastic LQR without actuation: J is not finite, so the run failed."""
    assert main(["evaluate", "stochastic_lqr", "--solver", "lqr", "--rho", "0", "--out", str(tmp_path)]) == 1
    rec = json.loads((tmp_path / "result.json").read_text())
    assert rec["success"] is False and rec["status"] == "failed" and rec["J"] is None
    assert "non-finite" in rec["message"] and "outside the design bounds" in rec["message"]


def test_a_negative_design_in_scientific_notation_is_a_value_not_an_option(tmp_path):
    rc = main(["evaluate", "planar", "--solver", "lqr", "--option", "linearize=true", "--rho", "-1e-3",
               "--out", str(tmp_path)])
    rec = json.loads((tmp_path / "result.json").read_text())
    assert rc in (0, 1) and rec["rho"] == [-1e-3]


def test_a_reused_folder_never_pairs_one_runs_result_with_anothers_solution(tmp_path):
    """Issue #19: a failed run in a reused --out left the previous solution.json beside its own result."""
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
