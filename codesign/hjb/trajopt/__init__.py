"""The open-loop baseline: direct collocation from nodes of ω, whose optimal open-loop cost is
the value function of a deterministic problem (:class:`TrajoptSolver`, :class:`OpenLoopValue`)."""

from .solver import OpenLoopValue, TrajoptSolver

__all__ = ["TrajoptSolver", "OpenLoopValue"]
