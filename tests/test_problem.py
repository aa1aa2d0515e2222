"""The problem model: one definition, three backends; validation of malformed problems."""

import numpy as np
import pytest
import torch

from codesign import Box, Problem, ProblemDefinitionError, UncertainParameter
from codesign.loading import load_problem
from tolerances import BACKEND_AGREEMENT


def _planar_kwargs(**over):
    kw = dict(
        name="bad", n=2, m=1, domain=Box((-1, -1), (1, 1)),
        drift=lambda x, rho, be: be.vector([-x[0] ** 3 - x[1], x[0] + x[1]]),
        input_matrix=lambda x, rho, be: be.matrix([[0.0], [rho[0]]]),
        state_cost=lambda x, rho, be: x[0] ** 2 + x[1] ** 2,
        control_weight=[[1.0]], rho0=[1.0], rho_lower=[0.1], rho_upper=[10.0],
    )
    kw.update(over)
    return kw


@pytest.mark.parametrize("name,params", [
    ("planar", {}), ("stochastic_lqr", {"d": "3", "R": "1.5"}), ("mass_spring_damper", {}),
])
def test_torch_and_casadi_evaluations_agree(name, params):
    pb = load_problem(name, params)[0]
    rng = np.random.default_rng(0)
    X = pb.sample(rng, 17)
    rho = rng.uniform(pb.rho_lower, pb.rho_upper, size=(17, pb.l))
    tp = pb.torch(dtype=torch.float64)
    Xt, Rt = torch.tensor(X), torch.tensor(rho)
    pairs = [("drift", tp.drift), ("input_matrix", tp.input_matrix), ("state_cost", tp.state_cost)]
    if pb.is_stochastic:
        pairs += [("diffusion", tp.diffusion), ("terminal_cost", tp.terminal_cost)]
    for fname, tf in pairs:
        ref = pb.evaluate(fname, X, rho)
        got = tf(Xt, Rt).numpy()
        assert got.shape == ref.shape, fname
        np.testing.assert_allclose(got, ref, atol=BACKEND_AGREEMENT, rtol=BACKEND_AGREEMENT, err_msg=fname)
    # a shared design broadcasts like a per-point one
    np.testing.assert_allclose(tp.state_cost(Xt, Rt[0]).numpy(), pb.evaluate("state_cost", X, rho[0]),
                               atol=BACKEND_AGREEMENT)


def test_torch_backend_supports_autograd_through_rho(slqr5):
    tp = slqr5.torch(dtype=torch.float64)
    X = torch.tensor(slqr5.sample(np.random.default_rng(0), 4))
    rho = torch.tensor([1.3], dtype=torch.float64, requires_grad=True)
    tp.state_cost(X, rho).sum().backward()
    # L̂ = p‖x‖² − 2 k(ρ) d, so dL̂/dρ = −2 d k'(ρ) per point
    from conftest import k_closed_form
    h = 1e-6
    dk = (k_closed_form(1.3 + h) - k_closed_form(1.3 - h)) / (2 * h)
    assert abs(rho.grad.item() - 4 * (-2 * 5 * dk)) < 1e-6


def test_linear_quadratic_detection(planar, slqr5, msd):
    assert planar.linear_quadratic_defects == ("the drift f is nonlinear in x",)
    assert slqr5.is_linear_quadratic and msd.is_linear_quadratic
    d = planar.linear_quadratic_data([2.0])
    np.testing.assert_array_equal(d.A, [[0, -1], [1, 1]])
    np.testing.assert_array_equal(d.B, [[0], [2.0]])
    np.testing.assert_array_equal(d.dB[..., 0], [[0], [1.0]])
    other = Problem(**_planar_kwargs(state_cost=lambda x, rho, be: x[0] ** 2 + x[1] ** 4))
    assert "the state cost L̂ is not quadratic in x" in other.linear_quadratic_defects


