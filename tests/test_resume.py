"""A PINN run killed partway and resumed ends exactly where the uninterrupted run ends."""

import json
import signal
import subprocess
import sys
import time

import pytest

from codesign.cli import main

#: A small network and short run, single-threaded so that two processes compute bit-identical numbers;
#: a fixed budget (stop=off: the convergence stop has tests of its own in test_stopping.py).
OPTIONS = ["epochs=1500", "design.warmup=100", "network.hidden=16,16", "collocation.n_interior=200", "loss.policy_update_every=300",
           "runtime.checkpoint_every=200", "runtime.history_stride=10", "runtime.threads=1", "stop.enabled=false"]


def _args(out, *extra, epochs=1500):
    args = ["solve", "planar", "--solver", "pinn", "--strategy", "simultaneous", "--seed", "3", "--out", str(out)]
    for o in OPTIONS:
        args += ["--option", o.replace("epochs=1500", f"epochs={epochs}")]
    return args + list(extra)


def _strip(record):
    """The result without wall times and the resume bookkeeping."""
    drop = {"wall_time_s", "message", "resumed_at_epoch", "inner", "run_id", "files"}
    rec = {k: v for k, v in record.items() if k not in drop}
    rec["history"] = [{k: v for k, v in h.items() if k != "wall_time_s"} for h in record["history"]]
    for key in ("self_check", "polish"):
        if isinstance(rec.get(key), dict):
            rec[key] = {k: v for k, v in rec[key].items() if k != "wall_time_s"}
    if isinstance((rec.get("self_check") or {}).get("optimality"), dict):  # the open-loop check's seconds
        rec["self_check"]["optimality"] = {k: v for k, v in rec["self_check"]["optimality"].items()
                                           if k != "wall_time_s"}
    return rec


