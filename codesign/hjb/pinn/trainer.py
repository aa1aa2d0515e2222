"""The state of one PINN training run and its two steps: θ on L_PINN, ρ on L_r.

* θ step: one Adam step on L_PINN = μ_h L_HJB + μ_b L_bdry (paper eqs. (13)–(15)) at
  interior samples (ρ_i, x_i), ρ_i = ρ + ε_i, every ρ-dependent term at its own ρ_i; the
  gradient norm is clipped to a multiple of its running mean.
* ρ step (Algorithm 1): one Adam step on L_r = w_p J_p(ρ) + w_c mean V̂(ρ, x_k), x_k ~ ω
  (paper eq. (17)), relative to |ρ| and under a speed limit, projected onto the bounds.

The two gradients are taken with ``torch.autograd.grad`` on their own variables, so
neither leaks into the other's step. The epoch loop is :mod:`.loop`; checkpoints are
:mod:`.checkpoint`.
"""

from __future__ import annotations

import copy
import functools
import math
import time
from typing import Optional

import numpy as np

from ...domains import Ball
from .adam import Adam
from .acceleration import Compiled
from .checkpoint import fingerprint
from .plan import VALUE_SCALE_SEED, lqr_value, plan_training, riccati_factor
from .region import boundary_points, region_applies, training_box
from .residual import Batch, batch_residual, terminal_derivatives
from .stopping import StopRule

__all__ = ["Trainer", "PROBE_SEED_OFFSET", "VALUE_SCALE_SEED", "STATES_PER_DESIGN", "RICCATI_REFRESH_RTOL",
           "TRACK_WEIGHT"]

#: The Hutchinson probes' generator is seeded with the solver's seed plus this offset.
PROBE_SEED_OFFSET = 7919
#: With the Riccati head a batch draws one design ρ_i per this many states (the designs tile
#: the batch): the head's pass at x = 0 then runs on N/8 rows, not N (about 15% of a
#: planar θ step), and ρ_i still varies from point to point within each group of 8.
STATES_PER_DESIGN = 8
#: Weight of the newest epoch in the exponential mean of L_HJB that ``rho_track`` compares
#: with its lowest value so far (a memory of about 50 epochs).
TRACK_WEIGHT = 0.02
#: During training the Riccati head is re-expanded once ρ has moved by this much (relative,
#: as the stop rule measures it) from its expansion point; the final solution is expanded
#: exactly at ρ. Its first-order expansion spans the exploration width (15%) anyway.
RICCATI_REFRESH_RTOL = 5e-3


