"""Every solver on a nonlinear problem whose value function and optimum are known exactly.

``problems/nevistic_primbs.py``: V*(ρ, x) = (x1²/2 + x2²)/ρ with non-polynomial dynamics
(cos 2x1 in the drift and the input gain), u* = −(cos 2x1 + 2) x2, and
ρ* = (2 w_p)^(−1/2), J* = (2 w_p)^(1/2). The reference is the closed form, derived in the
problem's docstring by substitution into the HJB equation, independent of every solver.
"""

import numpy as np
import pytest

from codesign.hjb import GalerkinSolver, PINNSolver
from codesign.loading import load_problem
from codesign.outer import solve_nested, solve_simultaneous

import problems.nevistic_primbs as npx

from tolerances import CLOSED_FORM_GALERKIN_RTOL, CLOSED_FORM_PINN_CONTROL_RTOL, CLOSED_FORM_PINN_VALUE_RTOL


@pytest.fixture(scope="module")
def pb():
    return load_problem("nevistic_primbs", {})[0]


def _exact_control(X):
    return -(np.cos(2 * X[:, 0]) + 2) * X[:, 1]


@pytest.mark.parametrize("degree", [2, 4, 6])
@pytest.mark.parametrize("rho", [1.0, 3.7, 6.0])
def test_galerkin_recovers_the_closed_form_value_and_feedback(pb, rho, degree):
    """Degree 4 at ρ = 3.7 and 6 starts from an LQR control whose projected value dips below
    zero (a coarse-basis artefact: the control stabilises the domain) and must still converge."""
    sol = GalerkinSolver(degree=degree).solve(pb, [rho])
    assert sol.success
    X = pb.sample(np.random.default_rng(0), 400)
    V = npx.value(X, rho)
    assert np.linalg.norm(sol.value(X) - V) / np.linalg.norm(V) < CLOSED_FORM_GALERKIN_RTOL
    assert abs(sol.integral_V - 0.5 / rho) < CLOSED_FORM_GALERKIN_RTOL
    np.testing.assert_allclose(sol.policy(X)[:, 0], _exact_control(X), rtol=1e-7, atol=1e-9)
    # d∫ωV/dρ = −1/(2ρ²), by the implicit-function gradient
    assert abs(sol.grad_integral_V[0] + 0.5 / rho**2) < 1e-8


@pytest.mark.parametrize("strategy", [solve_nested, solve_simultaneous])
@pytest.mark.parametrize("w_p", [0.1, 0.03])
def test_galerkin_codesign_reaches_the_exact_optimum(strategy, w_p):
    pb = load_problem("nevistic_primbs", {"w_p": str(w_p)})[0]
    rho_star, J_star = npx.optimum(w_p)
    res = strategy(pb, GalerkinSolver(degree=4))
    assert res.success
    assert abs(res.rho[0] - rho_star) < 1e-5 * rho_star
    assert abs(res.fun - J_star) < 1e-9


@pytest.mark.slow  # about 45 s; the PINN against a closed form runs by default in test_high_dimension_agreement.py
def test_pinn_inner_solve_matches_the_closed_form(pb):
    rho = 2.0
    sol = PINNSolver(seed=0).solve(pb, [rho])
    assert sol.success
    X = pb.sample(np.random.default_rng(1), 2000)
    V = npx.value(X, rho)
    assert np.linalg.norm(sol.value(X) - V) / np.linalg.norm(V) < CLOSED_FORM_PINN_VALUE_RTOL
    u = _exact_control(X)
    assert np.linalg.norm(sol.policy(X)[:, 0] - u) / np.linalg.norm(u) < CLOSED_FORM_PINN_CONTROL_RTOL
    assert abs(sol.integral_V / (0.5 / rho) - 1) < CLOSED_FORM_PINN_VALUE_RTOL


def test_bad_weight_is_refused_with_the_reason():
    with pytest.raises(Exception, match="w_p must be in"):
        load_problem("nevistic_primbs", {"w_p": "5"})
