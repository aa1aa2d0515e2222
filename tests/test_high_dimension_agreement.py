"""Galerkin and the PINN agree in high dimension, each against a closed form.

``problems/mixed_quartic.py`` at d = 6: a nonlinear regulator whose value function is quartic
and couples every coordinate (V* = W(Qx)/ρ, Q the DCT matrix), with a closed-form optimum.
Galerkin (degree 4, exact integration) contains V* and must meet it to round-off; the PINN
(Algorithm 1) is an approximation, and its tolerances are those it was measured to reach.
"""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from codesign.hjb import GalerkinSolver, PINNSolver
from codesign.loading import load_problem
from codesign.outer import solve_nested, solve_simultaneous

_spec = importlib.util.spec_from_file_location("mixed_quartic", Path(__file__).parents[1] / "problems" / "mixed_quartic.py")
mq = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(mq)

#: Galerkin against the closed form: V* is in the basis and the integrals are exact.
GALERKIN_RHO_RTOL, GALERKIN_V_RTOL = 1e-6, 1e-9
#: PINN, 3000 epochs (FAST): measured ρ +0.09% and +0.65%, V̂ relative L² error 0.78% and 1.02% (seeds 0, 1).
FAST_RHO_RTOL, FAST_V_RTOL = 0.02, 0.025
#: PINN defaults (slow): measured at d = 6, seed 0: ρ −0.64%, ∫ωV̂ +0.11%.
DEFAULT_RHO_RTOL, DEFAULT_V_RTOL = 0.01, 0.02


def _rel_l2(a, b):
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


@pytest.fixture(scope="module")
def d6():
    return load_problem("problems/mixed_quartic.py", {"d": "6"})[0]


@pytest.fixture(scope="module")
def galerkin_d6(d6):
    return solve_nested(d6, GalerkinSolver(degree=4), check=None)


def _check(pb, gal, pinn, rho_tol, v_tol):
    rho_star = mq.optimum(pb.n)[0]
    X = pb.sample(np.random.default_rng(2024), 4096)
    assert gal.success and abs(gal.rho[0] / rho_star - 1) < GALERKIN_RHO_RTOL
    assert _rel_l2(gal.solution.value(X), pb.V_exact(X, gal.rho)) < GALERKIN_V_RTOL
    assert abs(pinn.rho[0] / rho_star - 1) < rho_tol
    V_pinn = pinn.solution.value(X)
    assert _rel_l2(V_pinn, pb.V_exact(X, pinn.rho)) < v_tol
    # and the two solvers against each other, at the PINN's design
    at = GalerkinSolver(degree=4).solve(pb, pinn.rho)
    assert _rel_l2(V_pinn, at.value(X)) < v_tol
    assert abs(pinn.rho[0] / gal.rho[0] - 1) < rho_tol


def test_galerkin_and_pinn_agree_in_six_dimensions(d6, galerkin_d6):
    pinn = solve_simultaneous(d6, PINNSolver(epochs=3000, design={"warmup": 300}, runtime={"progress": False}), check=None)
    _check(d6, galerkin_d6, pinn, FAST_RHO_RTOL, FAST_V_RTOL)


@pytest.mark.slow
def test_galerkin_and_pinn_agree_in_six_dimensions_with_the_defaults(d6, galerkin_d6):
    pinn = solve_simultaneous(d6, PINNSolver(runtime={"progress": False}), check=None)
    assert pinn.success, pinn.message
    _check(d6, galerkin_d6, pinn, DEFAULT_RHO_RTOL, DEFAULT_V_RTOL)


#: mixed_quartic with the defaults (seed 0, 2026-12-24): d = 20 ρ −0.07% after the polish on sized
#: samples of ω, V̂ relative L² error 0.16% once refined at the design by the L-BFGS finish (1.58%
#: before it), 137 s; d = 50 ρ +0.04%, V̂ 0.94% refined (3.26% before), 443 s. The bounds are the
#: acceptance's: ρ within 0.3% and V̂ within 0.5% at d = 20, ρ within 1% and V̂ within 1.5% at d = 50.
D20_RHO_RTOL, D20_V_RTOL = 0.003, 0.005
D50_RHO_RTOL, D50_V_RTOL = 0.01, 0.015


@pytest.mark.slow
@pytest.mark.parametrize("d,rho_rtol,v_rtol", [(20, D20_RHO_RTOL, D20_V_RTOL), (50, D50_RHO_RTOL, D50_V_RTOL)])
def test_algorithm_1_designs_the_quartic_regulator_in_high_dimension(d, rho_rtol, v_rtol):
    """d = 20 and 50: the design within the acceptance's bound of the closed form (0.3% and 1%, which
    the polish on samples of ω sized by the design's precision meets), V̂ refined at the design
    and within what it was measured to reach (d = 20: the acceptance's 0.5%), the errors the
    result reports those of its final network, the run verified and the polish's states
    raised beyond its first 64. About 2.5 and 8 minutes (the benchmark's runs: 137 s and 443 s,
    2026-12-24)."""
    pb = load_problem("problems/mixed_quartic.py", {"d": str(d)})[0]
    res = solve_simultaneous(pb, PINNSolver(seed=0, runtime={"progress": False}))
    assert res.success, res.message
    assert abs(res.rho[0] / mq.optimum(d)[0] - 1) < rho_rtol
    X = pb.sample(np.random.default_rng(2024), 4096)
    assert _rel_l2(res.solution.value(X), pb.V_exact(X, res.rho)) < v_rtol
    assert res.solution.info["finish"]["kept"] and res.solution.info["finish"]["rho"] == list(res.rho)
    assert res.extra["value_rel_l2_error"] == res.solution.info["value_rel_l2_error"] < v_rtol
    assert res.polish["states"] > 64
