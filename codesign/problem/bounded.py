"""The problem's actuator: bounded inputs |u_i| ≤ a_i(ρ) and their evaluations in float64.

:class:`BoundedInputs` is the part of :class:`~codesign.problem.model.Problem` that knows its
``control_limit`` and ``saturation``: the bounds at a design, the control's running cost and the
Hamiltonian's minimum over the admissible inputs, through the one actuator model of
:mod:`.actuator`.
"""

from __future__ import annotations

import functools
from typing import Optional

import numpy as np

from .actuator import Actuator

__all__ = ["BoundedInputs"]


class BoundedInputs:
    """Mixed into :class:`~codesign.problem.model.Problem` (which holds ``control_limit``,
    ``saturation``, ``control_weight``, ``m`` and ``symbolic``)."""

    @property
    def is_bounded(self) -> bool:
        """True where the inputs have a ``control_limit``."""
        return self.control_limit is not None

    @functools.cached_property
    def actuator(self) -> Optional[Actuator]:
        """The saturation model of a bounded problem (None when the input is unbounded)."""
        if self.control_limit is None:
            return None
        return Actuator(self.saturation, np.diag(self.control_weight))

    def control_limit_at(self, rho) -> np.ndarray:
        """The input bounds a(ρ): (m,) for one design (l,), (N, m) for one per row (N, l)."""
        R = np.asarray(rho, float)
        out = np.asarray(self.symbolic.control_limit_function(R.reshape(-1, 1) if R.ndim == 1 else R.T))
        return out.ravel() if R.ndim == 1 else out.T.reshape(len(R), self.m)

    def _limit_rows(self, rho, N) -> np.ndarray:
        a = self.control_limit_at(rho)
        return a if a.ndim == 2 else np.broadcast_to(a, (N, self.m))

    def control_cost(self, U, rho) -> np.ndarray:
        """The running cost of the control, (N,): uᵀRu, or W(u) of a ``tanh`` saturation."""
        U = np.atleast_2d(np.asarray(U, float))
        if self.actuator is None or self.actuator.kind == "clip":
            return ((U @ self.control_weight) * U).sum(1)
        return self.actuator.cost(U, self._limit_rows(rho, len(U)))

    def hamiltonian_min(self, gTdV, rho) -> np.ndarray:
        """min_u W(u) + uᵀ(gᵀ∂ₓV) over the admissible inputs, from gᵀ∂ₓV (N, m): (N,)."""
        gTdV = np.atleast_2d(np.asarray(gTdV, float))
        if self.actuator is None:
            return -0.25 * ((gTdV @ np.linalg.inv(self.control_weight)) * gTdV).sum(1)
        return self.actuator.hamiltonian_min(gTdV, self._limit_rows(rho, len(gTdV)))
