"""Hostile input, third pass: mixed folders, malformed numbers, sizes that cannot fit, a time
step longer than the exit times, designs outside their bounds. Each is refused before any work
(exit 2 with what to do), or reported, never answered with a confident number."""

import json
import shutil
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from codesign.cli import main
from codesign.errors import UsageError
from codesign.runs import load_run

TINY_PINN = ["solve", "planar", "--solver", "pinn", "--strategy", "simultaneous", "--option", "epochs=5",
             "--option", "design.warmup=1", "--check", "enabled=false"]


def _rc_err(args, capsys):
    try:
        rc = main(args)
    except SystemExit as e:  # argparse's own usage errors
        rc = e.code
    err = capsys.readouterr().err
    assert "Traceback" not in err and "internal error" not in err, err
    return rc, err


@pytest.mark.parametrize("args,fragment", [
    (["evaluate", "planar", "--solver", "galerkin", "--rho", "nan"], "finite number"),
    (["evaluate", "planar", "--solver", "galerkin", "--rho", "inf"], "finite number"),
    (["evaluate", "planar", "--solver", "galerkin", "--rho", "1e400"], "overflows a float"),
    (["evaluate", "mass_spring_damper", "--solver", "lqr", "--rho", "1,,1"], "none empty"),
    (["evaluate", "mass_spring_damper", "--solver", "lqr", "--rho", "1,1,"], "none empty"),
    (["evaluate", "planar", "--solver", "lqr", "--solver", "galerkin", "--rho", "2"], "--solver is given twice"),
    (["evaluate", "planar", "--solver", "galerkin", "--rho", "100"], "outside the bounds"),
    (["evaluate", "planar", "--solver", "galerkin", "--rho=-2"], "--allow-outside-bounds"),
    (["solve", "planar", "--solver", "pinn", "--strategy", "simultaneous", "--option", "optimiser.lr=inf"], "finite number"),
    (["solve", "planar", "--solver", "galerkin", "--strategy", "nested", "--option", "tol=inf"], "finite number"),
    (["solve", "planar", "--solver", "galerkin", "--strategy", "nested", "--option", "tol="], "empty value"),
    (["solve", "planar", "--solver", "pinn", "--strategy", "simultaneous", "--check", "samples=1000000000000"],
     "GB of memory"),
    (["solve", "stochastic_lqr", "--param", "d=10", "--solver", "galerkin", "--strategy", "nested",
      "--option", "degree=40"], "basis functions"),
])
def test_a_users_mistake_exits_2_before_any_work(args, fragment, tmp_path, capsys):
    out = tmp_path / "o"
    t0 = time.perf_counter()
    rc, err = _rc_err(args + ["--out", str(out)], capsys)
    assert rc == 2 and fragment in err, err
    assert not (out / "result.json").exists()
    assert time.perf_counter() - t0 < 60  # refused, not run until it fails (a loose bound on a shared machine)


def test_an_empty_out_folder_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, err = _rc_err(["evaluate", "planar", "--solver", "galerkin", "--rho", "2", "--out", ""], capsys)
    assert rc == 2 and "--out" in err and not list(tmp_path.iterdir())


def test_a_design_outside_its_bounds_is_evaluated_only_when_asked_and_says_so(tmp_path, capsys):
    rc, _ = _rc_err(["evaluate", "planar", "--solver", "galerkin", "--option", "degree=4", "--rho", "12",
                     "--allow-outside-bounds", "--out", str(tmp_path)], capsys)
    rec = json.loads((tmp_path / "result.json").read_text())
    assert rc in (0, 1) and rec["outside_bounds"] == "the design is outside the problem's bounds (rho = 12 not in [0.1, 10])"


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """Two tiny PINN runs that differ by their seed alone."""
    base = tmp_path_factory.mktemp("runs")
    for seed in (0, 1):
        assert main(TINY_PINN + ["--seed", str(seed), "--out", str(base / f"s{seed}")]) in (0, 1)
    return base / "s0", base / "s1"


def test_a_run_lists_the_digest_of_each_of_its_files(two_runs):
    rec = json.loads((two_runs[0] / "result.json").read_text())
    sol = json.loads((two_runs[0] / "solution.json").read_text())
    assert set(rec["files"]) == {"solution.json", "model.pt"} and sol["run_id"] == rec["run_id"]
    assert rec["run_id"] != json.loads((two_runs[1] / "result.json").read_text())["run_id"]
    load_run(two_runs[0])  # the run's own files are accepted


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(mixed=st.sets(st.sampled_from(["result.json", "solution.json", "model.pt", "checkpoint.pt"]), min_size=1,
                     max_size=3))