def _killed_and_resumed_equals_whole(tmp_path, args, epochs):
    """Run ``args`` whole; run it again, SIGTERM it after its first checkpoint, resume it,
    and check that the resumed result is the whole run's, bit for bit."""
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    code = main(args(whole))  # 1 (unverified) for a short run whose design the self-check rejects
    assert code in (0, 1)
    reference = json.loads((whole / "result.json").read_text())

    proc = subprocess.Popen([sys.executable, "-m", "codesign", *args(parts)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 180
    while not (parts / "checkpoint.pt").exists():  # the first periodic checkpoint (epoch 200)
        assert proc.poll() is None and time.monotonic() < deadline, "the run ended before its first checkpoint"
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)  # mid-epoch: the run finishes that epoch, checkpoints and stops
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    partial = json.loads((parts / "result.json").read_text())
    assert partial["status"] == "interrupted" and "resume the run" in partial["message"] and not partial["success"]
    assert (parts / "model.pt").is_file()
    stopped = partial["nit"]
    assert 200 <= stopped < epochs

    assert main(args(parts, "--resume")) == code
    resumed = json.loads((parts / "result.json").read_text())
    assert resumed["resumed_at_epoch"] == stopped
    assert _strip(resumed) == _strip(reference)  # bit for bit: ρ, J, ∫V and the whole history
    return resumed


def test_killed_and_resumed_run_equals_the_uninterrupted_run(tmp_path):
    _killed_and_resumed_equals_whole(tmp_path, _args, 1500)


@pytest.mark.slow  # (the plain and nested resumes run by default)
def test_killed_and_resumed_converging_run_equals_the_uninterrupted_run(tmp_path):
    """With the convergence stop on (windows of 300 epochs, loose tests: the cool-down starts
    at 600 and the run stops converged at 900), killed after its first checkpoint."""
    stop = ["stop.enabled=true", "stop.window=300", "stop.cooldown=300", "stop.rho_tol=1", "stop.loss_rtol=0.99"]

    def args(out, *extra):
        a = _args(out)
        a = [v for i, v in enumerate(a) if v != "stop.enabled=false" and not (v == "--option" and a[i + 1] == "stop.enabled=false")]
        for o in stop:
            a += ["--option", o]
        return a + list(extra)

    resumed = _killed_and_resumed_equals_whole(tmp_path, args, 1500)
    assert resumed["stop"]["reason"] == "converged" and resumed["nit"] == 900


@pytest.mark.slow  # (the plain and nested resumes run by default)
def test_killed_and_resumed_compiled_run_equals_the_uninterrupted_run(tmp_path):
    """The same with the torch.compile'd exact Laplacian pass (stochastic LQR, compile=on):
    the resumed process compiles again and continues bit for bit. 1200 epochs leave ρ at 0.356
    (ρ* = 0.05 on its bound, J 12% lower): with the polish off, both runs are unverified by the
    design check."""
    opts = ["epochs=1200", "design.warmup=100", "network.hidden=16,16", "collocation.n_interior=200", "runtime.checkpoint_every=200",
            "runtime.history_stride=10", "runtime.threads=1", "runtime.compile=true", "stop.enabled=false"]

    def args(out, *extra):
        a = ["solve", "stochastic_lqr", "--param", "d=3", "--param", "R=1.5", "--solver", "pinn",
             "--strategy", "simultaneous", "--seed", "3", "--polish", "steps=0", "--out", str(out)]
        for o in opts:
            a += ["--option", o]
        return a + list(extra)

    resumed = _killed_and_resumed_equals_whole(tmp_path, args, 1200)
    assert resumed["compiled"] is True and resumed["laplacian"] == "exact"
    assert resumed["status"] == "unverified" and resumed["self_check"]["design_gradient"][0] > 0


def test_resume_refuses_a_checkpoint_of_another_run(tmp_path, capsys):
    """Any option that changes the numbers, except ``epochs`` (a maximum, which a resumed run
    may raise: test_stopping.py)."""
    assert main(_args(tmp_path, epochs=200)) in (0, 1)
    assert main(_args(tmp_path, "--option", "optimiser.lr=0.002", "--resume", epochs=200)) == 2
    err = capsys.readouterr().err
    assert "option optimiser.lr (0.003 → 0.002)" in err and "Traceback" not in err


@pytest.mark.parametrize(("problem", "solver"), [("stochastic_lqr", "lqr"), ("planar", "galerkin")])
def test_resume_is_refused_where_runs_are_not_checkpointed(tmp_path, capsys, problem, solver):
    code = main(["solve", problem, "--solver", solver, "--strategy", "simultaneous", "--resume",
                 "--out", str(tmp_path)])
    assert code == 2 and "not checkpointed" in capsys.readouterr().err


NESTED = ["--option", "inner.epochs=300", "--option", "inner.warm_epochs=100", "--option", "network.hidden=16,16",
          "--option", "collocation.n_interior=200", "--option", "loss.policy_update_every=100", "--option", "runtime.threads=1",
          "--ipopt", "max_iter=4"]


@pytest.mark.slow  # about a minute; the journal is also tested in test_outer.py
def test_killed_and_resumed_nested_run_equals_the_uninterrupted_run(tmp_path):
    """The journal of inner solves is replayed, IPOPT retraces its steps and the run goes on."""
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    base = ["solve", "planar", "--solver", "pinn", "--strategy", "nested", *NESTED]
    main([*base, "--out", str(whole)])
    reference = json.loads((whole / "result.json").read_text())
    assert reference["nfev"] >= 4

    proc = subprocess.Popen([sys.executable, "-m", "codesign", *base, "--out", str(parts)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    # The second model's folder appears while its solve is being journalled with signals held
    # back, so the SIGTERM below lands after two solves are on disk, whenever it is sent.
    while not (parts / "inner_solves" / "0001").exists():
        assert proc.poll() is None and time.monotonic() < deadline, "the run ended before its second solve"
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "Traceback" not in err, err
    partial = json.loads((parts / "result.json").read_text())
    assert partial["status"] == "interrupted" and "resume the run" in partial["message"]
    assert 2 <= partial["nfev"] < reference["nfev"]

    main([*base, "--out", str(parts), "--resume"])
    resumed = json.loads((parts / "result.json").read_text())
    assert resumed["replayed_inner_solves"] >= 2
    assert _strip(resumed) == _strip({**reference, "replayed_inner_solves": resumed["replayed_inner_solves"]})
