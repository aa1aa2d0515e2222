"""The outer loop on ρ: CasADi NLPs solved by IPOPT, nested or simultaneous."""

from .callback import InnerSolveCallback
from .nested import solve_nested
from .polish import Polish
from .fixed_design import evaluate_design
from .result import CoDesignResult
from .simultaneous import solve_simultaneous

__all__ = ["InnerSolveCallback", "CoDesignResult", "Polish", "evaluate_design", "solve_nested", "solve_simultaneous"]
