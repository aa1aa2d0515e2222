"""The self-check's Euler–Maruyama step (codesign.check_step), against the closed form of the
stochastic LQR: with the exact value function's own feedback the realised cost must equal V."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from codesign import check_step
from codesign.diagnostics import ExactValue
from codesign.loading import load_problem
from codesign.selfcheck import SelfCheck, check_solution

_spec = importlib.util.spec_from_file_location("stochastic_lqr", Path(__file__).parents[1] / "problems" / "stochastic_lqr.py")
slqr = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(slqr)

#: The closed form's optimum at d = 1000, R = 8 (J(ρ) = ρ + k(ρ) dR²/(d + 2), p = q = γ = 1).
RHO_1000 = slqr.optimum(1000, 8.0)[0]


def test_the_closed_form_optimum_matches_the_published_ones():
    """problems/stochastic_lqr.optimum against Zhou, Han & Lu's optima (d = 5, R = 2; d = 10, R = 4)."""
    for (d, R), (rho, J) in {(5, 2.0): (0.97324755131957, 2.76549088673297),
                             (10, 4.0): (3.08770998709517, 6.76289922497045)}.items():
        got = slqr.optimum(d, R)
        assert got[0] == pytest.approx(rho, rel=1e-12) and got[1] == pytest.approx(J, rel=1e-12)


@pytest.fixture(scope="module")
def lqr1000():
    return load_problem("stochastic_lqr", {"d": "1000", "R": "8"})[0]


def test_a_step_too_coarse_for_the_problem_is_refined(lqr1000, monkeypatch):
    """d = 1000, ball of radius 8: a path moves by √(tr σσᵀ dt) = 2 in a step of 2e-3 against a
    mean distance to the sphere of 0.008. The fixed step realises 1.6% less than V (beyond the
    budget a check leaves itself); the resolved step is finer and within 0.5% of V."""
    V = ExactValue(lqr1000, [RHO_1000])
    out = check_solution(lqr1000, [RHO_1000], V, SelfCheck())
    assert out.time_step["dt"] < SelfCheck().dt
    assert abs(out.relative_difference) <= 0.005, out.message
    steps = [t["dt"] for t in out.time_step["trials"]]
    assert steps[0] == 2 * SelfCheck().dt and steps == sorted(steps, reverse=True)
    monkeypatch.setattr(check_step, "STEP_REFINEMENTS", 0)
    fixed = check_solution(lqr1000, [RHO_1000], V, SelfCheck())
    assert fixed.time_step["dt"] == SelfCheck().dt and fixed.relative_difference < -0.01


def test_a_step_fine_enough_is_kept():
    """d = 5 (R = 2): the realised costs at 4e-3 and 2e-3 agree within their noise, so the check
    runs at its own step, and its exact feedback passes."""
    pb = load_problem("stochastic_lqr", {"d": "5", "R": "2"})[0]
    rho = [slqr.optimum(5, 2.0)[0]]
    out = check_solution(pb, rho, ExactValue(pb, rho), SelfCheck())
    assert out.time_step["dt"] == SelfCheck().dt and len(out.time_step["trials"]) == 2
    assert out.passed and np.isfinite(out.realised)
