"""The command line: the acceptance commands, result files, and clear errors for bad input."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from codesign.cli import main

ROOT = Path(__file__).resolve().parents[1]


def _run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "codesign", *args], capture_output=True, text=True,
                          cwd=cwd or ROOT, timeout=300)


REQUIRED_KEYS = {"problem", "params", "solver", "strategy", "options", "seed", "rho", "J", "integral_V",
                 "status", "message", "wall_time_s", "history"}


@pytest.mark.parametrize("strategy", ["nested", "simultaneous"])
def test_acceptance_command_stochastic_lqr(tmp_path, strategy):
    p = _run("solve", "problems/stochastic_lqr.py", "--solver", "lqr", "--strategy", strategy,
             "--param", "d=5", "--param", "R=2", "--out", str(tmp_path))
    assert p.returncode == 0, p.stderr
    rec = json.loads((tmp_path / "result.json").read_text())
    assert REQUIRED_KEYS <= set(rec)
    assert abs(rec["rho"][0] - 0.97324755131957) < 1e-7
    assert abs(rec["J"] - 2.76549088673297) < 1e-8
    assert rec["params"]["d"] == 5 and rec["strategy"] == strategy and rec["status"] == "success"
    sol = json.loads((tmp_path / "solution.json").read_text())
    assert sol["value_function"]["kind"] == "quadratic"


def test_acceptance_command_d10(tmp_path):
    rc = main(["solve", "stochastic_lqr", "--solver", "lqr", "--strategy", "nested",
               "--param", "d=10", "--param", "R=4", "--out", str(tmp_path)])
    assert rc == 0
    rec = json.loads((tmp_path / "result.json").read_text())
    assert abs(rec["rho"][0] - 3.08770998709517) < 1e-7


def test_evaluate_reports_J_and_integral(tmp_path):
    rc = main(["evaluate", "mass_spring_damper", "--solver", "lqr", "--rho", "0.8,1.7", "--rho", "0.7,0.7",
               "--out", str(tmp_path)])
    assert rc == 0
    rec = json.loads((tmp_path / "result.json").read_text())
    from codesign.hjb import RiccatiSolver
    from codesign.loading import load_problem
    pb = load_problem("mass_spring_damper")[0]
    ref = RiccatiSolver().solve(pb, [0.7, 0.7])  # the better of the two designs
    assert rec["rho"] == [0.7, 0.7] and abs(rec["J"] - ref.J) < 1e-12
    assert abs(rec["integral_V"] - ref.integral_V) < 1e-12 and len(rec["evaluations"]) == 2


@pytest.mark.parametrize("args,fragment", [
    (["solve", "planar", "--solver", "lqr", "--strategy", "nested"], "linearize=true"),
    (["solve", "planar", "--solver", "trajopt", "--strategy", "nested", "--option", "intervals=-1"], "intervals must"),
    (["solve", "planar", "--solver", "pinn", "--strategy", "nested", "--option", "runtime.device=cuda:0"], "no CUDA device"),
    (["solve", "planar", "--solver", "pinn", "--strategy", "nested", "--option", "network.hidden=0,4"], "positive whole widths"),
    (["solve", "planar", "--solver", "lqr", "--strategy", "nested", "--param", "foo=1"], "valid parameters: p"),
    (["solve", "stochastic_lqr", "--solver", "lqr", "--strategy", "nested", "--param", "d=five"], "type int"),
    (["solve", "planar", "--solver", "lqr", "--strategy", "nested", "--option", "bogus=1"], "valid options"),
    (["solve", "planar", "--solver", "lqr", "--strategy", "nested", "--option", "linearize=maybe"], "type bool"),
    (["solve", "no_such_problem", "--solver", "lqr", "--strategy", "nested"], "unknown problem"),
    (["solve", "missing.py", "--solver", "lqr", "--strategy", "nested"], "does not exist"),
    (["solve", "planar", "--solver", "lqr", "--strategy", "nested", "--param", "noequals"], "NAME=VALUE"),
    (["evaluate", "mass_spring_damper", "--solver", "lqr", "--rho", "1.0"], "2 design parameter"),
    (["evaluate", "stochastic_lqr", "--solver", "lqr", "--rho", "abc"], "comma-separated numbers"),
    (["solve", "stochastic_lqr", "--solver", "lqr", "--strategy", "nested", "--param", "d=0"], "positive integer"),
    (["solve", "stochastic_lqr", "--solver", "lqr", "--strategy", "nested", "--param", "R=-1"], "radius"),
    (["solve", "planar", "--solver", "lqr", "--strategy", "nested", "--param", "q=-1"], "positive definite"),
])
def test_bad_input_gets_a_clear_error(args, fragment, tmp_path, capsys):
    rc = main(args + ["--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 2
    assert fragment in err and "Traceback" not in err


def test_bad_problem_file_gets_a_clear_error(tmp_path):
    f = tmp_path / "broken.py"
    f.write_text("def problem():\n    return 42\n")
    p = _run("solve", str(f), "--solver", "lqr", "--strategy", "nested", "--out", str(tmp_path / "o"))
    assert p.returncode == 2 and "must return a codesign.Problem" in p.stderr and "Traceback" not in p.stderr
    f.write_text("import numpy as np\nraise RuntimeError('oops')\n")
    p = _run("solve", str(f), "--solver", "lqr", "--strategy", "nested", "--out", str(tmp_path / "o"))
    assert p.returncode == 2 and "failed to import" in p.stderr and "Traceback" not in p.stderr


def test_argparse_errors_exit_non_zero_without_traceback():
    p = _run("solve", "planar", "--solver", "lqr", "--strategy", "sideways")
    assert p.returncode == 2 and "invalid choice" in p.stderr and "Traceback" not in p.stderr


#: Flags with values that a run must read (refused with a message, or run), so that each value
#: reaches the code that parses it instead of being refused by argparse first.
_PAIRS = [("--param", v) for v in ("d=", "d=-3", "R=0", "q=nan", "q=-1", "q=2", "=", "a=b=c", "q=1e400")] + [
    ("--option", v) for v in ("linearize=2", "linearize=true", "phi_order=0", "tol=", "x=1")] + [
    ("--rho", v) for v in ("1,2,3", "2.5", "-1", "nan", "1,,1")] + [
    ("--seed", v) for v in ("-1", "2.5", "7")] + [("--strategy", "nested"), ("--solver", "galerkin")]
_STRAY = ["planar", "stochastic_lqr", "x.py", "--param", "--option", "--rho", "1,2,3"]
_token = st.one_of(st.sampled_from(_PAIRS), st.sampled_from(_STRAY).map(lambda t: (t,)))


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cmd=st.sampled_from(["solve", "evaluate"]), pieces=st.lists(_token, max_size=4))
def test_random_malformed_arguments_never_give_a_traceback(cmd, pieces, tmp_path_factory, capsys):
    out = tmp_path_factory.mktemp("h")
    tokens = [t for piece in pieces for t in piece]
    required = ["--strategy", "nested"] if cmd == "solve" else ["--rho", "2.1"]  # so that the tokens are read
    args = [cmd, "planar", "--solver", "lqr", "--option", "linearize=true", *required, *tokens, "--out", str(out)]
    try:
        rc = main(args)
    except SystemExit as e:  # argparse's own usage errors
        rc = e.code
    captured = capsys.readouterr()
    # 0 a run, 1 a run that did not succeed, 2 refused input; 3 would be an internal error
    assert rc in (0, 1, 2), (args, rc, captured.err[-2000:])
    assert "Traceback" not in captured.err and "internal error" not in captured.err
    if rc == 2:
        assert "error" in captured.err, args  # a refusal says what is wrong
    else:
        assert (out / "result.json").exists() and "J = " in captured.out, args


def test_evaluate_galerkin_on_planar(tmp_path):
    p = _run("evaluate", "problems/planar.py", "--solver", "galerkin", "--rho", "2.0", "--out", str(tmp_path))
    assert p.returncode == 0, p.stderr
    rec = json.loads((tmp_path / "result.json").read_text())
    # degree-8 Galerkin at ρ = 2; the converged value (a published re-implementation of Hoshino's scripts) is ∫V = 2.655 over the square
    # degree 8 is 0.25% below the converged value (the basis truncation), so allow 0.4%
    assert abs(4 * rec["integral_V"] - 2.655) < 0.01 and abs(rec["J"] - (2.0 + 4 * rec["integral_V"])) < 1e-12
    assert "J = " in p.stdout and rec["options"]["degree"] == 8


def test_optimiser_failure_status_goes_to_result_and_exit_code(tmp_path):
    rc = main(["solve", "planar", "--solver", "galerkin", "--strategy", "nested", "--option", "degree=4",
               "--ipopt", "max_iter=1", "--out", str(tmp_path)])
    rec = json.loads((tmp_path / "result.json").read_text())
    assert rc == 1 and rec["status"] == "maximum_iterations_exceeded" and rec["success"] is False


def test_option_help_lists_every_setting_by_its_dotted_name(capsys):
    """``--option help`` prints each setting with its type and default and exits 0; a flat
    name of version 0.5 is refused with its new name."""
    assert main(["solve", "planar", "--solver", "pinn", "--strategy", "simultaneous", "--option", "help"]) == 0
    out = capsys.readouterr().out
    assert "stop.rho_tol" in out and "runtime.fused" in out and "bool or None, default none" in out
    assert main(["solve", "planar", "--solver", "pinn", "--strategy", "simultaneous", "--option", "rho_tol=0.1"]) == 2
    assert "rho_tol is now stop.rho_tol" in capsys.readouterr().err
