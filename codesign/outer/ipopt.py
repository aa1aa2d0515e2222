"""IPOPT for the outer NLP: its options (ours, then the caller's, checked before any work on a
one-variable NLP with IPOPT's printout captured for the reason of a refusal), and its return
status in the library's words."""

from __future__ import annotations

from typing import Optional

from ..vocabulary import RunStatus

__all__ = ["ipopt_settings", "check_ipopt_options", "ipopt_status"]


def ipopt_settings(tol: float, max_iter: int, verbose: bool, *overrides: Optional[dict]) -> dict:
    """``nlpsol`` options: quiet IPOPT with ``tol`` (acceptable at 100·tol), then the overrides in order."""
    opts = {
        "ipopt.tol": tol,
        "ipopt.acceptable_tol": max(tol, 1e-8) * 100,
        "ipopt.max_iter": max_iter,
        "ipopt.print_level": 5 if verbose else 0,
        "ipopt.sb": "yes",
        "print_time": False,
        # a failed inner solve returns NaN, which IPOPT backtracks from; the failure is in
        # the run's history, so CasADi's per-evaluation warning is only noise (unless verbose)
        "show_eval_warnings": bool(verbose),
    }
    for extra in overrides:
        for k, v in (extra or {}).items():
            opts[f"ipopt.{k}"] = v
    return opts


def check_ipopt_options(options: Optional[dict]) -> None:
    """Refuse IPOPT options that IPOPT does not know or accept, and non-finite numbers
    (``tol=inf`` is accepted by IPOPT and turns every run into a success), before any work:
    they are tried on a one-variable NLP, IPOPT's printout captured for the reason."""
    import math

    from ..errors import UsageError

    if not options:
        return
    for key, value in options.items():
        if isinstance(value, float) and not math.isfinite(value):
            raise UsageError(f"IPOPT option {key}={value}: IPOPT options must be finite numbers")
    import casadi as ca

    x = ca.SX.sym("x")
    opts = {f"ipopt.{k}": v for k, v in options.items()}
    opts.update({"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False})
    out = _captured_stdout()
    try:
        with out:
            ca.nlpsol("ipopt_options_check", "ipopt", {"x": x, "f": x * x}, opts)(x0=1.0)
    except RuntimeError as e:
        lines = [ln.strip() for ln in (out.text + "\n" + str(e)).splitlines() if ln.strip()]
        why = next((ln for ln in lines if "No such IPOPT option" in ln or "not a valid setting" in ln
                    or "type mismatch" in ln), lines[-1] if lines else "rejected")
        why = why.split(": ", 1)[-1] if why.startswith(".../") else why
        raise UsageError(f"IPOPT options {', '.join(f'{k}={v}' for k, v in options.items())}: IPOPT refuses them "
                         f"({why}); see IPOPT's option list") from None


class _captured_stdout:
    """Standard output, Python's (where CasADi sends IPOPT's printout) and file descriptor 1,
    into buffers for the block; ``text`` holds what was printed."""

    def __enter__(self):
        import io
        import os
        import sys
        import tempfile

        sys.stdout.flush()
        self._file = tempfile.TemporaryFile()
        self._saved = os.dup(1)
        os.dup2(self._file.fileno(), 1)
        self._py, self._buffer = sys.stdout, io.StringIO()
        sys.stdout = self._buffer
        self.text = ""
        return self

    def __exit__(self, *exc):
        import os
        import sys

        sys.stdout = self._py
        os.dup2(self._saved, 1)
        os.close(self._saved)
        self._file.seek(0)
        self.text = self._buffer.getvalue() + self._file.read().decode("utf-8", "replace")
        self._file.close()
        return False


def ipopt_status(stats: dict) -> tuple[bool, RunStatus, str]:
    """(success, status, message) from IPOPT's stats."""
    rs = stats.get("return_status", "unknown")
    status = RunStatus.from_ipopt(rs)
    if status == RunStatus.SUCCESS:
        return True, status, "IPOPT: optimal solution found"
    if status == RunStatus.ACCEPTABLE:
        return True, status, "IPOPT: solved to acceptable level (the objective's noise floor was reached)"
    return False, status, f"IPOPT stopped with status {rs}"
