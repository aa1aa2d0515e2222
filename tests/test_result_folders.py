"""Property test of the exit-code contract on result folders: a folder whose files
are corrupt, missing, swapped with another run's or edited so that they disagree is refused by
every reader with exit 2 and a message, never exit 0 (a silently wrong answer), never exit 3
("this is a bug") and never a traceback."""

import json
import os
import shutil

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from codesign.cli import main

FILES = ("result.json", "solution.json")


@pytest.fixture(scope="module")
def good_folders(tmp_path_factory):
    """Two finished runs of different problems and value-function kinds (Galerkin, Riccati)."""
    base = tmp_path_factory.mktemp("good")
    runs = {
        "planar": ["solve", "planar", "--solver", "galerkin", "--option", "degree=6", "--strategy", "nested"],
        "slqr": ["solve", "stochastic_lqr", "--solver", "lqr", "--strategy", "nested", "--param", "d=3"],
    }
    folders = {}
    for name, args in runs.items():
        folders[name] = base / name
        assert main(args + ["--out", str(folders[name])]) == 0
    return folders


def _edit(path, change):
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def _corrupt(folder, other, op, name, k):
    """Apply one corruption ``op`` to file ``name`` of ``folder`` (``k`` picks a position or value)."""
    path = folder / name
    text = path.read_bytes()
    if op == "truncate":  # every proper prefix of a JSON object short of its last brace is invalid
        path.write_bytes(text[: k % max(1, len(text.rstrip()) - 1)])
    elif op == "delete":
        path.unlink()
    elif op == "garbage":
        path.write_bytes(bytes((k * 7919 + i * 31) % 256 for i in range(64)))
    elif op == "not_an_object":
        path.write_text(json.dumps([[1, 2], "x", 3.0][k % 3]))
    elif op == "swap":  # the other run's file of the same name
        shutil.copy(other / name, path)
    elif op == "rho":
        _edit(path, lambda d: d.__setitem__("rho", [float(v) + 0.25 * (1 + k % 4) for v in d["rho"]]))
    elif op == "problem":
        def other_problem(d):  # always a different problem from the run's own
            names = [n for n in ("stochastic_lqr", "planar_uncertain", "nevistic_primbs") if n != d["problem"]]
            d["problem"] = names[k % len(names)]
        _edit(path, other_problem)
    elif op == "params":
        _edit(path, lambda d: d.__setitem__("params", {"d": 7 + k % 5}))
    elif op == "solver":
        _edit(path, lambda d: d.__setitem__("solver", ["pinn", "trajopt"][k % 2]))
    elif op == "value_kind" and name == "solution.json":
        _edit(path, lambda d: d["value_function"].__setitem__("kind", ["neural", "", 3][k % 3]))
    elif op == "value_kind":
        _edit(path, lambda d: d.__setitem__("solver", "galerkin-%d" % k))


#: Edits that, made the same way to both files, leave a consistent folder (another run's files,
#: or a deliberate forgery): a mix is one file changed, or the two changed differently.
CONSISTENT_IF_BOTH = ("swap", "rho", "problem", "params", "solver")

_op = st.tuples(st.sampled_from(["truncate", "delete", "garbage", "not_an_object", "swap", "rho", "problem",
                                 "params", "solver", "value_kind"]), st.integers(0, 10_000))


@settings(max_examples=int(os.environ.get("CODESIGN_PROPERTY_EXAMPLES", 200)), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(which=st.sampled_from(["planar", "slqr"]), ops=st.dictionaries(st.sampled_from(FILES), _op, min_size=1))
def test_a_broken_result_folder_is_refused_with_exit_2(good_folders, which, ops, tmp_path_factory, capsys):
    kinds = [op for op, _ in ops.values()]
    assume(not (len(kinds) == 2 and kinds[0] == kinds[1] and kinds[0] in CONSISTENT_IF_BOTH))
    folder = tmp_path_factory.mktemp("bad") / which
    shutil.copytree(good_folders[which], folder)
    other = good_folders["slqr" if which == "planar" else "planar"]
    for name, (op, k) in ops.items():
        _corrupt(folder, other, op, name, k)
    try:
        rc = main(["simulate", str(folder), "--samples", "8", "--horizon", "2", "--max-seconds", "60"])
    except SystemExit as e:
        rc = e.code
    out = capsys.readouterr()
    assert rc == 2, (ops, rc, out.err[-400:])
    assert "Traceback" not in out.err and "internal error" not in out.err
    assert out.err.strip()  # a message that says what is wrong


def test_the_good_folders_simulate(good_folders, capsys):
    """The control: the folders the property test breaks are simulated when intact."""
    for folder in good_folders.values():
        assert main(["simulate", str(folder), "--samples", "8", "--horizon", "2", "--max-seconds", "60"]) == 0