def test_uncertain_parameters_augment_the_state():
    pb = Problem(**_planar_kwargs(
        drift=lambda x, rho, be: be.vector([-x[2] * x[0] ** 3 - x[1], x[0] + x[1]]),
        uncertain=(UncertainParameter("a", 0.5, 1.5),)))
    assert pb.n_aug == 3 and pb.aug_domain.lower == (-1.0, -1.0, 0.5)
    X = np.array([[0.5, 0.0, 1.5]])
    np.testing.assert_allclose(pb.evaluate("drift", X, [1.0]), [[-1.5 * 0.125, 0.5, 0.0]])
    tp = pb.torch(dtype=torch.float64)
    np.testing.assert_allclose(tp.drift(torch.tensor(X), torch.tensor([1.0])).numpy(), [[-1.5 * 0.125, 0.5, 0.0]])
    assert tp.input_matrix(torch.tensor(X), torch.tensor([2.0])).shape == (1, 3, 1)


@pytest.mark.parametrize("over,fragment", [
    (dict(control_weight=[[-1.0]]), "positive definite"),
    (dict(control_weight=[[1.0, 0.0]]), "shape (m, m)"),
    (dict(rho0=[20.0]), "outside its bounds"),
    (dict(rho_lower=[5.0], rho_upper=[1.0], rho0=[2.0]), "rho_lower < rho_upper"),
    (dict(n=3), "dimension"),
    (dict(drift=lambda x, rho, be: be.vector([x[0], x[1], x[0]])), "drift must return"),
    (dict(drift=lambda x, rho, be: x[5]), "drift(x, rho, be) raised"),
    (dict(input_matrix=lambda x, rho, be: be.matrix([[0.0, 1.0], [rho[0], 0.0]])), "input_matrix must return"),
    (dict(state_cost=lambda x, rho, be: x), "state_cost must return a scalar"),
    (dict(drift=lambda x, rho, be: be.vector([be.log(x[0]), x[1]])), "not finite"),
    (dict(diffusion=lambda x, rho, be: be.eye(2)), "needs a deterministic problem"),
    (dict(domain=Box((1, 1), (2, 2))), "origin inside the domain"),
    (dict(drift=lambda x, rho, be: be.vector([x[0] + 1.0, x[1]])), "equilibrium"),
    (dict(drift="not a function"), "must be a function"),
    (dict(discount=-1.0), "discount"),
    (dict(n=0), "positive integer"),
])
def test_malformed_problems_get_clear_errors(over, fragment):
    with pytest.raises(ProblemDefinitionError) as e:
        Problem(**_planar_kwargs(**over))
    assert fragment in str(e.value)
    assert "'bad'" in str(e.value)


def _banded_input_problem(n=80, m=60):
    """g(x; ρ) with two structural nonzeros per column, depending on x and ρ: the sparse form applies."""
    def input_matrix(x, rho, be):
        rows = [[0.0] * m for _ in range(n)]
        for j in range(m):
            rows[j][j] = rho[0] * (1 + x[j] ** 2)
            rows[j + 1][j] = be.sin(x[j + 1])
        return be.matrix(rows)

    return Problem(name="banded", n=n, m=m, domain=Box([-1.0] * n, [1.0] * n),
                   drift=lambda x, rho, be: -x, input_matrix=input_matrix,
                   state_cost=lambda x, rho, be: be.sum(x * x),
                   control_weight=np.eye(m).tolist(), rho0=[1.0], rho_lower=[0.5], rho_upper=[2.0])


