"""A design with its error bar, and a check that sees a suboptimal feedback.

References: a quadratic J(ρ) = ½ c (ρ − ρ*)², whose gradient and curvature are exact; two
measurements on the same synthetic paths; the open-loop optimum from trajopt's direct
collocation (an independent solver) against Galerkin's closed loop on planar."""

import numpy as np
import pytest

import codesign
from codesign.design_gradient import DesignGradient, paired_difference
from codesign.optimality_check import optimality_check
from codesign.outer.design_interval import design_interval


def _quadratic(rho, star, c):
    return c * (np.asarray(rho, float) - star)


def test_interval_centres_on_the_newton_point_of_a_quadratic():
    star, c = np.array([2.0, 0.5]), np.array([4.0, 0.2])
    rho = np.array([2.3, 0.1])
    g = _quadratic(rho, star, c)
    se, bias = np.array([0.02, 0.001]), np.array([0.01, 0.0])
    iv = design_interval(rho, g, se, bias, c, [0, 0], [10, 10], source="quadratic")
    np.testing.assert_allclose(iv.centre, star, rtol=0, atol=1e-12)
    np.testing.assert_allclose(iv.half_width, (2 * se + bias) / c, rtol=1e-12)
    assert iv.contains(star) and not iv.contains(rho)


def test_interval_hull_takes_in_other_estimates_and_is_clipped_to_the_bounds():
    rho, c = np.array([1.0]), np.array([2.0])
    g = np.array([0.2])  # Newton point 0.9
    iv = design_interval(rho, g, [0.01], [0.0], c, [0.95], [5.0], source="hull", also=[np.array([1.3])])
    assert iv.lower[0] == pytest.approx(0.95)  # 0.9 − 0.01 clipped at the bound
    assert iv.upper[0] == pytest.approx(1.3 + 0.01)
    assert iv.contains(rho)


def test_interval_without_a_curvature_is_the_whole_range():
    iv = design_interval([1.0], [0.3], [0.0], [0.0], [-1.0], [0.0], [4.0], source="concave")
    assert (iv.lower[0], iv.upper[0]) == (0.0, 4.0)


def test_interval_of_a_non_finite_gradient_is_none():
    assert design_interval([1.0], [np.nan], [0.0], [0.0], [1.0], [0.0], [4.0], source="nan") is None


def _measurement(problem, rho, costs, w):
    return DesignGradient(np.asarray(rho, float), np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1), len(costs),
                          float(w @ costs), 0.0, 0.0, costs, w)


def test_paired_difference_cancels_the_common_noise():
    problem, _ = codesign.load_problem("planar")
    rng = np.random.default_rng(0)
    N = 4000
    common = rng.normal(0.0, 1.0, N)  # the paths' shared noise, much larger than the difference
    w = np.full(N, 1.0 / N)
    a = _measurement(problem, [2.0], 5.0 + common, w)
    b = _measurement(problem, [2.1], 5.0 + common + 0.01 + 1e-3 * rng.normal(size=N), w)
    diff, se = paired_difference(problem, a, b)
    expected = problem.w_c * 0.01 + problem.w_p * (2.1 - 2.0)  # planar: J_p = |ρ|
    assert diff == pytest.approx(expected, abs=4 * se)
    assert se < 1e-4  # against 1/√N ≈ 0.016 for the unpaired difference
    with pytest.raises(ValueError):
        paired_difference(problem, a, _measurement(problem, [2.1], common[:10], w[:10] * 400))


def test_optimality_check_against_the_open_loop_optimum():
    """Galerkin-8's closed loop on planar realises the open-loop optimum from 8 states to
    0.1%; the same costs made 5% larger are flagged as a suboptimal feedback."""
    res = codesign.solve("planar", codesign.GalerkinSolver(degree=8))
    opt = res.self_check.optimality
    assert res.success and opt["passed"] and abs(opt["suboptimality"]) < 1e-3
    problem, _ = codesign.load_problem("planar")
    X0 = codesign.selfcheck.initial_states(problem, codesign.SelfCheck())[0]
    worse = optimality_check(problem, res.rho, X0, 1.05 * np.asarray(opt["realised"]), 8, 0.02)
    assert worse["passed"] is False and worse["suboptimality"] == pytest.approx(0.05, abs=2e-3)
    assert optimality_check(problem, res.rho, X0, opt["realised"], 0, 0.02)["passed"] is None
