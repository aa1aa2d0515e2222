"""The Galerkin solver against the published degree table, the Riccati solver and finite differences."""

import numpy as np
import pytest

from codesign import Problem, SolverNotApplicableError
from codesign.hjb import GalerkinSolver, RiccatiSolver
from codesign.loading import load_problem
from codesign.outer import solve_nested, solve_simultaneous
from tolerances import EXACT_IN_SPAN_RTOL, FD_GRADIENT_RTOL, GALERKIN_TABLE_TOL

# Published converged planar optima for even monomials up to each degree
# (an independent re-implementation reproducing Hoshino's MATLAB results to 4 digits).
HOSHINO_TABLE = {2: (1.940, 4.027), 4: (2.085, 4.507), 6: (2.117, 4.616), 8: (2.125, 4.639), 10: (2.127, 4.643)}


@pytest.fixture(scope="module")
def planar_results(planar):
    out = {}
    for D in HOSHINO_TABLE:
        solver = GalerkinSolver(degree=D)
        out[D, "nested"] = solve_nested(planar, solver)
        out[D, "simultaneous"] = solve_simultaneous(planar, solver)
    return out


@pytest.mark.parametrize("strategy", ["nested", "simultaneous"])
@pytest.mark.parametrize("degree", sorted(HOSHINO_TABLE))
def test_planar_optimum_matches_published_table(planar_results, degree, strategy):
    res = planar_results[degree, strategy]
    rho_ref, J_ref = HOSHINO_TABLE[degree]
    # The optimiser converges at every degree; the self-check confirms the
    # coarse degrees' V only where it is accurate: degree 2's feedback realises 47% more
    # than its V predicts, degree 4's 7.5% more, degree 6 and up within the 2% tolerance.
    if degree >= 6:
        assert res.success, res.message
    else:
        assert not res.success and res.status == "unverified", res.message
    assert abs(res.rho[0] - rho_ref) <= GALERKIN_TABLE_TOL
    assert abs(res.fun - J_ref) <= GALERKIN_TABLE_TOL


def test_strategies_agree(planar_results):
    for D in HOSHINO_TABLE:
        a, b = planar_results[D, "nested"], planar_results[D, "simultaneous"]
        assert abs(a.rho[0] - b.rho[0]) < 1e-6 and abs(a.fun - b.fun) < 1e-9


def test_J_converges_as_the_degree_rises(planar_results):
    J = [planar_results[D, "nested"].fun for D in sorted(HOSHINO_TABLE)]
    gaps = np.abs(np.diff(J))
    assert np.all(np.diff(J) > 0)  # a larger basis captures more of V (Hoshino's table rises)
    assert np.all(gaps[1:] < gaps[:-1])  # and the increments shrink
    assert gaps[-1] < 0.01


def test_residual_falls_as_the_degree_rises(planar):
    res = [GalerkinSolver(degree=D).solve(planar, [2.0]).residual for D in (2, 4, 6, 8)]
    assert all(b < 0.5 * a for a, b in zip(res, res[1:]))


def test_default_degree_is_accurate(planar, planar_results):
    default = solve_nested(planar, GalerkinSolver())
    assert abs(default.rho[0] - planar_results[10, "nested"].rho[0]) <= 0.005


def test_integral_at_rho_2_matches_reference(planar):
    # Published: at ρ = 2 the converged value is ∫V = 2.655 over the square.
    sol = GalerkinSolver(degree=10).solve(planar, [2.0])
    assert abs(4 * sol.integral_V - 2.655) < 0.002


@pytest.mark.parametrize("d", [2, 3, 4, 5])
def test_stochastic_lqr_degree_2_is_exact(d):
    pb = load_problem("stochastic_lqr", {"d": str(d), "R": "2"})[0]
    for rho in (0.6, 1.4):
        g = GalerkinSolver(degree=2).solve(pb, [rho])
        e = RiccatiSolver().solve(pb, [rho])
        X = np.vstack([pb.sample(np.random.default_rng(d), 200), pb.domain.sample_boundary(np.random.default_rng(1), 20)])
        Vg, Ve = g.value(X), e.value(X)
        assert np.linalg.norm(Vg - Ve) / np.linalg.norm(Ve) < EXACT_IN_SPAN_RTOL
        assert abs(g.integral_V / e.integral_V - 1) < EXACT_IN_SPAN_RTOL
        np.testing.assert_allclose(g.grad_integral_V, e.grad_integral_V, rtol=1e-8)
        np.testing.assert_allclose(g.policy(X), e.policy(X), rtol=1e-7, atol=1e-9)


