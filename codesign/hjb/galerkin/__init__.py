"""The polynomial Galerkin solver: the successive Galerkin approximation (Beard 1997) of the HJB
equation on a monomial basis, with exact integrals for polynomial problems and a quadrature
rule with an error estimate otherwise (:class:`GalerkinSolver`, :class:`GalerkinValue`)."""

from .solver import GalerkinSolver, GalerkinValue

__all__ = ["GalerkinSolver", "GalerkinValue"]