@pytest.mark.parametrize("per_point", [False, True])
def test_a_sparse_input_matrix_equals_the_dense_one(per_point):
    """Where g is large and sparse, the torch form holds its structural nonzeros (CasADi's
    sparsity); g, gᵀv, g u and the feedback agree with the dense form to round-off."""
    from codesign.problem.sparse_input import SparseInput, apply, apply_transpose

    pb = _banded_input_problem()
    rng = np.random.default_rng(1)
    X = torch.tensor(pb.sample(rng, 9))
    rho = torch.tensor(rng.uniform(0.5, 2.0, size=(9, 1)) if per_point else [1.3])
    tp = pb.torch(dtype=torch.float64)
    f, g, L = tp.drift_input_cost(X, rho)
    fs, gs, Ls = tp.drift_input_cost(X, rho, sparse_input=True)
    assert isinstance(gs, SparseInput) and gs.values.shape == (9, 2 * pb.m)
    assert torch.equal(f, fs) and torch.equal(L, Ls)
    np.testing.assert_allclose(gs.dense().numpy(), g.numpy(), rtol=BACKEND_AGREEMENT, atol=BACKEND_AGREEMENT)
    v, u = torch.randn(9, pb.n, dtype=torch.float64), torch.randn(9, pb.m, dtype=torch.float64)
    np.testing.assert_allclose(apply_transpose(gs, v).numpy(), apply_transpose(g, v).numpy(), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(apply(gs, u).numpy(), apply(g, u).numpy(), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(tp.feedback(gs, v).numpy(), tp.feedback(g, v).numpy(), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("per_point", [False, True])
def test_the_numpy_input_products_by_its_nonzeros(per_point):
    """Problem.input_transpose_times (gᵀv), the feedback built on it and Problem.input_times (g u),
    all from g's nonzeros, agree with the dense g to round-off, for a design shared by the rows
    and one per row."""
    pb = _banded_input_problem()
    rng = np.random.default_rng(2)
    X = pb.sample(rng, 7)
    rho = rng.uniform(0.5, 2.0, size=(7, 1)) if per_point else np.array([1.3])
    v, U = rng.standard_normal((7, pb.n)), rng.standard_normal((7, pb.m))
    assert pb.symbolic.input_pattern is not None
    g = pb.g(X, rho)
    dense = np.einsum("nim,ni->nm", g, v)
    np.testing.assert_allclose(pb.input_transpose_times(X, rho, v), dense, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(pb.feedback(X, rho, v), -0.5 * dense, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(pb.input_times(X, rho, U), np.einsum("nim,nm->ni", g, U), rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("count", [1, 5, 16, 17, 100])
def test_batched_evaluation_is_a_plain_casadi_call(count):
    """The buffered, mapped evaluation of the problem's CasADi functions (codesign.problem.batched)
    returns the very numbers of a plain call, for scalar, vector, sparse matrix and design-gradient
    outputs, with φ in the state, at batch sizes on and between its padded sizes."""
    import casadi as ca

    pb = Problem(**_planar_kwargs(
        drift=lambda x, rho, be: be.vector([-x[2] * x[0] ** 3 - x[1], x[0] + rho[0] * x[1]]),
        uncertain=(UncertainParameter("a", 0.5, 1.5),)))
    s = pb.symbolic
    rng = np.random.default_rng(count)
    X, rho = pb.sample(rng, count), np.array([1.7])
    plain = [X[:, : pb.n].T, X[:, pb.n:].T, rho.reshape(-1, 1)]
    for name in ("drift", "input_matrix", "state_cost"):
        F = s.functions[name]
        want = np.array(ca.DM(F(*plain)).full()).reshape(F.size1_out(0), count, F.size2_out(0)).transpose(1, 0, 2)
        got = s.evaluate(name, X, rho).reshape(count, F.size1_out(0), F.size2_out(0))
        np.testing.assert_array_equal(got, want)
    dV, U = rng.standard_normal((count, pb.n)), rng.standard_normal((count, pb.m))
    want = np.array(ca.DM(s.hamiltonian_drho_function(*plain, dV.T, U.T)).full()).T
    np.testing.assert_array_equal(pb.hamiltonian_drho(X, rho, dV, U), want)
    assert s.evaluate("drift", X[:0], rho).shape == (0, pb.n_aug)
    lqr = load_problem("stochastic_lqr", {"d": "4", "R": "2"})[0]  # structurally sparse g and σ
    X = lqr.sample(rng, count)
    for name in ("input_matrix", "diffusion"):
        F = lqr.symbolic.functions[name]
        assert not F.sparsity_out(0).is_dense()
        want = np.array(ca.DM(F(X.T, rho.reshape(-1, 1))).full()).reshape(4, count, -1).transpose(1, 0, 2)
        np.testing.assert_array_equal(lqr.symbolic.evaluate(name, X, rho), want)


def test_a_small_or_dense_input_matrix_stays_dense(planar, slqr5):
    for pb in (planar, slqr5):
        X = torch.tensor(pb.sample(np.random.default_rng(0), 3))
        g = pb.torch(dtype=torch.float64).drift_input_cost(X, torch.tensor(pb.rho0, dtype=torch.float64),
                                                           sparse_input=True)[1]
        assert isinstance(g, torch.Tensor)


def test_a_large_function_is_evaluated_in_native_code_with_the_same_numbers(tmp_path, monkeypatch):
    """A problem's CasADi function of more than COMPILE_FROM instructions (mixed_quartic at d = 30:
    dense mixing in every state) is compiled to a shared library (cached under CODESIGN_CACHE)
    and evaluated there: the batched drift, state cost and ∂_ρH equal the interpreted ones to
    rounding, a torch batch's data (per-point designs) equals the vmap of the torch code, a
    function with a structurally sparse output is left interpreted, a second problem built the same way loads the cached library, and a missing
    compiler leaves the interpreted function with the reason recorded."""
    import casadi as ca

    from codesign.problem import native

    monkeypatch.setenv("CODESIGN_CACHE", str(tmp_path))
    pb = load_problem("mixed_quartic", {"d": "30"})[0]
    s = pb.symbolic
    assert s.functions["drift"].n_instructions() >= native.COMPILE_FROM
    rng = np.random.default_rng(0)
    X, rho = pb.sample(rng, 40), np.array([1.3])
    for name in ("drift", "state_cost"):
        F = s.functions[name]
        want = np.array(ca.DM(F(X.T, rho.reshape(-1, 1))).full()).reshape(F.size1_out(0), 40).T
        got = s.evaluate(name, X, rho).reshape(40, -1)
        np.testing.assert_allclose(got, want, rtol=1e-14, atol=1e-14)
        assert native.native(F).is_a("External"), native.build_errors
    dV, U = rng.standard_normal((40, pb.n)), rng.standard_normal((40, pb.m))
    want = np.array(ca.DM(s.hamiltonian_drho_function(X.T, rho.reshape(-1, 1), dV.T, U.T)).full()).T
    np.testing.assert_allclose(pb.hamiltonian_drho(X, rho, dV, U), want, rtol=1e-14, atol=1e-14)
    tp = pb.torch(dtype=torch.float64)
    Xt, rt = torch.as_tensor(X), torch.as_tensor(1.3 + 0.1 * rng.random((40, 1)))
    for got, want in zip(tp.batch_data(Xt, rt), tp.drift_input_cost(Xt, rt)):  # native, and vmap of the torch code
        torch.testing.assert_close(got, want.detach(), rtol=1e-12, atol=1e-12)
    built = sorted(p.name for p in (tmp_path / "casadi").glob("*.so"))
    assert len(built) >= 2 and not list((tmp_path / "casadi").glob("*.c"))
    again = load_problem("mixed_quartic", {"d": "30"})[0]
    np.testing.assert_array_equal(again.symbolic.evaluate("drift", X, rho), s.evaluate("drift", X, rho))
    assert sorted(p.name for p in (tmp_path / "casadi").glob("*.so")) == built
    x = ca.SX.sym("x", 600)  # large, but its output is structurally sparse: densified, mostly zeros
    sparse = ca.Function("sparse_out", [x], [ca.diag(ca.sin(x) * ca.cos(x) + x ** 3)])
    assert sparse.n_instructions() >= native.COMPILE_FROM and native.native(sparse) is sparse
    monkeypatch.setenv("CC", "no-such-compiler")
    monkeypatch.setenv("CODESIGN_CACHE", str(tmp_path / "empty"))
    other = load_problem("mixed_quartic", {"d": "31"})[0].symbolic.functions["drift"]
    assert native.native(other) is other and "no-such-compiler" in native.build_errors["drift"]
