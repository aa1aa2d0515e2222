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
