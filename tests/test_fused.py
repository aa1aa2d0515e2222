"""The fused forward-Laplacian kernel (codesign.hjb.fused) against the tensor implementation.

Reference: ValueNetwork.derivatives with the fused kernel off, itself checked against
autograd's Hessian in test_pinn.py::test_network_derivatives_are_exact. In float64 the two
agree to rounding (1e-12 relative); the θ-gradient of an arbitrary function of (V̂, ∂V̂, Lap)
to the same. The kernel is built with the system's C++ compiler; without one these tests
are skipped (and training uses the tensor implementation).
"""

import numpy as np
import pytest
import torch

from codesign.hjb.pinn import fused
from codesign.hjb.pinn.network import ValueNetwork
from codesign.hjb.pinn import PINNSolver
from codesign.hjb.pinn.trainer import Trainer as _Trainer
from codesign.loading import load_problem

pytestmark = pytest.mark.skipif(fused.library() is None, reason=f"fused kernel not built: {fused.build_error}")


def _net(hidden, output, n=5, l=2, dtype=torch.float64):
    torch.manual_seed(1)
    return ValueNetwork(n, l, hidden, x_center=[0.1] * n, x_scale=[2.0] * n, rho_center=[1.0] * l,
                        rho_scale=[0.5] * l, value_scale=1.3, output=output, n_quad=n).to(dtype)


def _both(net, rho, x, dirs, w):
    net.fused = True
    out_f = net.derivatives(rho, x, dirs, w)
    net.fused = False
    out_t = net.derivatives(rho, x, dirs, w)
    return out_f, out_t


@pytest.mark.parametrize("hidden", [(16, 12), (20, 24, 16), (8, 8, 8, 8)])
@pytest.mark.parametrize("output", ["linear", "softplus", "ball_bubble"])
@pytest.mark.parametrize("weights", ["scalar", "vector", "none"])
def test_fused_pass_equals_the_tensor_pass(hidden, output, weights):
    """Values, derivatives, Laplacian and θ-gradient, for 2-4 hidden layers of unequal
    widths, the three heads, a scalar weight on the axes, per-direction weights on random
    shared directions, and no second derivatives; N = 333 is not a multiple of the block."""
    net = _net(hidden, output)
    N, n = 333, 5
    gen = torch.Generator().manual_seed(2)
    x = torch.randn(N, n, generator=gen, dtype=torch.float64)
    rho = torch.randn(N, 2, generator=gen, dtype=torch.float64)
    if weights == "scalar":
        dirs, w = torch.eye(n, dtype=torch.float64), 0.7
    elif weights == "vector":
        dirs, w = torch.randn(4, n, generator=gen, dtype=torch.float64), torch.rand(4, generator=gen, dtype=torch.float64)
    else:
        dirs, w = torch.eye(n, dtype=torch.float64), None
    out_f, out_t = _both(net, rho, x, dirs, w)
    for f, t in zip(out_f, out_t):
        torch.testing.assert_close(f, t, rtol=1e-12, atol=1e-12 * float(t.detach().abs().max() + 1))
    cV, cD, cL = (torch.randn(t.shape, generator=gen, dtype=torch.float64) for t in out_t)
    params = list(net.parameters())

    def grads(out):
        V, D, L = out
        return torch.autograd.grad((cV * V).sum() + (cD * D).sum() + (cL * L * L).sum(), params)

    for gf, gt in zip(grads(out_f), grads(out_t)):
        torch.testing.assert_close(gf, gt, rtol=1e-11, atol=1e-11 * float(gt.abs().max()))


@pytest.mark.parametrize("hidden,k", [((64, 64, 64), 10), ((32, 48, 40), 30)])
def test_fused_pass_without_the_factored_first_layer(hidden, k):
    """Where M = A ⊗ W_2 would not fit a core's cache (here in float64) the kernel forms
    s_1 ⊙ A_j per block instead; same numbers."""
    net = _net(hidden, "ball_bubble", n=k)
    gen = torch.Generator().manual_seed(3)
    x = torch.rand(257, k, generator=gen, dtype=torch.float64) - 0.5
    rho = torch.rand(257, 2, generator=gen, dtype=torch.float64)
    dirs = torch.eye(k, dtype=torch.float64)
    out_f, out_t = _both(net, rho, x, dirs, 0.3)
    for f, t in zip(out_f, out_t):
        torch.testing.assert_close(f, t, rtol=1e-12, atol=1e-12 * float(t.detach().abs().max() + 1))
    params = list(net.parameters())
    gf = torch.autograd.grad(out_f[0].sum() + out_f[1].square().sum() + out_f[2].sum(), params)
    gt = torch.autograd.grad(out_t[0].sum() + out_t[1].square().sum() + out_t[2].sum(), params)
    for a, b in zip(gf, gt):
        torch.testing.assert_close(a, b, rtol=1e-11, atol=1e-11 * float(b.abs().max()))


