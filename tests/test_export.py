"""The exported controller (codesign/export/): a CasADi function, C code compiled here and called
through ctypes, each against the library's u(x) and V(x) at 1000 states of ω and in closed loop."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from codesign.cli import main
from codesign.export import export_run
from codesign.runs import load_run

from tolerances import EXPORT_CLOSED_LOOP_RTOL, EXPORT_FLOAT32_RTOL, EXPORT_FLOAT64_RTOL

RUNS = {
    "planar galerkin": ["solve", "planar", "--solver", "galerkin", "--strategy", "nested"],
    "planar riccati (linearised)": ["solve", "planar", "--solver", "lqr", "--strategy", "nested",
                                    "--option", "linearize=true"],
    "planar pinn": ["evaluate", "planar", "--solver", "pinn", "--rho", "2.1", "--option", "inner.epochs=300"],
    "load positioning galerkin": ["solve", "load_positioning", "--solver", "galerkin", "--strategy", "nested"],
    "stochastic lqr d=10 riccati": ["solve", "stochastic_lqr", "--param", "d=10", "--param", "R=4",
                                    "--solver", "lqr", "--strategy", "nested"],
    "stochastic lqr d=3 pinn": ["evaluate", "stochastic_lqr", "--param", "d=3", "--param", "R=1.5", "--solver",
                                "pinn", "--rho", "1.2", "--option", "inner.epochs=300"],
    "load positioning pinn": ["evaluate", "load_positioning", "--solver", "pinn", "--rho", "1,15,10,10,1",
                              "--option", "inner.epochs=300"],
    "stochastic lqr d=10 pinn": ["evaluate", "stochastic_lqr", "--param", "d=10", "--param", "R=4", "--solver",
                                 "pinn", "--rho", "3.0", "--option", "inner.epochs=300"],
    "planar saturated pinn": ["evaluate", "planar_saturated", "--solver", "pinn", "--rho", "2.2",
                              "--option", "inner.epochs=300"],
}


class _Folders(dict):
    """Each run's folder, solved on first use."""

    def __init__(self, factory):
        super().__init__()
        self.factory = factory

    def __missing__(self, name):
        folder = self.factory.mktemp(name.replace(" ", "_").replace("(", "").replace(")", ""))
        assert main([*RUNS[name], "--out", str(folder)]) in (0, 1), name
        self[name] = folder
        return folder


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    return _Folders(tmp_path_factory)


#: The default suite's cases; the others run with -m slow.
QUICK = ("planar galerkin", "planar pinn")


@pytest.mark.parametrize("fmt", ["casadi", "c"])
@pytest.mark.parametrize("name", [n if n in QUICK else pytest.param(n, marks=pytest.mark.slow) for n in RUNS])
def test_the_export_matches_the_library(name, fmt, folders):
    r = export_run(folders[name], fmt)
    check = r["check"]
    assert "agreement" in check, check  # a C compiler is on every machine that runs the tests
    a, c = check["agreement"], check["closed_loop"]
    assert a["states"] == 1000
    assert a["u_max_relative"] <= EXPORT_FLOAT64_RTOL and a["V_max_relative"] <= EXPORT_FLOAT64_RTOL, a
    if "stochastic" in name:
        assert abs(c["J_exported"] - c["J_library"]) <= c["standard_error"], c
    else:
        assert abs(c["relative_difference"]) <= EXPORT_CLOSED_LOOP_RTOL, c


def test_the_casadi_file_loads_without_codesign(folders, tmp_path):
    """A fresh Python process imports casadi alone, loads the file and evaluates it."""
    folder = folders["planar pinn"]
    export_run(folder, "casadi", tmp_path)
    problem, record, vf = load_run(folder)
    X = problem.sample(np.random.default_rng(3), 20)
    script = (
        "import json, sys, casadi, numpy as np\n"
        f"f = casadi.Function.load({str(tmp_path / 'codesign_controller.casadi')!r})\n"
        f"X = np.array({X.tolist()!r})\n"
        "U, V = f.map(len(X))(X.T)\n"
        "assert not any(m == 'codesign' or m.startswith('codesign.') for m in sys.modules)\n"
        "print(json.dumps({'U': np.asarray(U).ravel().tolist(), 'V': np.asarray(V).ravel().tolist()}))\n")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path, env=env)
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout)
    np.testing.assert_allclose(out["V"], vf.value(X), rtol=EXPORT_FLOAT64_RTOL)
    np.testing.assert_allclose(out["U"], problem.feedback(X, record["rho"], vf.gradient(X)).ravel(),
                               rtol=EXPORT_FLOAT64_RTOL, atol=EXPORT_FLOAT64_RTOL)


def test_the_c_folder_says_how_to_call_it(folders, tmp_path):
    export_run(folders["planar galerkin"], "c", tmp_path)
    text = (tmp_path / "README.md").read_text()
    assert "codesign_controller(const double** arg" in text and "x[0], x[1]" in text
    meta = json.loads((tmp_path / "export.json").read_text())
    assert not meta["bounded"] and meta["input"] == ["x[0]", "x[1]"] and meta["rho_names"] == ["rho"]


def test_the_open_loop_baseline_has_no_controller_to_export(tmp_path, capsys):
    folder = tmp_path / "trajopt"
    assert main(["evaluate", "planar", "--solver", "trajopt", "--rho", "2.1", "--option", "intervals=10",
                 "--option", "nodes_per_dim=2", "--out", str(folder)]) in (0, 1)
    assert main(["export", str(folder), "--format", "casadi"]) == 2
    assert "no feedback law" in capsys.readouterr().err


def test_the_export_command(folders, capsys):
    assert main(["export", str(folders["planar galerkin"]), "--format", "c"]) == 0
    assert "closed loop J" in capsys.readouterr().out


ONNX_QUICK = ("planar pinn", "stochastic lqr d=3 pinn")
ONNX_RUNS = [n if n in ONNX_QUICK else pytest.param(n, marks=pytest.mark.slow)
             for n in (*ONNX_QUICK, "load positioning pinn", "stochastic lqr d=10 pinn", "planar saturated pinn")]


@pytest.mark.parametrize("name", ONNX_RUNS)
def test_the_onnx_export_of_a_network(name, folders):
    """float32 through onnxruntime (the extra [onnx], part of [test]): within 1e-5 (measured
    2–5e-7 on planar and the stochastic LQR, 2026-12-22)."""
    r = export_run(folders[name], "onnx")
    a, c = r["check"]["agreement"], r["check"]["closed_loop"]
    assert a["u_max_relative"] <= EXPORT_FLOAT32_RTOL and a["V_max_relative"] <= EXPORT_FLOAT32_RTOL, a
    assert abs(c["J_exported"] - c["J_library"]) <= max(EXPORT_FLOAT32_RTOL * abs(c["J_library"]), c["standard_error"]), c


def test_onnx_is_for_networks(folders):
    from codesign.errors import UsageError

    with pytest.raises(UsageError, match="trained network"):
        export_run(folders["planar galerkin"], "onnx")
