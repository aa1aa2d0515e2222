"""Every long command on a terminal says what it is doing at least every 10 s, and a SIGINT at
any moment (an import, the work, the end) gives exit 130 with every file complete or absent.

The commands run under a pseudo-terminal, as a user at a shell runs them."""

import os
import pty
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

#: The longest silence allowed on a terminal (the heartbeat speaks after 5 s).
MAX_SILENCE = 10.0
#: How long each command is watched before the SIGINT (past the imports and into the work).
WATCH = 16.0

LONG = {
    "nested trajopt": ["solve", "stochastic_lqr", "--solver", "trajopt", "--strategy", "nested"],
    "galerkin": ["solve", "planar", "--solver", "galerkin", "--strategy", "nested", "--option", "degree=20"],
    "simulate": ["simulate", "{slqr}", "--samples", "100000", "--dt", "1e-4"],
    "sweep": ["sweep", "planar", "--seeds", "2", "--option", "epochs=3000"],
    "compare": ["compare", "planar", "--solvers", "galerkin,pinn"],
}


@pytest.fixture(scope="module")
def slqr(tmp_path_factory):
    from codesign.cli import main

    out = tmp_path_factory.mktemp("slqr")
    assert main(["solve", "stochastic_lqr", "--solver", "lqr", "--strategy", "nested", "--out", str(out)]) == 0
    return out


def _start(args, out):
    master, slave = pty.openpty()
    cmd = [sys.executable, "-m", "codesign", *args] + (["--out", str(out)] if args[0] != "simulate" else [])
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=slave, stderr=slave, cwd=Path(__file__).parents[1])
    os.close(slave)
    return proc, master


def _read_for(master, proc, seconds, drain=False):
    """The (time, text) chunks the command writes in ``seconds`` (or until it ends; with
    ``drain``, what an ended command left unread)."""
    chunks, t0 = [], time.monotonic()
    while time.monotonic() - t0 < seconds and (drain or proc.poll() is None):
        ready, _, _ = select.select([master], [], [], 0.2)
        if ready:
            try:
                data = os.read(master, 65536)
            except OSError:
                break
            if not data:
                break
            chunks.append((time.monotonic() - t0, data.decode(errors="replace")))
    return chunks


def _stop(proc, master):
    proc.send_signal(signal.SIGINT)
    try:
        rc = proc.wait(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        rc = "still running 60 s after SIGINT"
    tail = "".join(t for _, t in _read_for(master, proc, 0.5, drain=True))
    os.close(master)
    return rc, tail


def _past_interpreter_startup(proc, timeout: float = 30.0):
    """Wait until codesign's entry point runs (its heartbeat thread exists): before it, in the
    interpreter's own start-up, a SIGINT is Python's, not codesign's (on a loaded machine the
    start-up alone took over a second)."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end and proc.poll() is None:
        try:
            if len(os.listdir(f"/proc/{proc.pid}/task")) >= 2:
                return
        except OSError:
            return
        time.sleep(0.05)


def _partial_files(folder: Path):
    return [p.name for p in folder.rglob(".*") if p.is_file() and ".tmp" in p.name] if folder.exists() else []


@pytest.mark.parametrize("name", [n if n in ("nested trajopt", "galerkin", "simulate") else
                                  pytest.param(n, marks=pytest.mark.slow) for n in LONG])
def test_a_long_command_speaks_every_10_s_and_stops_on_sigint(name, slqr, tmp_path):
    args = [a.format(slqr=slqr) for a in LONG[name]]
    proc, master = _start(args, tmp_path / "out")
    chunks = _read_for(master, proc, WATCH)
    assert proc.poll() is None, f"{name} ended within {WATCH} s; the test needs a longer command"
    times = [0.0] + [t for t, _ in chunks]
    gaps = [b - a for a, b in zip(times, times[1:])] + [WATCH - times[-1]]
    assert max(gaps) <= MAX_SILENCE, (name, [round(g, 1) for g in gaps], "".join(c for _, c in chunks)[-600:])
    rc, tail = _stop(proc, master)
    assert rc == 130, (name, rc, tail[-600:])
    assert "Traceback" not in tail and "internal error" not in tail
    assert not _partial_files(tmp_path / "out") and not _partial_files(slqr)


@pytest.mark.parametrize("at", [1.0, pytest.param(5.0, marks=pytest.mark.slow)])
@pytest.mark.parametrize("name", list(LONG))
def test_a_sigint_early_in_any_command_exits_130(name, at, slqr, tmp_path):
    """At 1 s the command is importing NumPy, CasADi and torch; at 5 s it is loading the problem
    or starting its work."""
    args = [a.format(slqr=slqr) for a in LONG[name]]
    proc, master = _start(args, tmp_path / "out")
    _read_for(master, proc, at)
    _past_interpreter_startup(proc)
    assert proc.poll() is None
    rc, tail = _stop(proc, master)
    assert rc == 130, (name, at, rc, tail[-600:])
    assert "Traceback" not in tail and "internal error" not in tail
    assert not _partial_files(tmp_path / "out")


def test_a_sigint_while_the_problem_file_is_imported_exits_130(tmp_path):
    slow = tmp_path / "slow_import.py"
    slow.write_text("import time\ntime.sleep(30)\n\ndef problem():\n    raise RuntimeError\n")
    proc, master = _start(["evaluate", str(slow), "--solver", "lqr", "--rho", "1"], tmp_path / "out")
    _read_for(master, proc, 8.0)  # past NumPy, CasADi and torch, into the problem file's sleep
    assert proc.poll() is None
    rc, tail = _stop(proc, master)
    assert rc == 130 and "Traceback" not in tail, tail[-600:]


def test_a_sigterm_while_casadi_evaluates_the_closed_loop_exits_130(slqr, tmp_path):
    """SIGTERM inside a CasADi call once surfaced as SystemError ('DM.__array__ returned a
    result with an exception set'), an internal error."""
    proc, master = _start(["simulate", str(slqr), "--samples", "100000", "--dt", "1e-4"], tmp_path / "out")
    _read_for(master, proc, 10.0)
    assert proc.poll() is None
    proc.send_signal(signal.SIGTERM)
    rc = proc.wait(timeout=60)
    tail = "".join(t for _, t in _read_for(master, proc, 0.5, drain=True))
    os.close(master)
    assert rc == 130 and "internal error" not in tail and "Traceback" not in tail, tail[-600:]
    assert not _partial_files(slqr)