def test_every_reader_refuses_a_folder_mixed_from_two_runs(mixed, two_runs, tmp_path_factory, capsys):
    """Files of the seed-1 run copied into the seed-0 run's folder: load_run (and simulate, which reads
    through it) refuses any mix of result.json, solution.json and model.pt; --resume any mix of
    result.json and checkpoint.pt. (A reader all of whose files were copied reads one whole run.)"""
    folder = tmp_path_factory.mktemp("mix") / "run"
    shutil.copytree(two_runs[0], folder)
    for name in mixed:
        shutil.copy2(two_runs[1] / name, folder / name)
    if 0 < len(mixed & {"result.json", "solution.json", "model.pt"}) < 3:
        with pytest.raises(UsageError, match="different runs|another run"):
            load_run(folder)
        rc, err = _rc_err(["simulate", str(folder)], capsys)
        assert rc == 2 and not (folder / "simulation.json").exists()
    if len(mixed & {"result.json", "checkpoint.pt"}) == 1:
        rc, err = _rc_err(TINY_PINN + ["--seed", "0", "--resume", "--out", str(folder)], capsys)
        assert rc == 2 and ("another run" in err or "checkpoint" in err), err


def test_simulate_refuses_a_folder_it_cannot_write_before_any_work(two_runs, tmp_path, capsys, monkeypatch):
    folder = tmp_path / "run"
    shutil.copytree(two_runs[0], folder)
    real = Path.write_text

    def read_only(self, *a, **k):
        if self.name == ".codesign-write-test":
            raise PermissionError(13, "Permission denied")
        return real(self, *a, **k)

    monkeypatch.setattr(Path, "write_text", read_only)
    rc, err = _rc_err(["simulate", str(folder)], capsys)
    assert rc == 2 and "cannot write into the result folder" in err and not (folder / "simulation.json").exists()


def test_simulate_refuses_a_sample_count_that_cannot_fit(two_runs, capsys):
    rc, err = _rc_err(["simulate", str(two_runs[0]), "--samples", "1000000000000"], capsys)
    assert rc == 2 and "GB of memory" in err and "give at most" in err


def test_a_time_step_longer_than_the_exit_times_is_reported_not_trusted(tmp_path, capsys):
    """The stochastic LQR at R = 0.05 (d = 5): exits take about R²/2d = 2.5e-4, a quarter of the
    default dt. Euler–Maruyama's J_sim is then 5% low under a 0.2% interval; the step check at 2·dt
    sees the bias, warns and exits 1 (the exact J is the Riccati solution's)."""
    out = str(tmp_path)
    assert main(["solve", "stochastic_lqr", "--solver", "lqr", "--strategy", "nested", "--param", "R=0.05",
                 "--out", out]) == 0
    exact = json.loads((tmp_path / "result.json").read_text())["J"]
    capsys.readouterr()
    rc = main(["simulate", out])
    text = capsys.readouterr().out
    sim = json.loads((tmp_path / "simulation.json").read_text())
    lo, hi = sim["J_sim_ci95"]
    assert not lo <= exact <= hi  # the Monte Carlo interval alone misses the exact J ...
    step = sim["details"]["time_step"]
    assert rc == 1 and step["significant"] and "the time step biases J_sim" in text  # ... and it is said
    assert step["bias_estimate"] < 0 and abs(sim["J_sim"] - step["bias_estimate"] - exact) < abs(sim["J_sim"] - exact)


def test_a_state_dimension_past_what_riccati_solves_is_built_then_refused_with_its_size(tmp_path, capsys):
    """n = 2100 (a box, one input): the problem is built (in seconds) and the LQR's Riccati
    equation, whose Schur method grows like n³ (hours at n = 5000), is refused with its size."""
    f = tmp_path / "wide.py"
    f.write_text(
        "from codesign import Box, Problem\nN = 2100\n\n"
        "def problem():\n"
        "    return Problem(name='wide', n=N, m=1, domain=Box([-1.0] * N, [1.0] * N),\n"
        "                   drift=lambda x, rho, be: -rho[0] * x,\n"
        "                   input_matrix=lambda x, rho, be: be.matrix([[1.0]] + [[0.0]] * (N - 1)),\n"
        "                   state_cost=lambda x, rho, be: be.dot(x, x), control_weight=[[1.0]],\n"
        "                   rho_names=('k',), rho_lower=(0.1,), rho_upper=(1.0,), rho0=(0.5,))\n")
    rc, err = _rc_err(["evaluate", str(f), "--solver", "lqr", "--rho", "0.5", "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and "2100 states, more than the 2000" in err, err
