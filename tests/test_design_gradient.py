"""The design gradient a stochastic closed loop realises: its control variates, and its value
against a closed form (``problems/noisy_quartic.py``, whose V* and dJ/dρ are known)."""

import math

import numpy as np

from codesign.control_variates import MonomialFeatures, controlled_mean, feature_degree
from codesign.design_gradient import measure_design_gradient, paths_for
from codesign.hjb import GalerkinSolver
from codesign.loading import load_problem


def test_controlled_mean_removes_what_the_features_explain_and_stays_unbiased():
    """G = 2 + F·a + ε with F of mean zero: the controlled mean's error is ε's (0.1/√N), the
    plain one's that of F·a (≈ 3/√N); over 200 repetitions the controlled estimates centre on 2
    within 4 of their standard errors of the mean."""
    rng = np.random.default_rng(0)
    N, a = 400, np.array([3.0, -1.0, 0.5])
    means, ses = [], []
    for _ in range(200):
        F = rng.standard_normal((N, 3))
        G = 2 + F @ a + 0.1 * rng.standard_normal(N)
        m, se, plain = controlled_mean(G[:, None], np.full(N, 1 / N), F)
        means.append(m[0])
        ses.append(se[0])
        assert plain[0] > 10 * se[0]
    means, ses = np.array(means), np.array(ses)
    assert abs(np.mean(ses) - 0.1 / math.sqrt(N)) <= 0.1 * 0.1 / math.sqrt(N)
    assert abs(np.mean(means) - 2) <= 4 * np.std(means) / math.sqrt(len(means))
    assert abs(np.std(means) / np.mean(ses) - 1) <= 0.2  # the standard error is the spread it claims


def test_monomial_features_gradients_and_means():
    """∇φ against central differences, and E_ωφ against a fresh Monte Carlo mean of ω (ball, d = 2)."""
    pb = load_problem("noisy_quartic")[0]
    f = MonomialFeatures.for_problem(pb, 1024)
    assert f is not None and f.exponents.max() == feature_degree(2, 1024) == 4 and f.count == 14
    X = pb.sample(np.random.default_rng(1), 50)
    G = f.gradients(X)
    h = 1e-6
    for i in range(2):
        e = np.zeros(2)
        e[i] = h
        fd = (f.values(X + e) - f.values(X - e)) / (2 * h)
        assert np.max(np.abs(G[:, :, i] - fd)) <= 1e-6 * max(1.0, np.max(np.abs(fd)))
    S = pb.sample(np.random.default_rng(2), 200_000)
    F = f.values(S)
    assert np.all(np.abs(F.mean(0) - f.mean) <= 5 * F.std(0) / math.sqrt(len(S)) + 1e-12)


def test_paths_for_sizes_from_the_spread():
    assert paths_for([0.2], [0.01], 512, 8192) == 512  # 400 needed, the least given
    assert paths_for([0.5], [0.01], 512, 8192) == 2500
    assert paths_for([0.5], [0.0], 512, 8192) == 8192


def test_the_measured_design_gradient_against_the_closed_form():
    """noisy_quartic (d = 2) under its exact feedback (Galerkin degree 4 holds V* exactly): the
    measured dJ/dρ = w_p − C/ρ² at ρ = 1.2, within 3 standard errors plus 2% of its size (the
    Euler–Maruyama bias at dt = 2e-3, measured 0.0003 at ρ*), and the control variates cut the
    standard error at least fivefold."""
    import problems.noisy_quartic as nq

    pb = load_problem("noisy_quartic")[0]
    C = nq.constants(2)[2]
    rho = 1.2
    sol = GalerkinSolver(degree=4).solve(pb, [rho])
    assert sol.success, sol.message
    m = measure_design_gradient(pb, [rho], sol.value_function, paths=512, seed=0, dt=2e-3,
                                horizon=-math.log(0.01) / pb.discount, max_seconds=300)
    exact = C / 2 - C / rho ** 2
    assert abs(m.gradient[0] - exact) <= 3 * m.standard_error[0] + 0.02 * abs(exact), (m.gradient, exact)
    assert m.standard_error_plain[0] >= 5 * m.standard_error[0]
    assert abs(exact) > 20 * m.standard_error[0]  # the test can tell a wrong gradient