def test_fused_pass_in_float32_and_with_one_thread():
    net = _net((64, 64, 64), "ball_bubble", n=10, dtype=torch.float32)
    x, rho = torch.rand(1000, 10) * 2 - 1, torch.rand(1000, 2)
    eye = torch.eye(10)
    before = fused.set_threads(1)
    try:
        out_1, out_t = _both(net, rho, x, eye, 0.5)
    finally:
        fused.set_threads(before)
    out_2, _ = _both(net, rho, x, eye, 0.5)
    for a, b, t in zip(out_1, out_2, out_t):
        scale = float(t.abs().max())
        torch.testing.assert_close(a, t, rtol=1e-4, atol=1e-5 * scale)
        torch.testing.assert_close(b, t, rtol=1e-4, atol=1e-5 * scale)


@pytest.mark.parametrize("n, N", [(2, 1000), (10, 1000), (10, 37), (30, 500)])
def test_fused_pass_gives_the_same_bits_with_any_thread_count(n, N):
    """Values, derivatives, Laplacian and every θ-gradient are bit for bit the same on 1, 2,
    3 and 5 threads: the blocks do not depend on the thread count, each block has its own
    accumulators and they are summed in block order. Also with a pool shared by another
    thread's calls (the second caller runs its blocks alone)."""
    net = _net((64, 48, 32), "softplus", n=n, dtype=torch.float32)
    gen = torch.Generator().manual_seed(3)
    x, rho = torch.rand(N, n, generator=gen) * 2 - 1, torch.rand(N, 2, generator=gen)
    seeds = [torch.randn(N, generator=gen), torch.randn(N, n, generator=gen), torch.randn(N, generator=gen)]
    params = list(net.parameters())
    net.fused = True

    def once():
        V, D, L = net.derivatives(rho, x, torch.eye(n), 0.5)
        loss = (V * seeds[0]).sum() + (D * seeds[1]).sum() + (L * seeds[2]).sum()
        return [t.detach().clone() for t in (V, D, L)] + list(torch.autograd.grad(loss, params))

    outs = []
    for count in (1, 2, 3, 5):
        before = fused.set_threads(count)
        try:
            outs.append(once())
        finally:
            fused.set_threads(before)
    for other in outs[1:]:
        for a, b in zip(outs[0], other):
            assert torch.equal(a, b)
    import threading

    side = []
    t = threading.Thread(target=lambda: side.append(once()))
    t.start()
    here = once()
    t.join()
    for a, b, c in zip(outs[0], here, side[0]):
        assert torch.equal(a, b) and torch.equal(a, c)


def test_fused_pass_is_not_used_where_it_does_not_apply():
    """Inputs that need a gradient, per-point directions and one hidden layer take the
    tensor pass (the results are still right); a second backward is refused clearly."""
    net = _net((16,), "linear")
    net.fused = True
    x = torch.randn(9, 5, dtype=torch.float64)
    assert not fused.applies(net, net._inputs(torch.zeros(2, dtype=torch.float64), x), torch.eye(5, dtype=torch.float64), 1.0)
    net = _net((16, 16), "linear")
    z0 = net._inputs(torch.zeros(2, dtype=torch.float64), x.requires_grad_(True))
    assert not fused.applies(net, z0, torch.eye(5, dtype=torch.float64), 1.0)
    assert not fused.applies(net, z0.detach(), torch.randn(9, 3, 5, dtype=torch.float64), 1.0)
    assert fused.applies(net, z0.detach(), torch.eye(5, dtype=torch.float64), 1.0)
    net.fused = True
    V, D, L = net.derivatives(torch.zeros(2, dtype=torch.float64), x.detach(), torch.eye(5, dtype=torch.float64), 1.0)
    loss = L.square().sum()
    loss.backward(retain_graph=True)
    with pytest.raises(RuntimeError, match="one backward per forward"):
        loss.backward()


