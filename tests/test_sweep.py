"""codesign sweep: parallel seeds, summary, band figures, resume after an interrupt, Dask."""

import json
import signal
import subprocess
import sys
import time

import pytest

from codesign.cli import main

#: Tiny runs of a fixed budget, whose V̂ the self-check would (rightly) not confirm: it is off
#: here, the sweep mechanics are what is tested.
TINY = ["--option", "epochs=600", "--option", "design.warmup=100", "--option", "network.hidden=16,16",
        "--option", "collocation.n_interior=200", "--option", "runtime.checkpoint_every=100", "--option", "runtime.history_stride=20",
        "--option", "stop.enabled=false", "--check", "enabled=false", "--polish", "steps=0"]  # the sweep's machinery, not the polish


def _sweep(out, seeds=3, *extra):
    return ["sweep", "planar", "--seeds", str(seeds), "--workers", "2", *TINY, "--out", str(out), *extra]


def _rows(out):
    return {r["seed"]: r for r in json.loads((out / "summary.json").read_text())["rows"]}


@pytest.mark.slow  # about a minute; the default run keeps the two-seed Dask sweep and the SIGINT test
def test_sweep_writes_the_summary_and_figures_and_resumes_after_an_interrupt(tmp_path):
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    assert main(_sweep(whole)) == 0
    ref = _rows(whole)
    summary = json.loads((whole / "summary.json").read_text())
    assert summary["finished"] == 3 and len(summary["rho_mean"]) == 1 and summary["J_sim_mean"] is not None
    for f in ("summary.md", "summary.csv", "rho_band.png", "loss_band.png"):
        assert (whole / f).stat().st_size > 0
    assert all((whole / f"seed-{s}" / "simulation.json").is_file() for s in range(3))

    proc = subprocess.Popen([sys.executable, "-m", "codesign", *_sweep(parts)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 180
    while not any((parts / f"seed-{s}" / "checkpoint.pt").exists() for s in range(3)):
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read() if proc.poll() else "slow"
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=180)
    assert proc.returncode == 130 and "Traceback" not in err, err
    partial = _rows(parts)
    assert any(r["status"] == "interrupted" for r in partial.values()) or len(partial) < 3

    assert main(_sweep(parts)) == 0  # finished seeds are skipped, interrupted ones resume
    resumed = _rows(parts)
    for s in range(3):
        assert resumed[s]["status"] == "success"
        assert resumed[s]["rho"] == ref[s]["rho"] and resumed[s]["J"] == ref[s]["J"]  # bit for bit
    again = _rows(parts) if main(_sweep(parts)) == 0 else None
    assert again is not None and all(r["skipped"] for r in again.values())


def test_dask_executor_runs_a_two_seed_sweep_on_a_local_cluster(tmp_path):
    assert main(_sweep(tmp_path, 2, "--executor", "dask", "--no-simulate")) == 0
    rows = _rows(tmp_path)
    assert sorted(rows) == [0, 1] and all(r["status"] == "success" for r in rows.values())
    assert rows[0]["rho"] != rows[1]["rho"]  # different seeds, different runs


def test_sweep_bad_input(tmp_path, capsys):
    assert main(["sweep", "planar", "--seeds", "0", "--out", str(tmp_path)]) == 2
    assert main(["sweep", "planar", "--seeds", "2", "--option", "bogus=1", "--out", str(tmp_path)]) == 2
    assert "valid options" in capsys.readouterr().err


def test_a_failed_seed_is_reported_with_its_reason_and_no_figure_is_claimed(tmp_path, capsys):
    """A failed seed was listed without why, and the sweep then said it wrote band
    figures that did not exist."""
    rc = main(["sweep", "planar", "--solver", "galerkin", "--strategy", "nested", "--option", "degree=4",
               "--option", "max_iter=1", "--seeds", "1", "--workers", "1", "--no-simulate", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 1 and "why:" in out and "no band figures" in out and "rho_band.png" not in out
    assert json.loads((tmp_path / "summary.json").read_text())["figures"] == []
