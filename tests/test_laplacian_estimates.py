"""The PINN's diffusion term: its estimates in training (codesign.hjb.pinn.residual: sampled
columns of σ, SDGD's sampled dimensions, and Hutchinson probes) against the exact forward pass,
and the trained value function's exact term without its Hessian against the Hessian's."""

import numpy as np
import pytest
import torch

from codesign.hjb import PINNSolver
from codesign.hjb.pinn.residual import _probes, _sampled
from codesign.hjb.pinn.trainer import Trainer
from codesign.loading import load_problem


def _trained_like(problem, laplacian, probes, seed=0):
    """A trainer whose network is random (its last layer is not zero), so that the Hessian is
    neither constant nor diagonal."""
    tr = Trainer(PINNSolver(seed=seed, loss={"laplacian": laplacian, "probes": probes},
                            runtime={"dtype": "float64"}), problem, np.asarray(problem.rho0, float))
    torch.manual_seed(seed)
    with torch.no_grad():
        for p in tr.net.parameters():
            p.normal_(0.0, 0.7)
    return tr


def _exact(tr, X, rho, sigma):
    if sigma is None:
        return tr.net.derivatives(rho, X, tr.eye, float(tr.iso))[2]
    return tr.net.derivatives(rho, X, sigma.transpose(1, 2), X.new_ones(sigma.shape[2]))[2]


def _mean_and_error(tr, draw, X, rho, sigma, count):
    laps = torch.stack([tr.net.derivatives(rho, X, *draw(tr, X, sigma))[2] for _ in range(count)])
    return laps.mean(0), laps.std(0) / count ** 0.5


@pytest.mark.parametrize("draw", [_sampled, _probes], ids=["sampled", "hutchinson"])
def test_isotropic_estimates_are_unbiased(draw):
    """Stochastic LQR at d = 12 (σ = √2 I): the mean of 3000 estimates of tr(σσᵀ∂²V̂) from 3 axes
    (or 3 probes) is within 4.5 standard errors of the exact pass at each of 8 points."""
    pb = load_problem("stochastic_lqr", {"d": "12", "R": "2"})[0]
    tr = _trained_like(pb, "sampled", 3)
    X = tr._t(pb.sample(np.random.default_rng(1), 8))
    rho = tr.rho.detach()
    exact = _exact(tr, X, rho, None)
    mean, err = _mean_and_error(tr, draw, X, rho, None, 3000)
    assert torch.all(err > 0)  # a random network's Hessian: the estimate varies
    assert torch.all((mean - exact).abs() <= 4.5 * err), ((mean - exact) / err).tolist()


def test_sampled_columns_of_a_state_dependent_sigma():
    """noisy_oscillator (σ depends on the state, 2 columns): one sampled column weighted 2 is
    unbiased; with as many samples as columns the estimate is the exact term."""
    pb = load_problem("noisy_oscillator", {})[0]
    tr = _trained_like(pb, "sampled", 1)
    X = tr._t(pb.sample(np.random.default_rng(2), 16))
    rho = tr.rho.detach()
    sigma = tr.tp.diffusion(X, rho.expand(16, -1))
    exact = _exact(tr, X, rho, sigma)
    mean, err = _mean_and_error(tr, _sampled, X, rho, sigma, 2000)
    assert torch.all((mean - exact).abs() <= 4.5 * err + 1e-12 * exact.abs())
    full = _trained_like(pb, "sampled", 5)  # probes ≥ the columns: all of them, weight 1
    full.net.load_state_dict(tr.net.state_dict())
    dirs, w = _sampled(full, X, sigma)
    assert dirs.shape == (16, 2, 2) and w == 1.0
    torch.testing.assert_close(full.net.derivatives(rho, X, dirs, w)[2], exact, rtol=1e-12, atol=1e-12)


def test_sampled_axes_run_through_the_fused_kernel_and_record_their_variance():
    """Above the exact pass's limit the sampled axes are shared by the batch (the fused kernel
    runs them where it is built), and a short run records the estimate's variance."""
    from codesign.hjb.pinn import fused
    pb = load_problem("stochastic_lqr", {"d": "101", "R": "8"})[0]
    solver = PINNSolver(seed=0, inner={"epochs": 60}, collocation={"n_interior": 32})
    tr = Trainer(solver, pb, np.array([1.0]))
    assert tr.laplacian == "sampled" and tr.fused == (fused.library() is not None)
    X = tr._t(pb.sample(np.random.default_rng(3), 4))
    dirs, w = _sampled(tr, X, None)
    assert dirs.shape == (8, 101) and torch.all(dirs.sum(1) == 1) and w == pytest.approx(2.0 * 101 / 8)
    sol = solver.solve(pb, [1.0])
    noise = sol.info["laplacian_estimate"]
    assert sol.info["laplacian"] == "sampled" and noise["probes"] == 8
    assert np.isfinite(noise["variance"]) and noise["variance"] >= 0


@pytest.mark.parametrize(("name", "params"), [("stochastic_lqr", {"d": "7", "R": "2"}), ("noisy_oscillator", {}),
                                              ("noisy_quartic", {})])
def test_the_value_functions_diffusion_term_without_its_hessian(name, params):
    """PINNValue.diffusion_term (the forward pass along σ's columns, shared where σ is constant)
    equals tr(σσᵀ∂²V̂) from the (N, n, n) Hessian to 1e-12 (relative), on a random network."""
    from codesign.hjb.base import ValueFunction
    from codesign.hjb.pinn.value import PINNValue

    pb = load_problem(name, params)[0]
    tr = _trained_like(pb, "exact", 8)
    V = PINNValue(tr.net, np.asarray(pb.rho0, float), {}, pb)
    X = pb.sample(np.random.default_rng(4), 40)
    sigma = pb.sigma(X, np.asarray(pb.rho0, float))
    by_hessian = ValueFunction.diffusion_term(V, X, sigma)
    np.testing.assert_allclose(V.diffusion_term(X, sigma), by_hessian, rtol=0, atol=1e-12 * np.abs(by_hessian).max())
