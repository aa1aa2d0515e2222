"""The PINN solver: exact derivatives, Galerkin agreement, Algorithm 1 mechanics, determinism."""

import copy
import json

import numpy as np
import pytest
import torch

from codesign import SettingError, SolverNotApplicableError
from codesign.cli import main
from codesign.hjb import GalerkinSolver, PINNSolver, PINNValue
from codesign.hjb.pinn.network import ValueNetwork
from codesign.hjb.pinn.trainer import Trainer as _Trainer
from codesign.loading import load_problem
from codesign.outer import solve_simultaneous

from tolerances import NESTED_PINN_RHO_ATOL, PINN_GALERKIN_AGREEMENT_RTOL, PLANAR_RHO_STAR


def _grid(n=41):
    g = np.linspace(-1, 1, n)
    return np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)


@pytest.mark.parametrize("hidden", [(16,), (16, 16), (8, 12, 16)])
@pytest.mark.parametrize("output", ["softplus", "linear", "quadratic", "ball_bubble"])
def test_network_derivatives_are_exact(output, hidden):
    """The forward pass's derivatives against autograd's Hessian: per-point directions (the
    columns of σ), the shared coordinate axes with a scalar weight, and shared directions
    with per-direction weights, for one to three hidden layers."""
    torch.manual_seed(0)
    net = ValueNetwork(3, 2, hidden, x_center=[0, 0, 0.5], x_scale=[1, 2, 1], rho_center=[1.0, 0.0],
                       rho_scale=[2.0, 1.0], value_scale=1.7, output=output, n_quad=3).double()
    x = torch.randn(7, 3, dtype=torch.float64, requires_grad=True)
    r = torch.rand(7, 2, dtype=torch.float64)
    V = net(r, x)
    g = torch.autograd.grad(V.sum(), x, create_graph=True)[0]
    H = torch.stack([torch.autograd.grad(g[:, i].sum(), x, retain_graph=True)[0] for i in range(3)], 1)
    if output == "quadratic":
        assert torch.all(V >= 0)
        assert abs(net(r, torch.zeros(7, 3, dtype=torch.float64)).abs().max().item()) == 0.0
        return
    sig = torch.randn(7, 3, 2, dtype=torch.float64)
    V2, D, L = net.derivatives(r, x, sig.transpose(1, 2), torch.ones(2, dtype=torch.float64))
    _, D2, L2 = net.derivatives(r, x, torch.eye(3, dtype=torch.float64), 2.0)
    S = torch.randn(4, 3, dtype=torch.float64)
    w = torch.rand(4, dtype=torch.float64)
    _, D3, L3 = net.derivatives(r, x, S, w)
    _, D4, L4 = net.derivatives(r, x, S)
    torch.testing.assert_close(V2, V)
    torch.testing.assert_close(D, torch.einsum("ni,niw->nw", g, sig))
    torch.testing.assert_close(D2, g)
    torch.testing.assert_close(D3, g @ S.t())
    torch.testing.assert_close(D4, g @ S.t())
    torch.testing.assert_close(L, torch.einsum("niw,nij,njw->n", sig, H, sig))
    torch.testing.assert_close(L2, 2 * torch.einsum("nii->n", H))
    torch.testing.assert_close(L3, torch.einsum("k,ki,nij,kj->n", w, S, H, S))
    assert torch.count_nonzero(L4) == 0


@pytest.mark.parametrize("hidden", [(16,), (8, 12, 16)])
@pytest.mark.parametrize("output", ["softplus", "linear", "quadratic", "riccati", "ball_bubble",
                                    "quadratic+quartic", "riccati+quartic", "quadratic+rank", "riccati+quartic+rank"])