def test_trainer_uses_the_fused_pass_by_default_and_it_trains_like_the_tensor_pass():
    """On the stochastic LQR (isotropic σ) the default trainer runs the fused pass; 30 θ
    steps from the same seed give the same losses as the tensor pass to float32 rounding."""
    pb = load_problem("stochastic_lqr", {"d": "4", "R": "1.5"})[0]
    losses = {}
    for mode in (True, False):
        tr = _Trainer(PINNSolver(seed=0, collocation={"n_interior": 256}, runtime={"fused": mode, "compile": False}),
                      pb, np.array([1.0]))
        assert tr.fused == mode and tr.net.fused == mode
        losses[mode] = [tr.theta_step(30)[0] for _ in range(30)]
    np.testing.assert_allclose(losses[True], losses[False], rtol=2e-3)
    assert losses[True][-1] < 0.5 * losses[True][0]
    tr = _Trainer(PINNSolver(seed=0, collocation={"n_interior": 64}), pb, np.array([1.0]), epochs=10_000)
    assert tr.fused and not tr.compiled  # the fused pass needs no compile
    assert not _Trainer(PINNSolver(collocation={"n_interior": 64}, runtime={"compile": True}), pb, np.array([1.0])).fused


def test_a_deterministic_residual_takes_the_gradient_pass_that_is_cheaper():
    """A deterministic residual's ∂ₓV̂ comes from the fused forward pass up to
    FUSED_GRADIENT_UP_TO inputs (planar) and from torch's double backward above it (a
    6-state mixed_quartic), unless ``runtime.fused`` says otherwise; 20 θ steps from the same
    seed give the same losses either way, to float32 rounding."""
    from codesign.hjb.pinn.acceleration import FUSED_GRADIENT_UP_TO

    planar = load_problem("planar")[0]
    assert planar.n_aug <= FUSED_GRADIENT_UP_TO
    assert _Trainer(PINNSolver(seed=0, collocation={"n_interior": 64}), planar, planar.rho0).fused_gradient
    pb = load_problem("mixed_quartic", {"d": "6"})[0]
    losses = {}
    for mode in (None, True):
        tr = _Trainer(PINNSolver(seed=0, collocation={"n_interior": 256}, runtime={"fused": mode}), pb, pb.rho0)
        assert tr.fused_gradient == bool(mode)
        losses[mode] = [tr.theta_step(20)[0] for _ in range(20)]
    np.testing.assert_allclose(losses[None], losses[True], rtol=2e-3)
    assert losses[None][-1] < losses[None][0]


@pytest.mark.parametrize("output,quartic,rank", [("quadratic", 0, 0), ("riccati", 0, 0), ("quadratic", 3, 0),
                                                 ("riccati", 4, 0), ("riccati", 0, 5), ("quadratic", 2, 3)])
def test_the_fused_value_and_gradient_equal_autograd(output, quartic, rank):
    """V̂ and ∂ₓV̂ from the fused kernel's forward pass (deterministic residuals on two inputs),
    against autograd of the forward pass, for the quadratic heads with and without quartic terms
    (of full size, not their small start) and a low-rank correction, and their θ-gradients of an
    arbitrary function."""
    torch.manual_seed(4)
    net = ValueNetwork(2, 1, (12, 16, 8), x_center=[0.1, -0.2], x_scale=[2.0, 0.5], rho_center=[1.0],
                       rho_scale=[0.5], value_scale=1.3, output=output, n_quad=2, quartic=quartic,
                       rank=rank).double()
    with torch.no_grad():
        for p in net.layers[-1].parameters():
            p.normal_(0, 0.3)
        if quartic:
            net.quartic_right.normal_(0, 0.7)
    if output == "riccati":
        net.set_riccati(torch.tensor([0.9]), torch.randn(2, 2), torch.randn(1, 2, 2))
    gen = torch.Generator().manual_seed(5)
    x = torch.randn(97, 2, generator=gen, dtype=torch.float64, requires_grad=True)
    rho = 1 + 0.1 * torch.randn(97, 1, generator=gen, dtype=torch.float64)
    V = net(rho, x)
    (g,) = torch.autograd.grad(V.sum(), x, create_graph=True)
    V2, g2 = net.value_and_gradient(rho, x.detach())
    torch.testing.assert_close(V2, V, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(g2, g, rtol=1e-12, atol=1e-12)
    params = list(net.parameters())
    c = torch.randn(97, 2, generator=gen, dtype=torch.float64)
    for a, b in zip(torch.autograd.grad((V * V).sum() + (c * g * g).sum(), params),
                    torch.autograd.grad((V2 * V2).sum() + (c * g2 * g2).sum(), params)):
        torch.testing.assert_close(b, a, rtol=1e-10, atol=1e-10 * float(a.abs().max() + 1))
