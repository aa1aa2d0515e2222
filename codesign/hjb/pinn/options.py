"""The PINN solver's options, checked when it is built (before any solve)."""

from __future__ import annotations

from ...errors import SettingError
from ..base import check_choices
from .acceleration import compile_mode

__all__ = ["validate_options"]

_AT_LEAST_ONE = ("epochs", "nested_epochs", "nested_warm_epochs", "policy_update_every", "n_interior", "n_boundary",
                 "n_rho", "resample_every", "rho_update_every", "history_stride", "checkpoint_every", "stop_window",
                 "stop_cooldown")


def validate_options(solver) -> None:
    """Raise :class:`~codesign.errors.SettingError` on the first bad option of ``solver``."""
    bad = SettingError
    check_choices(solver, "pinn")  # every Literal[...] setting (formulation, output, noise, laplacian, ...)
    for key in ("compile", "fused"):
        if compile_mode(getattr(solver, key)) is None:
            raise bad(f"pinn: {key} must be auto, on or off, got {getattr(solver, key)!r}")
    if int(solver.probes) < 1:
        raise bad(f"pinn: probes must be ≥ 1, got {solver.probes!r}")
    if not solver.hidden or any(int(h) < 1 for h in solver.hidden):
        raise bad(f"pinn: hidden must be positive widths, got {solver.hidden!r}")
    for key in _AT_LEAST_ONE:
        if int(getattr(solver, key)) < 1:
            raise bad(f"pinn: {key} must be ≥ 1, got {getattr(solver, key)!r}")
    if int(solver.finish_iterations) < 0:
        raise bad(f"pinn: finish_iterations must be ≥ 0 (0: off), got {solver.finish_iterations!r}")
    if int(solver.threads) < 0 or int(solver.torch_threads) < 1:
        raise bad(f"pinn: threads must be ≥ 0 (0: the usable CPUs) and torch_threads ≥ 1, "
                  f"got {solver.threads!r} and {solver.torch_threads!r}")
    if not 0 <= int(solver.seed) < 2 ** 32:
        raise bad(f"pinn: seed must be a whole number 0 … {2 ** 32 - 1}, got {solver.seed!r}")
    if not (solver.rho_tol >= 0 and 0 <= solver.loss_rtol < 1):
        raise bad(f"pinn: rho_tol must be ≥ 0 and loss_rtol in [0, 1), got {solver.rho_tol!r}, {solver.loss_rtol!r}")
    for key in ("nested_tol", "grad_clip", "rho_track"):  # 0: off
        if not 0 <= getattr(solver, key) < float("inf"):
            raise bad(f"pinn: {key} must be ≥ 0 and finite (0: off), got {getattr(solver, key)!r}")
    if not (solver.lr > 0 and solver.rho_lr > 0 and solver.noise_scale >= 0):
        raise bad("pinn: learning rates must be positive and noise_scale ≥ 0")
    if not 0 <= solver.rho_beta2 < 1:
        raise bad(f"pinn: rho_beta2 must be in [0, 1) (Adam's second-moment decay), got {solver.rho_beta2!r}")
    dev = str(solver.device)
    if not (dev == "cpu" or dev.startswith("cuda")):
        raise bad(f"pinn: device must be cpu or cuda[:N], got {dev!r}")
