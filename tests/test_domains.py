import numpy as np
import pytest

from codesign import Ball, Box, ProblemDefinitionError
from tolerances import MONTE_CARLO_MOMENT


def test_box_moments_match_monte_carlo():
    box = Box((-1.0, 0.0, 2.0), (1.0, 3.0, 2.5))
    X = box.sample(np.random.default_rng(0), 200_000)
    assert np.all(box.contains(X))
    np.testing.assert_allclose(X.mean(0), box.mean(), atol=MONTE_CARLO_MOMENT)
    np.testing.assert_allclose(X.T @ X / len(X), box.second_moment(), atol=3 * MONTE_CARLO_MOMENT)


@pytest.mark.parametrize("d", [2, 5, 10])
def test_ball_moments_match_closed_form(d):
    ball = Ball(dim=d, radius=2.0)
    X = ball.sample(np.random.default_rng(1), 200_000)
    assert np.all(np.linalg.norm(X, axis=1) <= 2.0 + 1e-12)
    # E‖x‖² = d R²/(d+2) for the uniform law on the ball.
    assert abs(np.mean(np.sum(X**2, 1)) - d * 4.0 / (d + 2)) < 3 * MONTE_CARLO_MOMENT
    np.testing.assert_allclose(np.trace(ball.second_moment()), d * 4.0 / (d + 2))


@pytest.mark.parametrize("d", [1, 3, 100])
def test_radial_ball_samples_have_a_uniform_radius_and_direction(d):
    """Ball.sample_radial: ‖x − c‖/R ~ U(0, 1) in every dimension (mean ½, variance 1/12), and a
    direction whose mean is zero."""
    ball = Ball(dim=d, radius=3.0, center=tuple(np.arange(d, dtype=float)))
    X = ball.sample_radial(np.random.default_rng(3), 50_000)
    r = np.linalg.norm(X - np.array(ball.center), axis=1) / 3.0
    assert np.all(r <= 1 + 1e-12)
    assert abs(r.mean() - 0.5) < 4 * np.sqrt(1 / 12 / len(r))
    assert abs(r.var() - 1 / 12) < 0.003
    u = (X - np.array(ball.center)) / (3.0 * r[:, None])
    assert np.abs(u.mean(0)).max() < 5 / np.sqrt(len(r))


def test_boundary_samples_lie_on_the_boundary():
    rng = np.random.default_rng(2)
    box = Box((-1.0, -2.0), (1.0, 2.0))
    Xb = box.sample_boundary(rng, 1000)
    on_face = np.isclose(np.abs(Xb[:, 0]), 1.0) | np.isclose(np.abs(Xb[:, 1]), 2.0)
    assert on_face.all()
    # area weighting: the faces x1 = ±1 have length 4, the faces x2 = ±2 length 2
    frac = np.mean(np.isclose(np.abs(Xb[:, 0]), 1.0))
    assert abs(frac - 4 / 6) < 0.05
    ball = Ball(dim=3, radius=1.5)
    np.testing.assert_allclose(np.linalg.norm(ball.sample_boundary(rng, 100), axis=1), 1.5)


def test_gauss_legendre_is_exact_for_polynomials():
    box = Box((-1.0, 0.0), (1.0, 2.0))
    nodes, w = box.quadrature(4)  # exact to degree 7 per coordinate
    assert abs(w.sum() - 1) < 1e-14
    # E[x1^6 x2^7] under the uniform law = (1/7) * (2^8 / 8) / 2
    val = np.sum(w * nodes[:, 0] ** 6 * nodes[:, 1] ** 7)
    assert abs(val - (1 / 7) * (2**8 / 8) / 2) < 1e-12


@pytest.mark.parametrize("kwargs", [
    dict(lower=(0.0,), upper=(0.0,)),
    dict(lower=(0.0, 1.0), upper=(1.0,)),
    dict(lower=(0.0, float("nan")), upper=(1.0, 2.0)),
])
def test_bad_boxes_are_refused(kwargs):
    with pytest.raises(ProblemDefinitionError):
        Box(**kwargs)


def test_bad_balls_are_refused():
    with pytest.raises(ProblemDefinitionError):
        Ball(dim=0, radius=1.0)
    with pytest.raises(ProblemDefinitionError):
        Ball(dim=2, radius=-1.0)