def test_regulator_with_exact_quadratic_matches_riccati(msd):
    g = solve_nested(msd, GalerkinSolver(degree=2))
    e = solve_nested(msd, RiccatiSolver())
    np.testing.assert_allclose(g.rho, e.rho, atol=1e-6)
    assert abs(g.fun - e.fun) < 1e-10


@pytest.mark.parametrize("name,params,rho,degree", [
    ("planar", {}, [2.3], 6),
    ("stochastic_lqr", {"d": "3", "R": "1.5"}, [0.8], 4),
    ("mass_spring_damper", {}, [0.9, 1.2], 4),
])
def test_gradient_matches_finite_differences(name, params, rho, degree):
    pb = load_problem(name, params)[0]
    solver = GalerkinSolver(degree=degree)
    sol = solver.solve(pb, rho)
    h = 1e-5
    fd = []
    for i in range(pb.l):
        e = np.zeros(pb.l)
        e[i] = h
        fd.append((solver.solve(pb, np.add(rho, e)).J - solver.solve(pb, np.subtract(rho, e)).J) / (2 * h))
    np.testing.assert_allclose(sol.grad_J, fd, rtol=FD_GRADIENT_RTOL, atol=1e-8)


def test_solution_exposes_value_gradient_and_feedback(planar):
    sol = GalerkinSolver(degree=6).solve(planar, [2.0])
    X = planar.sample(np.random.default_rng(0), 5)
    h = 1e-6
    fd = np.stack([(sol.value(X + h * e) - sol.value(X - h * e)) / (2 * h) for e in np.eye(2)], axis=1)
    np.testing.assert_allclose(sol.value_gradient(X), fd, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(sol.policy(X)[:, 0], -0.5 * 2.0 * sol.value_gradient(X)[:, 1])
    assert abs(sol.value(np.zeros((1, 2)))[0]) < 1e-14
    assert sol.info["even_basis"] and sol.info["basis_size"] == 15


def test_basis_too_large_is_refused(monkeypatch):
    """Degree 8 at d = 20: 186166 basis functions, refused before they are enumerated (their dense
    system alone: 48 · 186166² bytes = 1.66 TB); with the memory for that, the exact path's
    1.39e9 monomials are refused before any build."""
    import codesign.hjb.galerkin.plan as gal

    pb = load_problem("stochastic_lqr", {"d": "20", "R": "4"})[0]
    with pytest.raises(SolverNotApplicableError, match=r"gives 1\.862e\+05 basis functions, whose dense system alone "
                                                       r"needs about 1\.66e\+03 GB"):
        GalerkinSolver(degree=8).solve(pb, [1.0])
    monkeypatch.setattr(gal, "available_memory", lambda: 1e13)
    with pytest.raises(SolverNotApplicableError, match=r"186166 basis functions; exact integration: 1\.39e\+09 monomials"):
        GalerkinSolver(degree=8).solve(pb, [1.0])


@pytest.mark.parametrize("d", [10, 20])
def test_exact_integration_matches_riccati_in_high_dimension(d):
    """Degree 2 at d = 10 and 20 (no tensor rule: 10^10 nodes and more) against the
    closed-form Riccati solution, to 1e-8, value and gradient."""
    pb = load_problem("stochastic_lqr", {"d": str(d), "R": "4"})[0]
    g = GalerkinSolver(degree=2).solve(pb, [3.0])
    r = RiccatiSolver().solve(pb, [3.0])
    assert g.success and g.info["integration"] == "exact"
    assert abs(g.integral_V / r.integral_V - 1) < 1e-8
    assert abs(g.grad_integral_V[0] / r.grad_integral_V[0] - 1) < 1e-8
    X = pb.sample(np.random.default_rng(1), 500)
    np.testing.assert_allclose(g.value(X), pb.V_exact(X, [3.0]), rtol=1e-8, atol=1e-10)


def test_non_stabilisable_start_is_reported(planar):
    # g(x) = [0, ρ x1²]ᵀ vanishes at 0: the linearisation cannot be stabilised.
    fields = {f: getattr(planar, f) for f in planar.__dataclass_fields__}
    fields["input_matrix"] = lambda x, rho, be: be.matrix([[0.0], [rho[0] * x[0] ** 2]])
    sol = GalerkinSolver(degree=4).solve(Problem(**fields), [2.0])
    assert not sol.success and sol.status == "not_stabilising"
    assert "stabilis" in sol.message


def test_bad_settings_are_refused(planar):
    with pytest.raises(SolverNotApplicableError, match="degree"):
        GalerkinSolver(degree=1).solve(planar, [2.0])
    with pytest.raises(SolverNotApplicableError, match="basis"):
        GalerkinSolver(basis="odd").solve(planar, [2.0])


def test_uncertain_parameter_augmentation_matches_averaged_solves():
    """Paper Remark 1: Galerkin on the augmented state (x, a) against solves at fixed a,
    averaged with an 8-node Gauss–Legendre rule in a (an independent computation)."""
    pu = load_problem("planar_uncertain")[0]
    aug = GalerkinSolver(degree=6, phi_degree=2).solve(pu, [2.0])
    t, w = np.polynomial.legendre.leggauss(8)
    fixed = [GalerkinSolver(degree=6).solve(load_problem("planar", {"a": str(1.0 + 0.5 * ti)})[0], [2.0]) for ti in t]
    avg = np.dot(w / 2, [s.integral_V for s in fixed])
    avg_grad = np.dot(w / 2, [s.grad_integral_V[0] for s in fixed])
    # the φ-degree-2 basis truncates the dependence on a: 1.5e-6 measured (2e-9 at degree 4)
    assert abs(aug.integral_V / avg - 1) < 1e-5
    assert abs(aug.grad_integral_V[0] / avg_grad - 1) < 1e-5


@pytest.mark.parametrize(("name", "params"), [
    ("stochastic_lqr", {"d": "1", "R": "1"}), ("stochastic_lqr", {"d": "2", "R": "1"}),
    ("stochastic_lqr", {"d": "3", "R": "1"}), ("planar", {}), ("mass_spring_damper", {})])
def test_size_estimate_counts_the_nodes_the_quadrature_builds(name, params):
    """The refusal check's node count is the real one (it once said 2 for the 1-d ball)."""
    pb = load_problem(name, params)[0]
    _, nodes = GalerkinSolver(degree=2, quadrature_order=5, integration="tensor")._sizes(pb)
    assert nodes == len(pb.domain.quadrature(5)[1])


def test_a_build_larger_than_memory_is_refused_before_it_starts(monkeypatch):
    """d = 6 at degree 4 (1.06e6 nodes × 22 basis functions) needs about 100 GB; on this
    24 GB machine it once ran out of memory instead of being refused."""
    import codesign.hjb.galerkin.plan as gal
    monkeypatch.setattr(gal, "available_memory", lambda: 24e9)
    pb = load_problem("stochastic_lqr", {"d": "6", "R": "2"})[0]
    with pytest.raises(SolverNotApplicableError, match=r"about 98\.\d GB of memory .* 24\.0 GB available"):
        GalerkinSolver(degree=4, integration="tensor")._sizes(pb)
    monkeypatch.setattr(gal, "available_memory", lambda: 2e9)
    pb4 = load_problem("stochastic_lqr", {"d": "4", "R": "2"})[0]
    GalerkinSolver(degree=2, integration="tensor")._sizes(pb4)  # 2592 nodes × 1: about 8 MB, accepted
    with pytest.raises(SolverNotApplicableError, match="GB of memory"):
        GalerkinSolver(degree=6, integration="tensor")._sizes(pb4)  # 41472 nodes × 46: about 5.7 GB
