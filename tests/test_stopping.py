"""Algorithm 1's convergence stop: the tests, the cool-down, the record and resuming."""

import json

import numpy as np
import pytest

from codesign.cli import main
from codesign.hjb.pinn.stopping import CONVERGED, MAX_EPOCHS, StopRule, cosine


def _rule(**kw):
    args = dict(window=100, rho_tol=1e-3, loss_rtol=0.05, cooldown=50, rho_warmup=100, update_rho=True,
                floor=[0.01])
    args.update(kw)
    return StopRule(**args)


def test_a_settled_run_cools_down_and_stops_converged():
    """ρ and the loss constant: both tests hold at the second window end after the warm-up
    (epoch 300: windows 100–200 and 200–300), the rates then decay to their final values
    over the cool-down and the run stops at 350."""
    rule, total = _rule(), 1000
    stopped = None
    for k in range(total):
        rate = rule.rate(1.0, 0.01, k, 0, total)
        if rule.cooldown_from is None:
            assert rate == cosine(1.0, 0.01, k, total)
        if rule.observe(k, 1.0, lambda: np.array([2.0]), total) == CONVERGED:
            stopped = k
            break
    assert (rule.rho_settled_at, rule.loss_settled_at, rule.cooldown_from) == (300, 200, 300)
    assert stopped == 349 and rule.summary(stopped + 1, total)["reason"] == CONVERGED
    assert rule.rate(1.0, 0.01, 349, 0, total) == pytest.approx(0.01, abs=2e-3)
    assert rule.rate(1.0, 0.01, 300, 0, total) == pytest.approx(cosine(1.0, 0.01, 300, total))


@pytest.mark.parametrize("case", ["rho_moves", "loss_improves"])
def test_a_run_that_does_not_settle_runs_to_the_maximum(case):
    rule, total = _rule(), 1000
    for k in range(total):
        rho = np.array([2.0 + (0.01 * k if case == "rho_moves" else 0.0)])
        loss = 0.9 ** (k / 100) if case == "loss_improves" else 1.0
        assert rule.observe(k, loss, lambda: rho, total) is None
    summary = rule.summary(total, total)
    assert summary["reason"] == MAX_EPOCHS and summary["cooldown_from"] is None
    assert (summary["rho_settled_at"] is None) == (case == "rho_moves")
    assert (summary["loss_settled_at"] is None) == (case == "loss_improves")


def test_state_round_trips():
    rule = _rule()
    for k in range(250):
        rule.observe(k, 1.0 / (k + 1), lambda: np.array([2.0]), 1000)
    again = StopRule.from_state(json.loads(json.dumps(rule.state())))
    assert again == rule


def _solve(out, *options, resume=False):
    # the stop alone: no self-check and no polish (200 epochs leave ρ beyond the polish's reach)
    args = ["solve", "planar", "--solver", "pinn", "--strategy", "simultaneous", "--check", "enabled=false",
            "--polish", "steps=0",
            "--option", "design.warmup=50", "--option", "stop.window=50", "--option", "stop.cooldown=50",
            "--option", "loss.policy_update_every=50", "--option", "runtime.checkpoint_every=50", "--out", str(out)]
    for o in options:
        args += ["--option", o]
    rc = main(args + (["--resume"] if resume else []))
    return rc, json.loads((out / "result.json").read_text())


def test_a_converging_run_stops_before_its_maximum_and_says_so(tmp_path):
    rc, rec = _solve(tmp_path, "epochs=2000", "stop.rho_tol=1", "stop.loss_rtol=0.99")
    assert rc == 0 and rec["status"] == "success"
    assert rec["stop"]["reason"] == "converged" and rec["nit"] == 200 < 2000
    assert rec["stop"]["cooldown_from"] == 150 and "converged (ρ settled at epoch 150" in rec["message"]
    assert rec["history"][-1]["stopped"] == "converged"
    # resumed with a larger maximum, a converged run has nothing left to do
    rc2, again = _solve(tmp_path, "epochs=4000", "stop.rho_tol=1", "stop.loss_rtol=0.99", resume=True)
    assert rc2 == 0 and again["rho"] == rec["rho"] and again["nit"] == 200


def test_a_run_that_reaches_its_maximum_says_so_and_resumes_with_a_larger_one(tmp_path):
    rc, rec = _solve(tmp_path, "epochs=150", "stop.rho_tol=0")
    assert rc == 1 and rec["status"] == "maximum_iterations_exceeded"
    assert rec["stop"]["reason"] == "max_epochs" and "the maximum of 150 epochs was reached" in rec["message"]
    rc2, more = _solve(tmp_path, "epochs=250", "stop.rho_tol=0", resume=True)
    assert more["nit"] == 250 and more["resumed_at_epoch"] == 150 and more["stop"]["max_epochs"] == 250
