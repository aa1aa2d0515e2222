"""The integrators behind :func:`codesign.simulation.simulate`: batched DOP853 for deterministic
regulators, one trajectory at a time with an exit event for deterministic exit-time problems,
and Euler–Maruyama with interpolated and Brownian-bridge exits for stochastic problems.

Each takes the closed loop ``closed_loop(X, t, rows) ->`` :class:`Flow` (f + g u, L̂ + uᵀRu and,
for a feedback law, the ∂ₓV̂ it came from) for the batch X of the trajectories ``rows`` and
returns the discounted cost of every trajectory with what happened to it;
:mod:`codesign.simulation` turns that into J_sim.

* :mod:`.trajectories`: the shared types (:class:`Flow`, :class:`Budget`, :class:`Trajectories`),
  the one definition of divergence, and the saturation fractions;
* :mod:`.ode`: deterministic regulators and exit-time problems;
* :mod:`.sde`: Euler–Maruyama for stochastic problems.
"""

from .ode import deterministic_exit, deterministic_regulator
from .sde import euler_maruyama
from .trajectories import (DIVERGENCE_WIDTHS, FAR_AT_END, REACHED_RADIUS, REACHED_TAIL, REGULATOR_HORIZON, Budget,
                           Flow, SimulationBudgetError, Trajectories, diverged_states, saturation_fractions)

__all__ = ["deterministic_regulator", "deterministic_exit", "euler_maruyama", "REGULATOR_HORIZON", "REACHED_RADIUS",
           "REACHED_TAIL", "FAR_AT_END", "DIVERGENCE_WIDTHS", "Budget", "SimulationBudgetError", "Flow",
           "Trajectories", "saturation_fractions", "diverged_states"]