class Trainer:
    """All the state of one training run: network, policy copy, optimisers, ρ, samples."""

    def __init__(self, solver, problem, rho0: np.ndarray, epochs: int = 0):
        import torch

        self.torch = torch
        self.s, self.pb = solver, problem
        self.plan = plan = plan_training(solver, problem, rho0, epochs)
        self.tp = problem.torch(dtype=self.dtype, device=self.device)
        self.rng = np.random.default_rng(solver.seed)
        self.torch_gen = torch.Generator(device="cpu").manual_seed(int(solver.seed) + PROBE_SEED_OFFSET)
        #: the first policy's LQR at ρ0, dropped (None) once the network's own policy takes over
        self.lqr = plan.lqr
        #: the box the residual is sampled on where a regulator's closed loop leaves 𝕏 (None: ω's domain)
        self.region = training_box(problem, rho0, self.lqr)
        #: the last Riccati solution of the head, Newton–Kleinman's start
        self._riccati_P = plan.riccati[1] if plan.riccati is not None else None
        self._x_scale = np.asarray(plan.x_scale, float)[: problem.n]
        self._build_network(rho0)
        self.rho = torch.tensor(rho0, dtype=self.dtype, device=self.device, requires_grad=True)
        self.rho_opt = Adam([self.rho], lr=solver.design.lr, betas=(0.9, solver.design.beta2))
        self.lo = torch.as_tensor(problem.rho_lower, dtype=self.dtype, device=self.device)
        self.rho_floor = self._t(plan.rho_floor)
        self.hi = torch.as_tensor(problem.rho_upper, dtype=self.dtype, device=self.device)
        self.eye = torch.eye(problem.n_aug, dtype=self.dtype, device=self.device)[: problem.n]
        self.R, self.R_inv = self.tp.R, self.tp.R_inv
        self.net.fused = self.fused
        self._derivatives = Compiled(self.net.derivatives) if self.compiled else self.net.derivatives
        self._start_state(rho0)

    # what the plan decided, read where the run's code expects it (never changed by the run)
    formulation = property(lambda self: self.plan.formulation)
    dtype = property(lambda self: self.plan.dtype)
    device = property(lambda self: self.plan.device)
    value_scale = property(lambda self: self.plan.value_scale)
    iso = property(lambda self: self.plan.iso)
    laplacian = property(lambda self: self.plan.laplacian)
    estimated = property(lambda self: self.plan.estimated)
    fused = property(lambda self: self.plan.fused)
    fused_gradient = property(lambda self: self.plan.fused_gradient)
    compiled = property(lambda self: self.plan.compiled)
    M_depends_on_x = property(lambda self: self.plan.M_depends_on_x)

    def _build_network(self, rho0) -> None:
        """The network (seeded by the solver's seed), its Riccati head at ρ0, the policy's frozen
        copy and θ's optimiser."""
        from .network import ValueNetwork

        plan, s, pb = self.plan, self.s, self.pb
        with self.torch.random.fork_rng(devices=[]):
            self.torch.manual_seed(s.seed)
            self.net = ValueNetwork(pb.n_aug, pb.l, tuple(int(h) for h in s.network.hidden), x_center=plan.x_center,
                                    x_scale=plan.x_scale, rho_center=plan.rho_center, rho_scale=plan.rho_scale,
                                    value_scale=plan.value_scale, output=plan.output,
                                    n_quad=pb.n, quartic=s.network.quartic_terms(plan.output, pb.n),
                                    rank=s.network.correction_rank(plan.output, pb.n)).to(self.device, self.dtype)
        if plan.riccati is not None:
            factor = plan.riccati[0]
            self.net.set_riccati(self._t(rho0), self._t(factor[0]), self._t(factor[1]))
        self.target = _frozen_copy(self.net)
        self.opt = Adam(self.net.parameters(), s.optimiser.lr)

    def _start_state(self, rho0) -> None:
        """The counters and records of a run that has not started."""
        self.epoch = 0
        #: the convergence stop (off unless the run sets one: :func:`.stopping.stop_rule`)
        self.stop = StopRule.off()
        self.policy_round = 0
        self.policy_epochs = self.s.loss.policy_warmup
        self._cache: Optional[Batch] = None
        self.grad_norm: Optional[float] = None  # running mean of θ's gradient norm (grad_clip)
        #: an exponential mean of L_HJB (weight TRACK_WEIGHT) and its lowest value so far (rho_track)
        self.loss_mean: Optional[float] = None
        self.loss_best: Optional[float] = None
        #: with an estimated Laplacian, exponential means (weight TRACK_WEIGHT) of the estimate's
        #: variance in F, mean((F1 − F2)²)/2, and of L_HJB = mean(F1 F2)
        self.estimate_noise: Optional[list] = None
        self.history: list[dict] = []
        self.last = {}
        self.Lr = float("nan")
        self.interrupted = False
        self.checkpoint = None
        self.checkpoint_epoch = 0
        self.elapsed_before = 0.0
        self.stop_requested = False
        self.t_run = time.perf_counter()
        self.rho0 = np.array(rho0, float)

    @functools.cached_property
    def fingerprint(self) -> dict:
        """What a checkpoint of this run must match (:func:`.checkpoint.fingerprint`), computed once."""
        return fingerprint(self.s, self.pb, self.rho0)

    def elapsed(self) -> float:
        """Training seconds, those of resumed segments included."""
        return self.elapsed_before + time.perf_counter() - self.t_run

    # --------------------------------------------------------------- helpers
    def _lqr(self, rho):
        """P of the LQR of the linearisation at 0 (at the mid-point of Φ), or None."""
        return lqr_value(self.pb, rho)

    def riccati_factor(self, rho, net=None):
        """Lᵀ and ∂Lᵀ/∂ρ (l, n, n) of the Riccati head of ``net`` (default: the trained one) at ρ,
        or None (:func:`.plan.riccati_factor`). The factor is scaled by the network's own output
        scale: a network loaded from a run at another design (a warm start, a finish) keeps the
        scale that run chose, and s·LLᵀ = D P D must hold with that s."""
        scale = float((self.net if net is None else net).value_scale)
        factor, self._riccati_P = riccati_factor(self.pb, rho, self._x_scale, scale, guess=self._riccati_P)
        return factor

    def refresh_riccati(self, net=None, rho=None, rtol: float = 0.0) -> None:
        """Re-expand the Riccati head of ``net`` (default: the trained one) about ρ (default: the
        current one) unless ρ is within ``rtol`` (relative) of its expansion point; a design
        without a stabilising LQR keeps the last expansion."""
        net = self.net if net is None else net
        if net.output != "riccati":
            return
        rho = self.rho.detach() if rho is None else self.torch.as_tensor(rho)
        at = net.riccati_rho
        if self.torch.equal(rho.to(at), at):
            return
        if rtol > 0:
            scale = self.torch.maximum(at.abs(), self.rho_floor.to(at))
            if float(((rho.to(at) - at).abs() / scale).max()) <= rtol:
                return
        factor = self.riccati_factor(rho.cpu().numpy(), net)
        if factor is not None:
            t = net.riccati_rho
            net.set_riccati(rho.to(t), *(self.torch.as_tensor(a).to(t) for a in factor))

    def refresh_region(self) -> None:
        """The residual's sampling box at the current ρ (:mod:`.region`): only a regulator on a
        box has one, and only there is the LQR solved for it (a 1000-state Riccati equation
        took a minute every ``policy_update_every`` epochs of the stochastic LQR, for nothing)."""
        if not region_applies(self.pb):
            return
        rho = self.rho.detach().cpu().numpy().astype(float)
        self.region = training_box(self.pb, rho, self._lqr(rho))

    def _interior(self, count) -> np.ndarray:
        return self.collocation_points(self.rng, count)

    def collocation_points(self, rng, count) -> np.ndarray:
        """Interior collocation points: uniform on ω's domain or on the widened box; on a
        ball, a fraction ``collocation.radial`` of them at a radius uniform on [0, R]
        (:meth:`codesign.domains.Ball.sample_radial`), so that the residual is sampled inside
        a ball of any dimension."""
        domain = self.pb.aug_domain if self.region is None else self.region
        radial = int(round(self.s.collocation.radial * count)) if isinstance(domain, Ball) else 0
        if radial == 0:
            return domain.sample(rng, count)
        X = np.vstack([domain.sample(rng, count - radial), domain.sample_radial(rng, radial)])
        return X[rng.permutation(count)]

    def load_network(self, net):
        self.net.load_state_dict({k: v.to(self.device, self.dtype) for k, v in net.state_dict().items()})
        self.refresh_riccati()
        self.target = _frozen_copy(self.net)
        self.policy_round = 1
        self.policy_epochs = 0  # a trained network needs no warm-up

    def _t(self, a):
        return self.torch.as_tensor(a, dtype=self.dtype, device=self.device)

    def value(self, net, rho, X, designs=None):
        """V̂ = network output (+ the Dirichlet data M for the bubble head)."""
        V = net(rho, X, designs)
        if net.output == "ball_bubble":
            V = V + self.tp.terminal_cost(X, rho.expand(X.shape[0], -1) if rho.ndim == 1 else rho)
        return V

    def _sample_rho(self, count):
        s = self.s
        base = self.rho.detach()
        scale = s.exploration.scale * (np.maximum(np.abs(base.cpu().numpy()), 1e-3) if s.exploration.relative else 1.0)
        if s.exploration.noise == "gaussian":
            eps = self.rng.standard_normal((count, self.pb.l)) * scale
        elif s.exploration.noise == "uniform":
            eps = self.rng.uniform(-1.0, 1.0, (count, self.pb.l)) * scale
        else:
            eps = np.zeros((count, self.pb.l))
        return self.torch.clamp(base + self._t(eps), self.lo, self.hi)

    def _policy_gradient(self, rho_i, X, designs=None):
        """∂ₓV of the frozen policy network (or of the LQR quadratic in round 0), (N, n)."""
        torch = self.torch
        with torch.no_grad():
            if self.policy_round == 0 and self.lqr is not None:
                return 2.0 * X[:, : self.pb.n] @ self._t(self.lqr)
            if self.policy_round == 0:
                return X.new_zeros(X.shape[0], self.pb.n)
        with torch.enable_grad():
            Xg = X.detach().requires_grad_(True)
            return torch.autograd.grad(self.value(self.target, rho_i, Xg, designs).sum(), Xg)[0][:, : self.pb.n]

    def _batch(self) -> Batch:
        """The interior batch of this epoch: the cached one, or fresh samples every ``resample_every`` epochs."""
        s = self.s
        stale = self._cache is None or self.epoch - self._cache.epoch >= s.collocation.resample_every
        uses_policy = self.formulation == "policy_iteration" or self.epoch < self.policy_epochs
        if not stale and uses_policy and self._cache.policy_round != self.policy_round:
            stale = True
        if not stale:
            return self._cache
        self.refresh_riccati(rtol=RICCATI_REFRESH_RTOL)  # the Riccati head follows ρ
        X = self._t(self._interior(s.collocation.n_interior))
        designs = None
        if self.net.output == "riccati":
            from .network import tile_designs

            designs = self._sample_rho(-(-s.collocation.n_interior // STATES_PER_DESIGN))
            rho_i = tile_designs(designs, s.collocation.n_interior)
        else:
            rho_i = self._sample_rho(s.collocation.n_interior)
        self._cache = self.batch_at(X, rho_i, designs, uses_policy)
        return self._cache

    def batch_at(self, X, rho_i, designs=None, uses_policy: bool = False) -> Batch:
        """The batch at the points X and designs ρ_i (with the frozen policy's control where
        ``uses_policy``; else the HJB itself)."""
        pb, tp = self.pb, self.tp
        f, g, L = tp.batch_data(X, rho_i, sparse_input=True)
        sigma = tp.diffusion(X, rho_i) if pb.is_stochastic and self.iso is None else None
        M = terminal_derivatives(self, X, rho_i, sigma) if self.net.output == "ball_bubble" else None
        u, u_max = None, tp.control_limit(rho_i)
        if uses_policy:
            u = tp.feedback(g, self._policy_gradient(rho_i, X, designs), u_max)
        return Batch(self.epoch, self.policy_round, X, rho_i, f, g, L, sigma, u, M, designs, u_max)

    def _hjb_residual(self, b: Batch):
        """F at the batch (:func:`.residual.batch_residual`)."""
        return batch_residual(self, b)

    # --------------------------------------------------------------- the two steps
    def theta_step(self, total):
        """One Adam step on θ (epoch ``self.epoch`` of ``total``); returns (L_HJB, L_bdry)."""
        torch, s = self.torch, self.s
        for group in self.opt.param_groups:
            group["lr"] = self.stop.rate(s.optimiser.lr, s.optimiser.lr_final, self.epoch, 0, total)
        b = self._batch()
        loss_h = self.hjb_loss(b)
        if self.net.meets_boundary_exactly:  # V(0) = 0, or V = M on the sphere
            loss_b = torch.zeros((), dtype=self.dtype, device=self.device)
        else:
            loss_b = self.boundary_loss(self._t(boundary_points(self.pb, self.rng, s.collocation.n_boundary)),
                                        self._sample_rho(s.collocation.n_boundary))
        loss = s.loss.mu_h * loss_h + s.loss.mu_b * loss_b
        params = list(self.net.parameters())
        grads = torch.autograd.grad(loss, params)
        if s.optimiser.grad_clip > 0:
            norm = float(torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads])))
            if self.grad_norm is None and math.isfinite(norm):
                self.grad_norm = norm
            limit = s.optimiser.grad_clip * self.grad_norm if self.grad_norm is not None else math.inf
            if norm > limit:
                grads = [g * (limit / norm) for g in grads]
            if math.isfinite(norm) and self.grad_norm is not None:
                # an exponential mean over about 100 steps of the clipped norms
                self.grad_norm = 0.99 * self.grad_norm + 0.01 * min(norm, limit)
        self.opt.zero_grad(set_to_none=True)
        for p, g in zip(params, grads):
            p.grad = g
        self.opt.step()
        return loss_h.item(), loss_b.item()

    def hjb_loss(self, b: Batch):
        """L_HJB at the batch: the mean of F², F weighted near a regulator's origin."""
        s, pb = self.s, self.pb
        F = self._hjb_residual(b)
        if isinstance(F, tuple):  # an estimated Laplacian: E[F1 F2] = F² for independent estimates
            loss = (F[0] * F[1]).mean()
            self._record_noise(float(((F[0] - F[1]) ** 2).mean().detach()) / 2, float(loss.detach()))
            return loss
        if pb.is_regulator and s.loss.origin_weight > 0:
            # Near the origin F = O(‖x‖²): without this weight the local behaviour of V̂
            # (its Hessian at 0, which every characteristic inherits) is barely fitted.
            xi = b.X[:, : pb.n] / self.net.x_scale[: pb.n]
            F = F / ((xi * xi).sum(1) + s.loss.origin_weight)
        return (F * F).mean()

    def _record_noise(self, variance: float, loss: float) -> None:
        """Fold one step's estimate variance and L_HJB into :attr:`estimate_noise`."""
        if self.estimate_noise is None:
            self.estimate_noise = [variance, loss]
        else:
            self.estimate_noise = [(1 - TRACK_WEIGHT) * m + TRACK_WEIGHT * v
                                   for m, v in zip(self.estimate_noise, (variance, loss))]

    def boundary_loss(self, Xb, rho_b):
        """L_bdry: the mean square of V̂ − M on ∂𝕏 (of V̂ at 0 for a regulator)."""
        Vb = self.net(rho_b, Xb)
        target = self.tp.terminal_cost(Xb, rho_b) if not self.pb.is_regulator else self.torch.zeros_like(Vb)
        return ((Vb - target) ** 2).mean()

    def track(self, loss_h: float) -> None:
        """Record this epoch's L_HJB in its exponential mean and that mean's lowest value so far."""
        m = loss_h if self.loss_mean is None else (1 - TRACK_WEIGHT) * self.loss_mean + TRACK_WEIGHT * loss_h
        self.loss_mean = m
        self.loss_best = m if self.loss_best is None else min(self.loss_best, m)

    def tracking_factor(self) -> float:
        """The fraction of ρ's speed limit in force: 1 while the mean L_HJB is within ``rho_track``
        times its best, falling as 1/L beyond (ρ moves only as fast as V̂ keeps up with it)."""
        k = self.s.design.track
        if k <= 0 or not self.loss_mean:  # off, or no epoch recorded yet (both are set together)
            return 1.0
        return min(1.0, k * self.loss_best / self.loss_mean)

    def rho_loss(self, rho, X, h):
        pb = self.pb
        V = self.value(self.net, rho, X)
        return pb.w_p * self.tp.design_cost(rho) + pb.w_c * (h * V).sum() / h.sum()

    def rho_step(self, total):
        """One Adam step on ρ (Algorithm 1); returns L_r."""
        torch, s, pb = self.torch, self.s, self.pb
        warm = min(s.design.warmup, total - 1)
        for group in self.rho_opt.param_groups:
            group["lr"] = self.stop.rate(s.design.lr, s.design.lr_final, self.epoch, warm, total)
        Xn = pb.sample(self.rng, s.exploration.n_rho)
        X, h = self._t(Xn), self._t(pb.weight_density(Xn))
        Lr = self.rho_loss(self.rho, X, h)
        (grad,) = torch.autograd.grad(Lr, [self.rho])
        self.rho_opt.zero_grad(set_to_none=True)
        self.rho.grad = grad
        before = self.rho.detach().clone()
        self.rho_opt.step()
        with torch.no_grad():
            if s.design.relative:  # Adam's step is about lr per component: make it lr·|ρ_i|
                self.rho.copy_(before + (self.rho - before) * torch.maximum(before.abs(), self.rho_floor))
            if s.design.max_step > 0:
                width = s.exploration.scale * (before.abs().clamp_min(1e-3) if s.exploration.relative else 1.0)
                # a speed limit per epoch of training, lowered while V̂ lags behind ρ
                cap = s.design.max_step * width * s.design.update_every * self.tracking_factor()
                self.rho.copy_(before + torch.clamp(self.rho - before, -cap, cap))
            self.rho.copy_(torch.clamp(self.rho, self.lo, self.hi))
        return Lr.item()


def _frozen_copy(net):
    target = copy.deepcopy(net)
    for p in target.parameters():
        p.requires_grad_(False)
    return target