@pytest.mark.parametrize("per_point_rho", [False, True])
def test_written_out_input_gradient_equals_autograd(output, hidden, per_point_rho):
    """The reverse pass that closed-loop simulations use, V̂ and ∂ₓV̂ without autograd, against
    autograd of the forward pass, for every head (the Riccati head with a fixed part and a
    trained correction; the quadratic heads with four quartic terms of full size and with a
    rank-5 correction; the bubble with its Dirichlet data's own x-dependence added by the value
    function)."""
    torch.manual_seed(0)
    output, *extras = output.split("+")
    quartic = "quartic" in extras
    net = ValueNetwork(3, 2, hidden, x_center=[0, 0, 0.5], x_scale=[1, 2, 1], rho_center=[1.0, 0.0],
                       rho_scale=[2.0, 1.0], value_scale=1.7, output=output, n_quad=3,
                       quartic=4 if quartic else 0, rank=5 if "rank" in extras else 0).double()
    with torch.no_grad():
        for p in net.layers[-1].parameters():
            p.normal_(0, 0.3)
        if quartic:
            net.quartic_right.normal_(0, 0.5)
    if output == "riccati":
        net.set_riccati(torch.tensor([0.5, 0.2]), torch.randn(3, 3), torch.randn(2, 3, 3))
    x = torch.randn(7, 3, dtype=torch.float64, requires_grad=True)
    r = torch.rand(7, 2, dtype=torch.float64) if per_point_rho else torch.rand(2, dtype=torch.float64)
    V = net(r, x)
    (g,) = torch.autograd.grad(V.sum(), x)
    with torch.no_grad():
        V2, g2 = net.value_and_input_gradient(r, x.detach())
    torch.testing.assert_close(V2, V.detach(), rtol=1e-13, atol=1e-13)
    torch.testing.assert_close(g2, g, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("rank", [0, 5])
@pytest.mark.parametrize("designs_count", [1, 3, 11])
def test_the_riccati_head_at_tiled_designs_equals_its_per_point_pass(rank, designs_count):
    """A batch whose points cycle through a few designs (the Riccati head's training batches)
    is passed with those designs, so that Lᵀ(ρ) is formed once per design, not once per point:
    V̂, ∂ₓV̂ (autograd and the written-out reverse pass) and the θ-gradient of a function of both
    against the same batch passed point by point (11 points, so 3 designs do not divide them)."""
    from codesign.hjb.pinn.network import tile_designs

    torch.manual_seed(2)
    net = ValueNetwork(3, 2, (8, 12, 16), x_center=[0, 0, 0.5], x_scale=[1, 2, 1], rho_center=[1.0, 0.0],
                       rho_scale=[2.0, 1.0], value_scale=1.7, output="riccati", n_quad=3, quartic=2,
                       rank=rank).double()
    with torch.no_grad():
        for p in net.layers[-1].parameters():
            p.normal_(0, 0.3)
    net.set_riccati(torch.tensor([0.5, 0.2]), torch.randn(3, 3), torch.randn(2, 3, 3))
    designs = torch.rand(designs_count, 2, dtype=torch.float64)
    rho = tile_designs(designs, 11)
    x = torch.randn(11, 3, dtype=torch.float64, requires_grad=True)
    c = torch.randn(11, 3, dtype=torch.float64)
    out = []
    for d in (None, designs):
        V = net(rho, x, d)
        (g,) = torch.autograd.grad(V.sum(), x, create_graph=True)
        grads = torch.autograd.grad((V * V).sum() + (c * g * g).sum(), list(net.parameters()))
        with torch.no_grad():
            out.append((V, g, net.value_and_input_gradient(rho, x.detach(), d), grads))
    (V1, g1, (V1r, g1r), p1), (V2, g2, (V2r, g2r), p2) = out
    for a, b in [(V1, V2), (g1, g2), (V1r, V2r), (g1r, g2r), (V1, V2r), (g1, g2r), *zip(p1, p2)]:
        torch.testing.assert_close(b, a, rtol=1e-10, atol=1e-10)


def test_pinn_value_gradient_adds_the_dirichlet_datas_own():
    """A ball problem whose M depends on x: PINNValue's ∂ₓV̂ (written-out network pass + autograd
    of M) against autograd of the whole V̂ = M + C."""
    from codesign import Ball, Problem

    def drift(x, rho, be):
        return -x

    def input_matrix(x, rho, be):
        return be.eye(2)

    def diffusion(x, rho, be):
        return 0.3 * be.eye(2)

    def state_cost(x, rho, be):
        return be.sum(x * x)

    def terminal_cost(x, rho, be):
        return rho[0] * (x[0] + 2 * x[1]) + 3.0

    pb = Problem(name="bubble_m", n=2, m=2, domain=Ball(dim=2, radius=1.5), drift=drift,
                 input_matrix=input_matrix, state_cost=state_cost, control_weight=np.eye(2), rho0=[1.0],
                 rho_lower=[0.5], rho_upper=[2.0], diffusion=diffusion, terminal_cost=terminal_cost)
    torch.manual_seed(2)
    net = ValueNetwork(2, 1, (8, 8), x_center=[0, 0], x_scale=[1.5, 1.5], rho_center=[1.0], rho_scale=[1.0],
                       value_scale=2.0, output="ball_bubble", n_quad=2).double()
    vf = PINNValue(net, [1.3], {}, problem=pb)
    X = np.random.default_rng(0).uniform(-1, 1, (9, 2))
    xt = torch.as_tensor(X).requires_grad_(True)
    (want,) = torch.autograd.grad(vf.torch_value(vf.rho, xt).sum(), xt)
    np.testing.assert_allclose(vf.gradient(X), want.numpy(), rtol=1e-12, atol=1e-12)
    assert np.abs(want.numpy() - vf.net.value_and_input_gradient(vf.rho, xt.detach())[1].numpy()).max() > 0.5  # M moved it


def test_riccati_head_has_the_lqr_hessian_at_the_origin():
    """The Riccati head (the default for deterministic regulators): with any weights, V̂ ≥ 0,
    V̂(0) = 0 and ∂²V̂(0) = 2P(ρ), P the Riccati solution of the linearisation: exactly at the
    expansion point, to first order (an O(Δρ²) error) beside it, and ∂/∂ρ of ∫V̂'s quadratic
    part is the Lyapunov sensitivity, with the quartic terms as large as any. The correction
    starts at zero and the quartic terms near it: V̂ = xᵀPx at first (exactly, with d_k = 0)."""
    import copy

    from codesign.hjb.lqr.sensitivity import riccati_sensitivity

    pb, _ = load_problem("load_positioning")
    rho0 = np.asarray(pb.rho0, float)
    tr = _Trainer(PINNSolver(seed=3), pb, rho0)
    assert tr.net.output == "riccati"
    P0, dP0 = riccati_sensitivity(pb, rho0)
    x = torch.as_tensor(pb.sample(np.random.default_rng(0), 64))
    net = copy.deepcopy(tr.net).double()
    tr.refresh_riccati(net, rho0 * 1.0000001)  # a float64 expansion point of its own
    r = torch.as_tensor(rho0 * 1.0000001)
    Vq = torch.einsum("ni,ij,nj->n", x, torch.as_tensor(riccati_sensitivity(pb, r.numpy())[0]), x)
    assert net.quartic == pb.n  # the quartic terms start at QUARTIC_START² of their scale, not at zero
    torch.testing.assert_close(net(r, x), Vq, rtol=1e-3, atol=0)
    with torch.no_grad():
        net.quartic_right.zero_()
    torch.testing.assert_close(net(r, x), Vq, rtol=1e-10, atol=0)
    torch.manual_seed(1)
    with torch.no_grad():
        net.layers[-1].weight.normal_(0, 0.1)
        net.layers[-1].bias.normal_(0, 0.1)
        net.quartic_left.normal_(0, 0.5)
        net.quartic_right.normal_(0, 0.5)

    def hessian_at_0(rho):
        z = torch.zeros(1, pb.n, dtype=torch.float64, requires_grad=True)
        g = torch.autograd.grad(net(rho, z).sum(), z, create_graph=True)[0]
        return torch.stack([torch.autograd.grad(g[0, i], z, retain_graph=True)[0][0] for i in range(pb.n)])

    assert net(r, torch.zeros(1, pb.n, dtype=torch.float64)).item() == 0.0
    assert torch.all(net(r, x) >= 0)
    P_at = riccati_sensitivity(pb, r.numpy())[0]
    torch.testing.assert_close(hessian_at_0(r), torch.as_tensor(2 * P_at), rtol=1e-10, atol=1e-10)
    step = 1e-3 * rho0
    moved = torch.as_tensor(r.numpy() + step)
    P_moved = riccati_sensitivity(pb, moved.numpy())[0]
    err = (hessian_at_0(moved) - torch.as_tensor(2 * P_moved)).abs().max().item()
    assert err <= 1e-5 * np.abs(P_moved).max()  # O(|Δρ|²) with |Δρ| = 1e-3 relative
    # the ρ-derivative of V̂ at tiny ‖x‖ is xᵀ(∂P/∂ρ)x
    xs = 1e-4 * x[:4]
    rg = r.clone().requires_grad_(True)
    (dV,) = torch.autograd.grad(net(rg, xs).sum(), rg)
    want = np.einsum("ni,kij,nj->k", xs.numpy(), riccati_sensitivity(pb, r.numpy())[1], xs.numpy())
    np.testing.assert_allclose(dV.numpy(), want, rtol=1e-3)


def test_a_riccati_network_loaded_at_another_design_keeps_the_lqr_hessian():
    """A trained network moved to another design (a warm start, the finish of Algorithm 1's
    design) keeps the output scale its own run chose; the Riccati factor re-expanded there must
    use that scale, so that ∂²V̂(0) = 2P at the new design and not P scaled by the ratio of the
    two runs' scales (mixed_quartic: P = I/(2ρ), the scale ∝ 1/ρ, a 30% error at ρ 1 → 1.3)."""
    from codesign.hjb.lqr.sensitivity import riccati_sensitivity

    pb, _ = load_problem("mixed_quartic", {"d": "3"})
    first = _Trainer(PINNSolver(seed=0), pb, np.array([1.0]))
    moved = np.array([1.3])
    tr = _Trainer(PINNSolver(seed=0), pb, moved)
    assert float(tr.net.value_scale) != pytest.approx(float(first.net.value_scale), rel=0.1)
    tr.load_network(first.net)
    net = tr.net.double()
    z = torch.zeros(1, pb.n, dtype=torch.float64, requires_grad=True)
    r = torch.as_tensor(moved)
    g = torch.autograd.grad(net(r, z).sum(), z, create_graph=True)[0]
    H = torch.stack([torch.autograd.grad(g[0, i], z, retain_graph=True)[0][0] for i in range(pb.n)])
    np.testing.assert_allclose(H.detach().numpy(), 2 * riccati_sensitivity(pb, moved)[0], rtol=1e-5, atol=1e-6)


@pytest.fixture(scope="module")
def planar_pinn_at_2(planar):
    return PINNSolver(seed=0, inner={"epochs": 3000}).solve(planar, [2.0])


def test_galerkin_and_pinn_agree_on_planar(planar, planar_pinn_at_2):
    ref = GalerkinSolver(degree=10).solve(planar, [2.0])
    X = _grid()
    Vp, Vg = planar_pinn_at_2.value(X), ref.value(X)
    assert np.linalg.norm(Vp - Vg) / np.linalg.norm(Vg) <= PINN_GALERKIN_AGREEMENT_RTOL
    assert abs(planar_pinn_at_2.integral_V / ref.integral_V - 1) <= PINN_GALERKIN_AGREEMENT_RTOL
    # the learned sensitivity drives ρ: within 10% of the implicit Galerkin gradient
    assert abs(planar_pinn_at_2.grad_integral_V[0] / ref.grad_integral_V[0] - 1) < 0.1


def test_solution_is_populated_and_reloadable(planar, planar_pinn_at_2, tmp_path):
    sol = planar_pinn_at_2
    assert sol.success and np.isfinite(sol.residual)
    # the inner solve stopped on its loss plateau, before its maximum, and says so
    assert sol.info["stop"]["reason"] == "converged" and sol.info["epochs"] == sol.info["stop"]["epochs"] < 3000
    X = _grid(5)
    assert sol.policy(X).shape == (25, 1)
    sol.value_function.save(tmp_path)
    again = PINNValue.load(tmp_path / "model.pt")
    np.testing.assert_array_equal(again.value(X), sol.value(X))


def test_same_seed_gives_the_same_result(planar):
    a = PINNSolver(seed=3, inner={"epochs": 150}).solve(planar, [2.0])
    b = PINNSolver(seed=3, inner={"epochs": 150}).solve(planar, [2.0])
    c = PINNSolver(seed=4, inner={"epochs": 150}).solve(planar, [2.0])
    assert a.integral_V == b.integral_V and np.array_equal(a.grad_integral_V, b.grad_integral_V)
    assert a.integral_V != c.integral_V


def test_theta_and_rho_gradients_stay_separate(planar):
    tr = _Trainer(PINNSolver(seed=0), planar, np.array([1.5]))
    tr.theta_step(100)
    assert tr.rho.grad is None  # the θ step leaves nothing on ρ
    before = [p.grad.clone() for p in tr.net.parameters()]
    tr.rho_step(100)
    for p, g in zip(tr.net.parameters(), before):
        assert torch.equal(p.grad, g)  # the ρ step leaks nothing into θ's gradients
    # the next ρ step's gradient is that step's alone (cleared, not added to the last one):
    # recomputed here from the same samples at the same ρ
    samples, rho_before = copy.deepcopy(tr.rng), tr.rho.detach().clone()
    tr.rho_step(100)
    Xn = tr.pb.sample(samples, tr.s.exploration.n_rho)
    rho = rho_before.requires_grad_(True)
    (expected,) = torch.autograd.grad(tr.rho_loss(rho, tr._t(Xn), tr._t(tr.pb.weight_density(Xn))), [rho])
    assert torch.allclose(tr.rho.grad, expected, rtol=1e-10, atol=0), (tr.rho.grad, expected)


@pytest.mark.parametrize("noise", ["gaussian", "uniform"])
def test_exploration_noise_is_zero_mean_and_inside_the_bounds(planar, noise):
    tr = _Trainer(PINNSolver(seed=0, exploration={"noise": noise}), planar, np.array([2.0]))
    r = tr._sample_rho(200_000).numpy().ravel()
    assert abs(r.mean() - 2.0) < 3e-3  # σ = 0.3: standard error 7e-4
    tr_edge = _Trainer(PINNSolver(seed=0, exploration={"noise": noise, "scale": 1.0}), planar, np.array([0.12]))
    r = tr_edge._sample_rho(10_000).numpy()
    assert r.min() >= planar.rho_lower[0] and r.max() <= planar.rho_upper[0]


def test_unavailable_device_is_refused(planar):
    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    with pytest.raises(SolverNotApplicableError, match="no CUDA device"):
        PINNSolver(runtime={"device": "cuda"}).solve(planar, [2.0])


def _short_run(epochs, folder, *extra):
    rc = main(["solve", "planar", "--solver", "pinn", "--strategy", "simultaneous", "--option", f"epochs={epochs}",
               "--option", "design.warmup=100", "--option", "stop.enabled=false", "--seed", "1", "--out", str(folder),
               *extra])
    return rc, json.loads((folder / "result.json").read_text())


def test_cli_simultaneous_writes_result_model_and_figures(tmp_path):
    rc, rec = _short_run(150, tmp_path, "--polish", "recentre=0")
    # 150 epochs do not train V̂ (and the polish is not let train it on): the self-check says so, exit status 1
    assert rc == 1 and rec["status"] == "unverified" and not rec["self_check"]["passed"]
    assert rec["seed"] == 1 and rec["options"]["seed"] == 1 and rec["strategy"] == "simultaneous"
    assert rec["history"][0]["epoch"] == 0 and "L_HJB" in rec["history"][-1]
    for f in ("model.pt", "rho.png", "loss.png", "solution.json"):
        assert (tmp_path / f).is_file()


def test_a_short_training_is_solved_again_beyond_the_reach_or_not_a_success(tmp_path):
    # 300 epochs leave ρ near 1.2, far from ρ* = 2.12823 (Galerkin-14 and trajopt agree): V̂ is
    # good there, but the polish's Newton steps run into their reach (15%). The network is then
    # solved again at the steps' target; the run may succeed only where its interval covers ρ*.
    rc, rec = _short_run(300, tmp_path)
    assert rec["polish"]["rho_trained"][0] < 1.5
    if rec["status"] == "success":
        iv = rec["rho_interval"]
        assert rec["polish"]["recentred"] and abs(rec["rho"][0] - 2.12823) < 2e-3
        assert iv["lower"][0] <= 2.12823 <= iv["upper"][0]
    else:
        assert rc == 1 and rec["status"] == "not_converged"


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_planar_algorithm_1_reaches_the_galerkin_optimum(planar, seed):
    """|ρ − ρ*(Galerkin, 10)| ≤ 0.03 and ∫V̂ within 2% (defaults)."""
    res = solve_simultaneous(planar, PINNSolver(seed=seed))
    assert abs(res.rho[0] - 2.1274) <= 0.03
    ref = GalerkinSolver(degree=10).solve(planar, res.rho)
    assert abs(res.integral_V / ref.integral_V - 1) <= 0.02
    # The feedback's simulated J within 1% of the predicted J and of Galerkin-10's J*
    from codesign.simulation import simulate
    sim = simulate(planar, res.rho, res.solution.value_function, J_predicted=res.fun)
    assert abs(sim.relative_difference) <= 0.01
    assert abs(sim.J_sim / 4.6433 - 1) <= 0.01


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_stochastic_lqr_d5_algorithm_1(seed):
    """Ρ within 1% of 0.97324755 and V̂ relative L² error ≤ 1%."""
    pb = load_problem("stochastic_lqr", {"d": "5", "R": "2"})[0]
    res = solve_simultaneous(pb, PINNSolver(seed=seed))
    assert abs(res.rho[0] / 0.97324755131957 - 1) <= 0.01
    assert res.extra["value_rel_l2_error"] <= 0.01


def test_divergence_is_a_failure_status_not_a_crash(planar, tmp_path, monkeypatch):
    # Force a non-finite loss at epoch 20 to exercise the failure path end to end.
    real = _Trainer.theta_step

    def poisoned(self, total):
        lh, lb = real(self, total)
        return (float("nan"), lb) if self.epoch >= 20 else (lh, lb)

    monkeypatch.setattr(_Trainer, "theta_step", poisoned)
    res = solve_simultaneous(planar, PINNSolver(epochs=50, seed=0, design={"warmup": 10}))
    assert not res.success and res.status == "diverged" and "epoch 20" in res.message
    rc = main(["solve", "planar", "--solver", "pinn", "--strategy", "simultaneous", "--option", "epochs=50",
               "--option", "runtime.checkpoint_every=10", "--out", str(tmp_path)])
    rec = json.loads((tmp_path / "result.json").read_text())
    assert rc == 1 and rec["status"] == "diverged"
    # The last good checkpoint (after epoch 19) is kept and named in the message
    assert "checkpoint (20 epochs)" in rec["message"]
    state = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    assert state["next_epoch"] == 20 and all(torch.isfinite(v).all() for v in state["net"].values())
    assert not PINNSolver(seed=0, inner={"epochs": 30}).solve(planar, [2.0]).success


@pytest.mark.slow  # about a minute
def test_uncertain_parameter_enters_the_network_and_matches_galerkin():
    """Paper Remark 1: the cubic coefficient a ~ U[0.5, 1.5] is a network input; checked
    against the augmented Galerkin solution, itself checked against averaged fixed-a solves."""
    pu = load_problem("planar_uncertain")[0]
    sol = PINNSolver(seed=0, inner={"epochs": 3000}).solve(pu, [2.0])
    ref = GalerkinSolver(degree=8, phi_degree=4).solve(pu, [2.0])
    X = pu.sample(np.random.default_rng(0), 4000)
    assert sol.value_function.n_in == 3
    assert np.linalg.norm(sol.value(X) - ref.value(X)) / np.linalg.norm(ref.value(X)) <= PINN_GALERKIN_AGREEMENT_RTOL
    assert abs(sol.integral_V / ref.integral_V - 1) <= PINN_GALERKIN_AGREEMENT_RTOL


def test_stochastic_lqr_fixed_design_matches_the_closed_form():
    """Exit-time problem on a ball: bubble head (V = M on the sphere exactly), exact Laplacian."""
    pb = load_problem("stochastic_lqr", {"d": "3", "R": "1.5"})[0]
    sol = PINNSolver(seed=0, inner={"epochs": 1500}).solve(pb, [1.2])
    assert sol.value_function.net.output == "ball_bubble"
    assert sol.info["value_rel_l2_error"] <= 0.01 and sol.info["control_rel_l2_error"] <= 0.03
    Xb = pb.domain.sample_boundary(np.random.default_rng(0), 50)
    np.testing.assert_allclose(sol.value(Xb), pb.evaluate("terminal_cost", Xb, [1.2]), rtol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_stochastic_lqr_d10_algorithm_1(seed):
    """Ρ within 1% of 3.08770999 and V̂ relative L² error ≤ 2%
    (measured for seed 0 with the fused kernel: ρ = 3.0889, 0.04%, 66 s)."""
    pb = load_problem("stochastic_lqr", {"d": "10", "R": "4"})[0]
    res = solve_simultaneous(pb, PINNSolver(seed=seed))
    assert abs(res.rho[0] / 3.08770998709517 - 1) <= 0.01
    assert res.extra["value_rel_l2_error"] <= 0.02


@pytest.mark.slow
def test_nested_pinn_reaches_the_planar_optimum(planar):
    """Nested IPOPT with the PINN inner solver reaches ρ* (Galerkin-10: 2.1274) within 0.005,
    the tolerance the results page states (measured 2026-12-22: see docs/results.md)."""
    from codesign.outer import solve_nested
    res = solve_nested(planar, PINNSolver(seed=0))
    assert res.success and abs(res.rho[0] - PLANAR_RHO_STAR) <= NESTED_PINN_RHO_ATOL, res.rho


def test_rho_steps_can_be_capped_by_the_exploration_width(planar):
    tr = _Trainer(PINNSolver(seed=0, design={"max_step": 0.01, "lr": 1.0}), planar, np.array([2.0]))
    for _ in range(3):
        before = tr.rho.item()
        tr.rho_step(100)
        # the cap, plus the float32 rounding of ρ + step (its spacing at ρ: 8e-5 of the step here)
        cap = 0.01 * 0.15 * abs(before)
        assert abs(tr.rho.item() - before) <= cap * (1 + 1e-6) + np.spacing(np.float32(tr.rho.item()))


def test_rho_slows_down_while_the_hjb_loss_is_above_its_best(planar):
    """rho_track: with the mean L_HJB at 10 times its lowest value, ρ's speed limit is 4/10 of itself."""
    tr = _Trainer(PINNSolver(seed=0, design={"max_step": 0.01, "lr": 1.0, "track": 4.0}), planar, np.array([2.0]))
    tr.track(1.0)
    for _ in range(400):  # the exponential mean climbs to 10: within 4e-4 after 400 epochs
        tr.track(10.0)
    assert tr.loss_best == 1.0 and tr.tracking_factor() == pytest.approx(0.4, rel=1e-3)
    before = tr.rho.item()
    tr.rho_step(100)
    cap = 0.01 * 0.15 * abs(before) * tr.tracking_factor()
    assert abs(tr.rho.item() - before) <= cap * (1 + 1e-6) + np.spacing(np.float32(tr.rho.item()))
    assert abs(tr.rho.item() - before) >= 0.99 * cap  # rho_lr = 1: the (lowered) cap binds
    assert _Trainer(PINNSolver(design={"track": 0.0}), planar, np.array([2.0])).tracking_factor() == 1.0


def test_theta_gradient_spikes_are_clipped_to_a_multiple_of_their_running_mean(planar):
    tr = _Trainer(PINNSolver(seed=0, optimiser={"grad_clip": 5.0}, network={"hidden": (16, 16)},
                             collocation={"n_interior": 200}), planar, np.array([2.0]))
    for _ in range(20):
        tr.theta_step(100)
    mean = tr.grad_norm
    real = tr._hjb_residual
    tr._hjb_residual = lambda b: real(b) * 1e3  # one bad batch: the gradient 1e6 times larger
    tr.theta_step(100)
    norm = torch.linalg.vector_norm(torch.stack([p.grad.norm() for p in tr.net.parameters()])).item()
    assert norm == pytest.approx(5.0 * mean, rel=1e-5)
    assert tr.grad_norm == pytest.approx(0.99 * mean + 0.01 * 5.0 * mean, rel=1e-9)


@pytest.mark.parametrize(("relative", "rho0"), [(True, 2.0), (True, 0.5), (False, 2.0)])
def test_rho_learning_rate_is_relative_to_the_design(planar, relative, rho0):
    # Adam's first step is exactly lr per component (m̂/√v̂ = ±1); a relative rate scales it by |ρ|.
    tr = _Trainer(PINNSolver(seed=0, design={"max_step": 0.0, "lr": 1e-2, "warmup": 0, "relative": relative}),
                  planar, np.array([rho0]))
    tr.rho_step(100)
    assert abs(tr.rho.item() - rho0) == pytest.approx(1e-2 * (rho0 if relative else 1.0), rel=1e-5)


def test_nested_inner_solve_stops_at_the_residual_tolerance(planar):
    small = dict(network={"hidden": (16, 16)}, collocation={"n_interior": 200}, runtime={"threads": 1})
    budget = PINNSolver(inner={"epochs": 600}, **small).solve(planar, [2.0])
    tol = 2 * budget.info["L_HJB"]  # reachable: the full budget ends at half of it
    early = PINNSolver(inner={"epochs": 600, "tol": tol}, **small).solve(planar, [2.0])
    assert 100 <= early.nit < 600 and early.success


@pytest.mark.slow  # about 30 s; every default-run PINN result is self-checked the same way
def test_pinn_feedback_realises_its_predicted_cost(planar, planar_pinn_at_2):
    """The closed loop of u = −½R⁻¹gᵀ∂V̂ costs what the PINN predicts (within 1%), and
    what the converged optimal cost at ρ = 2 is (the open-loop optimum, trajopt, within 1%)."""
    from codesign.hjb import TrajoptSolver
    from codesign.simulation import simulate

    sol = planar_pinn_at_2
    sim = simulate(planar, [2.0], sol.value_function, J_predicted=sol.J)
    assert sim.fraction_reached_origin == 1.0 and sim.fraction_diverged == 0
    assert abs(sim.relative_difference) <= 0.01
    optimum = TrajoptSolver().solve(planar, [2.0]).J
    assert optimum <= sim.J_sim * (1 + 1e-6)  # no feedback beats the optimum
    assert sim.J_sim / optimum - 1 <= 0.01


def test_reference_solver_differences_are_reported(planar, tmp_path):
    """Without an exact V, the difference from a named reference solver goes in result.json."""
    assert main(["solve", "planar", "--solver", "pinn", "--strategy", "simultaneous", "--option", "epochs=300",
                 "--option", "design.warmup=100", "--option", "network.hidden=16,16", "--reference", "galerkin",
                 "--out", str(tmp_path)]) in (0, 1)
    rec = json.loads((tmp_path / "result.json").read_text())
    assert rec["reference"] == "galerkin"
    assert 0 < rec["value_rel_l2_difference"] < 1 and 0 < rec["control_rel_l2_difference"]
    # the same number, recomputed independently from the saved model and a fresh Galerkin solve
    from codesign.runs import load_run
    pb, record, vf = load_run(tmp_path)
    ref = GalerkinSolver().solve(pb, record["rho"]).value_function
    X = pb.sample(np.random.default_rng(2024), 4096)
    d = np.linalg.norm(vf.value(X) - ref.value(X)) / np.linalg.norm(ref.value(X))
    assert d == pytest.approx(rec["value_rel_l2_difference"], rel=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize(("d", "R"), [(20, 4.0), (50, 6.0), (100, 8.0)])
def test_stochastic_lqr_high_dimension_algorithm_1(d, R):
    """Ρ within 2% of the closed form, V̂ within 3% and its control within 5% (relative L² on ω),
    defaults (benchmarks/results/high_dim.md has the measured rows, all with the exact Laplacian
    through the fused kernel). The control's bound catches a network that fits the HJB on the
    shell where uniform samples of a ball lie and not inside (d = 100 without radial collocation:
    V̂ 4.4% off, its control 154%)."""
    from codesign.outer import solve_nested
    pb = load_problem("stochastic_lqr", {"d": str(d), "R": str(R)})[0]
    exact = solve_nested(pb, __import__("codesign").hjb.RiccatiSolver())
    res = solve_simultaneous(pb, PINNSolver(seed=0))
    assert abs(res.rho[0] / exact.rho[0] - 1) <= 0.02
    assert res.extra["value_rel_l2_error"] <= 0.03
    assert res.extra["control_rel_l2_error"] <= 0.05


def test_compile_auto_is_for_long_exact_runs_on_the_cpu(planar):
    """``compile=auto``: on for Algorithm 1's default length with the exact tensor pass only."""
    from codesign.hjb.pinn.acceleration import COMPILE_MIN_EPOCHS
    lqr3 = load_problem("stochastic_lqr", {"d": "3", "R": "1.5"})[0]
    lqr30 = load_problem("stochastic_lqr", {"d": "30", "R": "4"})[0]
    rho = np.array([1.0])
    long_run = PINNSolver().epochs
    assert long_run >= COMPILE_MIN_EPOCHS > PINNSolver().inner.epochs
    assert _Trainer(PINNSolver(runtime={"fused": False}), lqr3, rho, epochs=long_run).compiled
    assert not _Trainer(PINNSolver(runtime={"fused": False}), lqr3, rho, epochs=PINNSolver().inner.epochs).compiled
    from codesign.hjb.pinn import fused
    if fused.library() is not None:  # where the fused kernel runs the exact pass, nothing is compiled
        tr = _Trainer(PINNSolver(), lqr3, rho, epochs=long_run)
        assert tr.fused and not tr.compiled
    assert not _Trainer(PINNSolver(runtime={"compile": False}), lqr3, rho, epochs=long_run).compiled
    tr30 = _Trainer(PINNSolver(runtime={"fused": False}), lqr30, rho, epochs=long_run)
    assert tr30.laplacian == "sampled" and not tr30.compiled  # sampled above d = 20 for the tensor pass
    if fused.library() is not None:  # the fused exact pass up to d = 100
        tr30 = _Trainer(PINNSolver(), lqr30, rho, epochs=long_run)
        assert tr30.fused and tr30.laplacian == "exact"
        lqr101 = load_problem("stochastic_lqr", {"d": "101", "R": "8"})[0]
        tr101 = _Trainer(PINNSolver(collocation={"n_interior": 16}), lqr101, rho)
        assert tr101.laplacian == "sampled" and tr101.fused  # the sampled axes through the kernel
        assert _Trainer(PINNSolver(loss={"laplacian": "hutchinson"}, collocation={"n_interior": 16}),
                        lqr101, rho).laplacian == "hutchinson"
    assert not _Trainer(PINNSolver(), planar, np.array([2.0]), epochs=long_run).compiled  # no Laplacian
    assert _Trainer(PINNSolver(runtime={"compile": True}), lqr3, rho, epochs=10).compiled
    with pytest.raises(SolverNotApplicableError, match="compile must be true, false or None"):
        PINNSolver(runtime={"compile": "fast"}).check_applicable(lqr3)
    with pytest.raises(SolverNotApplicableError, match="design.beta2"):
        PINNSolver(design={"beta2": 1.0}).check_applicable(lqr3)


def test_compiled_derivative_pass_matches_the_eager_one():
    """The compiled exact pass gives the eager V̂, ∂V̂, Laplacian and θ-gradient (float32)."""
    pb = load_problem("stochastic_lqr", {"d": "4", "R": "1.5"})[0]
    tr = _Trainer(PINNSolver(seed=0, runtime={"compile": True}, collocation={"n_interior": 256}), pb, np.array([1.0]))
    b = tr._batch()
    X, rho_i = b["X"], b["rho"]
    out_c = tr._derivatives(rho_i, X, tr.eye, float(tr.iso))
    assert not tr._derivatives.failed, "torch.compile fell back to eager"
    out_e = tr.net.derivatives(rho_i, X, tr.eye, float(tr.iso))
    for c, e in zip(out_c, out_e):
        np.testing.assert_allclose(c.detach().numpy(), e.detach().numpy(), rtol=1e-4, atol=1e-5)
    params = list(tr.net.parameters())
    g_c = torch.autograd.grad(out_c[2].square().mean(), params)
    g_e = torch.autograd.grad(out_e[2].square().mean(), params)
    for c, e in zip(g_c, g_e):
        np.testing.assert_allclose(c.numpy(), e.numpy(), rtol=1e-3, atol=1e-5 * float(e.abs().max()))


def test_a_warm_start_that_does_not_carry_over_is_solved_afresh(planar):
    """A warm-started inner solve ending far above its warm start's residual is redone from a
    fresh network with the full budget (and its info says so); one that carries over is not."""
    import dataclasses
    s = PINNSolver(seed=0, inner={"epochs": 120, "warm_epochs": 40}, network={"hidden": (16, 16)},
                   collocation={"n_interior": 200}, loss={"policy_update_every": 40}, runtime={"threads": 1})
    first = s.solve(planar, [2.0])
    assert first.success
    fresh = s.solve(planar, [2.0])
    kept = s.solve(planar, [2.0], warm_start=dataclasses.replace(first, residual=1e9))
    assert "warm_start_retrained" not in kept.info and kept.nit == 40
    redone = s.solve(planar, [2.0], warm_start=dataclasses.replace(first, residual=1e-12))
    assert redone.info["warm_start_retrained"]["epochs"] == 40 and redone.nit == 160
    assert redone.integral_V == fresh.integral_V  # the fresh solve, bit for bit


def test_collocation_reaches_inside_a_ball_of_any_dimension(planar):
    """On a ball, half of each interior batch has a radius uniform on [0, R]: at d = 100 about a
    quarter of the batch lies within R/2 (uniform samples put 2⁻¹⁰⁰ of their mass there, and the
    residual was never met inside: the d = 100 stochastic LQR settled on a network whose control
    was 154% off). ``radial=0`` gives ω's own samples, and a box is never changed."""
    lqr100 = load_problem("stochastic_lqr", {"d": "100", "R": "8"})[0]
    rho = np.array([7.0])
    tr = _Trainer(PINNSolver(collocation={"n_interior": 4000}), lqr100, rho)
    r = np.linalg.norm(tr.collocation_points(np.random.default_rng(0), 4000), axis=1) / 8.0
    assert np.all(r <= 1 + 1e-12) and abs(np.mean(r < 0.5) - 0.25) < 0.03
    off = _Trainer(PINNSolver(collocation={"radial": 0.0}), lqr100, rho)
    assert np.linalg.norm(off.collocation_points(np.random.default_rng(0), 4000), axis=1).min() > 0.9 * 8.0
    box = _Trainer(PINNSolver(), planar, np.array([2.0]))
    np.testing.assert_array_equal(box.collocation_points(np.random.default_rng(1), 50),
                                  planar.sample(np.random.default_rng(1), 50))
    with pytest.raises(SettingError, match="radial"):
        PINNSolver(collocation={"radial": 1.5})


def test_the_quartic_terms_and_the_rank_follow_the_head_and_refuse_bad_counts(planar):
    """``network.quartic``: ``auto`` gives the quadratic heads one term per state and the other
    heads none. ``network.rank``: ``auto`` keeps the full correction while it has fewer weights
    (planar, 9 states) and takes the last hidden width above (10 states). A count from the
    command line is read as a number; anything else is refused."""
    net = _Trainer(PINNSolver(seed=0), planar, np.array([2.0])).net
    assert (net.quartic, net.rank) == (planar.n, 0)
    assert _Trainer(PINNSolver(seed=0, network={"quartic": "0"}), planar, np.array([2.0])).net.quartic == 0
    for d, rank in ((9, 0), (10, 64)):
        pb = load_problem("mixed_quartic", {"d": str(d)})[0]
        assert _Trainer(PINNSolver(seed=0), pb, np.asarray(pb.rho0, float)).net.rank == rank
    ball = load_problem("stochastic_lqr", {"d": "3", "R": "1.5"})[0]
    net = _Trainer(PINNSolver(seed=0), ball, np.asarray(ball.rho0, float)).net
    assert (net.quartic, net.rank) == (0, 0)
    for key in ("quartic", "rank"):
        for bad in (-1, 1.5, True, "some"):
            with pytest.raises(SettingError, match=f"network.{key}"):
                PINNSolver(network={key: bad})
    with pytest.raises(ValueError, match="belong to the quadratic heads"):
        ValueNetwork(2, 1, (4,), x_center=[0, 0], x_scale=[1, 1], rho_center=[1], rho_scale=[1],
                     output="softplus", quartic=2)


@pytest.mark.parametrize("output,quartic,rank", [("riccati", 0, 0), ("riccati", 4, 0), ("riccati", 3, 5),
                                                 ("quadratic", 2, 4)])
def test_the_casadi_expression_of_a_quadratic_head_equals_the_network(output, quartic, rank):
    """The CasADi expression that export and CasADi-side evaluation use, against the network's
    forward pass in float64, with quartic terms and a low-rank correction of full size."""
    import casadi as ca

    from codesign.hjb.pinn.symbolic import network_expression

    torch.manual_seed(2)
    net = ValueNetwork(3, 2, (8, 12), x_center=[0, 0, 0.5], x_scale=[1, 2, 1], rho_center=[1.0, 0.0],
                       rho_scale=[2.0, 1.0], value_scale=1.7, output=output, n_quad=3, quartic=quartic,
                       rank=rank).double()
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.3 * torch.randn_like(p))
    if output == "riccati":
        net.set_riccati(torch.tensor([0.5, 0.2]), torch.randn(3, 3), torch.randn(2, 3, 3))
    rho = np.array([0.7, 0.1])
    x = ca.SX.sym("x", 3)
    f = ca.Function("V", [x], [network_expression(net, rho, x)])
    X = np.random.default_rng(3).normal(size=(9, 3))
    want = net(torch.as_tensor(rho), torch.as_tensor(X)).detach().numpy()
    got = np.array([float(f(row)) for row in X])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
