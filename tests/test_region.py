"""The box a regulator's HJB residual is sampled on (codesign/hjb/pinn/region.py)."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from codesign.hjb.pinn.region import REACH_CAP, REACH_QUANTILE, REACH_SAMPLES, REACH_SEED, reach_factors, training_box
from codesign.hjb.lqr.riccati import lqr_of_linearisation
from codesign.loading import load_problem


@pytest.mark.parametrize("spec, params, rho", [("load_positioning", {}, [1, 15, 10, 10, 1]),
                                               ("load_positioning", {"alpha": "10"}, [1, 15, 10, 10, 0.2769]),
                                               ("load_positioning", {}, None)])
def test_the_reach_is_the_linear_closed_loops_excursion(spec, params, rho):
    """Against the same closed loop integrated by solve_ivp (DOP853, rtol 1e-10) on a fine grid
    of t, the 95% quantile over x₀ of each trajectory's largest excursion: within 1% (the matrix
    exponential's 2000 steps sample each oscillation's peak)."""
    pb = load_problem(spec, params)[0]
    rho = np.asarray(pb.rho0 if rho is None else rho, float)
    P = lqr_of_linearisation(pb, rho)
    d = pb.linear_quadratic_data(rho)
    Acl = d.A - d.B @ np.linalg.solve(np.atleast_2d(pb.control_weight), d.B.T @ P)
    c, h = (np.asarray(a, float)[: pb.n] for a in pb.domain.center_and_half_widths())
    X0 = pb.sample(np.random.default_rng(REACH_SEED), REACH_SAMPLES)[:, : pb.n] - c
    T = 8.0 / -np.max(np.linalg.eigvals(Acl).real)
    t = np.linspace(0.0, T, 40001)
    sol = solve_ivp(lambda _, y: (Acl @ y.reshape(-1, pb.n).T).T.ravel(), (0.0, T), X0.ravel(), method="DOP853",
                    rtol=1e-10, atol=1e-12, t_eval=t)
    top = np.abs(sol.y.reshape(len(X0), pb.n, -1)).max(axis=2)  # (samples, n)
    expected = np.clip(np.quantile(top / h, REACH_QUANTILE, axis=0), 1.0, REACH_CAP)
    assert reach_factors(pb, rho, P) == pytest.approx(expected, rel=1e-2)


def test_the_box_is_omegas_where_the_loop_stays_inside_or_the_problem_exits():
    """Nevistić–Primbs, planar and mixed_quartic: fewer than 5% of the trajectories leave (the
    largest excursions 1.0, 1.07, 1.25)."""
    for spec, params in (("nevistic_primbs", {}), ("planar", {}), ("mixed_quartic", {"d": "8"})):
        pb = load_problem(spec, params)[0]
        assert training_box(pb, pb.rho0, lqr_of_linearisation(pb, pb.rho0)) is None, spec
    slqr = load_problem("stochastic_lqr", {"d": "3"})[0]  # an exit-time problem on a ball
    assert training_box(slqr, slqr.rho0, np.eye(3)) is None


def test_the_widened_box_keeps_the_uncertain_parameters_range(monkeypatch):
    """planar_uncertain's loop leaves in x1 (by up to 11%): with the maximum as the quantile the
    box widens x1 alone and keeps Φ."""
    import codesign.hjb.pinn.region as region

    monkeypatch.setattr(region, "REACH_QUANTILE", 1.0)
    pb = load_problem("planar_uncertain")[0]
    box = training_box(pb, pb.rho0, lqr_of_linearisation(pb, pb.rho0))
    aug = pb.aug_domain
    assert box is not None and box.lower[pb.n:] == aug.lower[pb.n:] and box.upper[pb.n:] == aug.upper[pb.n:]
    assert box.upper[0] > aug.upper[0] and box.upper[1] == aug.upper[1]


def test_a_pinn_run_samples_its_residual_where_the_plants_closed_loop_goes():
    """The trainer's interior points lie in the widened box and cover its part outside 𝕏."""
    from codesign.hjb import PINNSolver
    from codesign.hjb.pinn.trainer import Trainer

    pb = load_problem("load_positioning")[0]
    tr = Trainer(PINNSolver(network={"hidden": (8,)}, collocation={"n_interior": 4000}), pb, pb.rho0)
    X = tr._interior(4000)
    assert tr.region is not None and np.all(tr.region.contains(X))
    outside = ~pb.domain.contains(X)
    assert 0.3 < outside.mean() < 0.9  # the box is about 2–4 times ω's volume here
