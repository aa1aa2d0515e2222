"""Stochastic exit-time problems: Galerkin's right root or an honest not_converged, and the PINN
against a stochastic closed form.

References: ``problems/noisy_quartic.py``'s closed form (V* = (W + c₀)/ρ, in the degree-4 basis),
and, on ``problems/noisy_oscillator.py``, the HJB residual itself measured on samples of ω."""

import math

import numpy as np
import pytest

from codesign.hjb.base import relative_hjb_residual, residual_samples
from codesign.hjb.galerkin.solver import RELATIVE_RESIDUAL, GalerkinSolver
from codesign.loading import load_problem
from codesign.outer import solve_nested
from codesign.vocabulary import InnerStatus
from problems import noisy_quartic

from tolerances import STOCHASTIC_EXIT_EXACT_RTOL, STOCHASTIC_EXIT_PINN_RHO_RTOL


@pytest.mark.parametrize("d", [2, 6])
def test_the_stochastic_closed_form_is_solved_exactly(d):
    """At d = 6 the projected equations' successive approximation lands on a spurious root (35%
    of the HJB left); the least-squares refinement finds the exact coefficients."""
    pb = load_problem("noisy_quartic", {"d": str(d)})[0]
    rho = np.array([1.3])
    sol = GalerkinSolver(degree=4).solve(pb, rho)
    C = noisy_quartic.constants(d)[2]
    assert sol.success and sol.status == InnerStatus.CONVERGED
    assert abs(sol.integral_V / (C / 1.3) - 1) < STOCHASTIC_EXIT_EXACT_RTOL
    assert abs(sol.grad_integral_V[0] / (-C / 1.3 ** 2) - 1) < STOCHASTIC_EXIT_EXACT_RTOL
    X = pb.sample(np.random.default_rng(5), 400)
    exact = pb.evaluate("exact_value", X, rho)
    assert np.max(np.abs(sol.value_function.value(X) - exact)) < STOCHASTIC_EXIT_EXACT_RTOL * np.max(np.abs(exact))
    assert (sol.info.get("least_squares") is not None) == (d == 6)


def test_the_nested_stochastic_design_is_the_closed_forms():
    pb = load_problem("noisy_quartic", {"d": "2"})[0]
    res = solve_nested(pb, GalerkinSolver(degree=4), check=None)
    rho_star, J_star = noisy_quartic.optimum(2)
    assert res.success
    assert abs(res.rho[0] / rho_star - 1) < 1e-6 and abs(res.fun / J_star - 1) < 1e-8


@pytest.mark.parametrize("degree", [6, 8])
def test_galerkin_on_the_noisy_oscillator_never_claims_a_root_that_solves_nothing(degree):
    """Over ρ ∈ [0.1, 4]: each solve is converged with an HJB residual below RELATIVE_RESIDUAL of
    the equation's terms (measured here, independently of the solver's own report), or it is
    not_converged; the spurious root at ρ = 1 (degree 8: 36% of the HJB left) is never success."""
    pb = load_problem("noisy_oscillator", {})[0]
    solver = GalerkinSolver(degree=degree)
    Xr = residual_samples(pb, seed=12345)
    for rho in np.linspace(0.1, 4.0, 9):
        sol = solver.solve(pb, np.array([rho]))
        if sol.success:
            rel = relative_hjb_residual(pb, [rho], sol.value_function, Xr)
            assert rel < RELATIVE_RESIDUAL and math.isfinite(sol.integral_V), (degree, rho, rel)
        else:
            assert sol.status in (InnerStatus.NOT_CONVERGED, InnerStatus.DIVERGED), (degree, rho, sol.status)
            assert "residual" in sol.message


@pytest.mark.slow
@pytest.mark.parametrize("d", [2, 6])
def test_algorithm_1_with_the_defaults_finds_the_stochastic_closed_forms_design(d):
    from codesign.hjb import PINNSolver
    from codesign.outer import solve_simultaneous

    pb = load_problem("noisy_quartic", {"d": str(d)})[0]
    res = solve_simultaneous(pb, PINNSolver(seed=0))
    rho_star, J_star = noisy_quartic.optimum(d)
    assert res.success, res.message
    assert abs(res.rho[0] / rho_star - 1) < STOCHASTIC_EXIT_PINN_RHO_RTOL and abs(res.fun / J_star - 1) < STOCHASTIC_EXIT_PINN_RHO_RTOL
