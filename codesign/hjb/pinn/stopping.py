"""When Algorithm 1 stops: ρ settled and the HJB loss no longer improving, then a cool-down.

``epochs`` is a maximum. At the end of every window of ``stop_window`` epochs (aligned with
the policy refreshes, so that each window holds whole policy rounds) two tests are made:

* **ρ settled**: the window's mean ρ moved by at most ``rho_tol`` relative (to max(|ρ_i|, 1%
  of the half-width of its bounds)) from the previous window's mean, both windows after the
  ρ warm-up (means, not end points: late in a run ρ's noisy steps wander about as far as
  the tolerance);
* **loss settled**: the window's mean L_HJB is not below (1 − ``loss_rtol``) × the previous
  window's mean.

The first time both hold, the cool-down starts: both learning rates decay (cosine) from
their current values to their final ones over ``stop_cooldown`` epochs, and the run then
stops as *converged*, with ρ the mean of its iterates over the cool-down (Polyak–Ruppert
averaging: the wander of the last noisy steps averages out instead of freezing wherever
the decay caught it; V̂ is parametric in ρ, so the solution is evaluated there). Without it
the run ends at the maximum, where the rates' cosine schedule over ``epochs`` has decayed
them anyway. The state is plain values, checkpointed with the run, so a stopped or
interrupted run resumes bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Callable, Optional

import numpy as np

__all__ = ["StopRule", "CONVERGED", "MAX_EPOCHS", "cosine", "stop_rule"]

CONVERGED = "converged"
MAX_EPOCHS = "max_epochs"


def cosine(lr0: float, lr1: float, t: float, T: float) -> float:
    """lr0 → lr1 along half a cosine over T (t clipped to [0, T])."""
    T = max(T, 1)
    return lr1 + 0.5 * (lr0 - lr1) * (1 + math.cos(math.pi * min(max(t, 0), T) / T))


@dataclass
class StopRule:
    """The two tests, their window and the cool-down (see the module docstring)."""

    window: int
    rho_tol: float
    loss_rtol: float
    cooldown: int
    rho_warmup: int
    update_rho: bool
    floor: list = field(default_factory=list)
    enabled: bool = True
    # state
    loss_sum: float = 0.0
    loss_count: int = 0
    rho_sum: list = field(default_factory=list)  # Σ ρ over the current window
    marks: list = field(default_factory=list)  # [epoch, mean ρ, mean L_HJB] of the last two windows
    average_sum: list = field(default_factory=list)  # Σ ρ over the cool-down
    average_count: int = 0
    rho_settled_at: Optional[int] = None
    loss_settled_at: Optional[int] = None
    cooldown_from: Optional[int] = None
    reason: Optional[str] = None

    @classmethod
    def off(cls) -> "StopRule":
        """A rule that never stops a run (its schedule is the plain cosine)."""
        return cls(window=1, rho_tol=0.0, loss_rtol=0.0, cooldown=1, rho_warmup=0, update_rho=False, enabled=False)

    def state(self) -> dict:
        return asdict(self)

    @classmethod
    def from_state(cls, d: dict) -> "StopRule":
        return cls(**d)

    def resumed(self, state: dict) -> "StopRule":
        """This rule's settings with the progress of a checkpointed ``state`` (the settings may
        differ only where the options may: a larger maximum of epochs)."""
        return replace(self, **{k: state[k] for k in _PROGRESS})

    # ------------------------------------------------------------ the schedule
    def rate(self, lr0: float, lr1: float, k: int, k0: int, total: int) -> float:
        """The learning rate at epoch k of a schedule that starts at k0 (the ρ warm-up for ρ)."""
        cd = self.cooldown_from
        if cd is None or k < cd:
            return cosine(lr0, lr1, k - k0, total - k0)
        length = max(1, min(self.cooldown, total - cd))
        return cosine(cosine(lr0, lr1, cd - k0, total - k0), lr1, k - cd, length)

    # ------------------------------------------------------------ the tests
    def observe(self, k: int, loss: float, rho: Callable[[], np.ndarray], total: int) -> Optional[str]:
        """Record epoch k's L_HJB and ρ (``rho()``, after the epoch's steps); returns
        :data:`CONVERGED` once the cool-down has run out (then :meth:`average` is the final ρ), else None."""
        if not self.enabled:
            return None
        if self.cooldown_from is not None:
            self.average_sum = _add(self.average_sum, rho())
            self.average_count += 1
            if k + 1 >= self.cooldown_from + max(1, min(self.cooldown, total - self.cooldown_from)):
                self.reason = CONVERGED
                return CONVERGED
            return None
        self.loss_sum += float(loss)
        self.loss_count += 1
        self.rho_sum = _add(self.rho_sum, rho())
        if (k + 1) % self.window:
            return None
        mark = [k + 1, [v / self.loss_count for v in self.rho_sum], self.loss_sum / self.loss_count]
        self.loss_sum, self.loss_count, self.rho_sum = 0.0, 0, []
        self.marks = (self.marks + [mark])[-2:]
        if len(self.marks) < 2:
            return None
        (e0, r0, m0), (e1, r1, m1) = self.marks
        rho_ok = not self.update_rho or (e0 > self.rho_warmup and self._rho_change(r0, r1) <= self.rho_tol)
        loss_ok = m1 >= (1 - self.loss_rtol) * m0
        if rho_ok and self.rho_settled_at is None:
            self.rho_settled_at = e1
        if loss_ok and self.loss_settled_at is None:
            self.loss_settled_at = e1
        if rho_ok and loss_ok and e1 < total:
            self.cooldown_from = e1
        return None

    def average(self) -> Optional[np.ndarray]:
        """The mean of ρ over the cool-down (None before it)."""
        return np.asarray(self.average_sum) / self.average_count if self.average_count else None

    def _rho_change(self, r0, r1) -> float:
        r0, r1 = np.asarray(r0, float), np.asarray(r1, float)
        scale = np.maximum(np.abs(r1), np.asarray(self.floor, float) if self.floor else 0.0)
        scale = np.where(scale > 0, scale, 1.0)
        return float(np.max(np.abs(r1 - r0) / scale))

    def summary(self, epochs_run: int, total: int) -> dict:
        """What result.json records about the stop."""
        reason = self.reason or (MAX_EPOCHS if epochs_run >= total else None)
        return {"reason": reason, "epochs": epochs_run, "max_epochs": total,
                "rho_settled_at": self.rho_settled_at, "loss_settled_at": self.loss_settled_at,
                "cooldown_from": self.cooldown_from, "rho_averaged_over": self.average_count or None,
                "window": self.window, "rho_tol": self.rho_tol, "loss_rtol": self.loss_rtol, "cooldown": self.cooldown}


def _add(total: list, rho) -> list:
    values = [float(v) for v in rho]
    return values if not total else [a + b for a, b in zip(total, values)]


#: The fields of a rule that are its progress, not its settings (everything after ``enabled``).
_PROGRESS = tuple(f.name for f in fields(StopRule))[[f.name for f in fields(StopRule)].index("enabled") + 1:]


def stop_rule(solver, tr, update_rho: bool) -> StopRule:
    """The convergence stop of a run (:mod:`.stopping`), from the solver's options; ρ's change
    is measured relative to max(|ρ_i|, the floor of the trainer's relative ρ step)."""
    return StopRule(window=int(solver.stop.window), rho_tol=float(solver.stop.rho_tol), loss_rtol=float(solver.stop.loss_rtol),
                    cooldown=int(solver.stop.cooldown), rho_warmup=int(solver.design.warmup), update_rho=update_rho,
                    floor=tr.rho_floor.detach().cpu().double().numpy().tolist(), enabled=solver.stop.enabled)
