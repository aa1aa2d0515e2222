"""When Algorithm 1 stops: ρ settled and the HJB loss no longer improving, then a cool-down.

``epochs`` is a maximum. At the end of every window of ``stop_window`` epochs (aligned with
the policy refreshes, so that each window holds whole policy rounds) two tests are made:

* **ρ settled**: ρ moved by at most ``rho_tol`` relative (to max(|ρ_i|, 1% of the half-width
  of its bounds)) since the previous window's end, both ends after the ρ warm-up;
* **loss settled**: the window's mean L_HJB is not below (1 − ``loss_rtol``) × the previous
  window's mean.

The first time both hold, the cool-down starts: both learning rates decay (cosine) from
their current values to their final ones over ``stop_cooldown`` epochs, and the run then
stops as *converged*. Without it the run ends at the maximum, where the rates' cosine
schedule over ``epochs`` has decayed them anyway. The state is plain values, checkpointed
with the run, so a stopped or interrupted run resumes bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Callable, Optional

import numpy as np

__all__ = ["StopRule", "CONVERGED", "MAX_EPOCHS", "cosine"]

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
    marks: list = field(default_factory=list)  # [epoch, ρ, mean L_HJB] at the last two window ends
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
        """Record epoch k's L_HJB and ρ (``rho()``, read only at a window's end, after the
        epoch's steps); returns :data:`CONVERGED` once the cool-down has run out, else None."""
        if not self.enabled:
            return None
        if self.cooldown_from is not None:
            if k + 1 >= self.cooldown_from + max(1, min(self.cooldown, total - self.cooldown_from)):
                self.reason = CONVERGED
                return CONVERGED
            return None
        self.loss_sum += float(loss)
        self.loss_count += 1
        if (k + 1) % self.window:
            return None
        mark = [k + 1, [float(v) for v in rho()], self.loss_sum / self.loss_count]
        self.loss_sum, self.loss_count = 0.0, 0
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
                "cooldown_from": self.cooldown_from, "window": self.window, "rho_tol": self.rho_tol,
                "loss_rtol": self.loss_rtol, "cooldown": self.cooldown}


#: The fields of a rule that are its progress, not its settings (everything after ``enabled``).
_PROGRESS = tuple(f.name for f in fields(StopRule))[[f.name for f in fields(StopRule)].index("enabled") + 1:]
