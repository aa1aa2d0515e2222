"""The outer loop on ρ: CasADi NLPs solved by IPOPT, nested or simultaneous."""

from .callback import InnerSolveCallback
from .nested import solve_nested
from .polish import Polish
from .result import CoDesignResult, evaluate_design
from .simultaneous import solve_simultaneous

__all__ = ["InnerSolveCallback", "CoDesignResult", "Polish", "evaluate_design", "solve_nested", "solve_simultaneous"]
