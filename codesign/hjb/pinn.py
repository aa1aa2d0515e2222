"""PINN inner solver and the paper's simultaneous Algorithm 1.

The network V̂(ρ, x; θ) (:class:`~codesign.hjb.network.ValueNetwork`) is trained on

    L_PINN = μ_h L_HJB + μ_b L_bdry                                  (paper eqs. (13)–(15))

with interior samples (ρ_i, x_i), ρ_i = ρ + ε_i, and boundary samples on ∂𝕏 (Dirichlet
data M) or at x = 0 (regulators, V(ρ, 0) = 0). Every ρ-dependent term is evaluated at
each sample's own ρ_i.

Two formulations of L_HJB (``formulation=auto`` picks the first for regulators and
deterministic problems, the second for stochastic exit-time problems):

* ``policy_iteration``: the residual of the *generalised* HJB of a fixed policy,

      F = ½ tr(σσᵀ ∂²V̂) + (f + g u)ᵀ ∂V̂ + L̂ + uᵀRu − γ V̂,   u = −½ R⁻¹ gᵀ ∂V̂_target,

  with V̂_target a frozen copy of the network refreshed every ``policy_update_every``
  epochs and the first policy the LQR of the linearisation at 0: Beard's successive
  approximation carried into the PINN (cf. Meng et al., ICML 2024). Each stage is a
  linear PDE whose solution is the cost of a stabilising policy, so training cannot
  settle on a spurious solution of the nonlinear HJB.
* ``residual``: the paper's HJB residual with the minimising control substituted
  (eq. (14)), F = ½ tr(σσᵀ ∂²V̂) + fᵀ∂V̂ − ¼ ∂V̂ᵀ g R⁻¹ gᵀ ∂V̂ + L̂ − γ V̂. The regulator HJB
  with only V(ρ, 0) = 0 has spurious solutions that this residual reaches with a small
  loss, more so while ρ moves (shared/REFERENCES.md §3b; measured here in Algorithm 1 on
  the planar problem: ∫V̂ 14–30% low depending on the ρ-step settings, against under 1%
  with policy iteration; benchmarks/results/pinn_planar.md). With Dirichlet data on ∂𝕏
  and a non-degenerate diffusion the HJB has one solution, and there this residual is
  the better choice: the policy of a frozen copy lags a moving ρ, and on the stochastic
  LQR at d = 20 Algorithm 1 with policy iteration stopped at ρ = 2.78 (closed form
  3.2535; V̂ 4%, its control 34% off) where the residual reaches 3.239 (V̂ 0.05%).

For regulators the default output is the quadratic head V̂ = s‖A_θ(ρ, x) ξ‖²
(:class:`~codesign.hjb.network.ValueNetwork`): V̂ ≥ 0, V̂(0) = 0 and ∂V̂(0) = 0 hold
exactly, so no origin penalty is needed. Near the origin the residual is O(‖x‖²) and
would hardly constrain the local behaviour that every characteristic inherits, so it
is divided by ‖ξ‖² + ``origin_weight``. The paper's network (softplus output with an
origin penalty) is ``output=softplus, origin_weight=0, formulation=residual``.

The diffusion term is computed exactly by a forward pass of first and second
directional derivatives (no loop of backward passes, no double backward).

Algorithm 1 (:meth:`PINNSolver.solve_simultaneous`): each epoch one Adam step on θ;
every ``rho_update_every`` epochs one Adam step on ρ for L_r = w_p J_p(ρ) + w_c mean V̂(ρ, x_k),
x_k ~ ω (paper eq. (17)). The two gradients are taken with ``torch.autograd.grad`` on
their own variables, so neither leaks into the other's step, and ρ is projected onto
its bounds after every step.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import functools
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from ..domains import Ball
from ..errors import SolverNotApplicableError, UsageError
from ..interrupts import interrupts_handled_by
from ..problem import Problem
from ..progress import ProgressBar
from .base import HJBSolution, HJBSolver, ValueFunction, hjb_residual, residual_samples

__all__ = ["PINNSolver", "PINNValue"]

#: ``laplacian=auto`` switches to the Hutchinson estimator above this state dimension ...
HUTCHINSON_ABOVE = 20
#: ... or, where the fused kernel runs the exact pass, above this one (measured at
#: N = 1000, 2 threads: the fused exact step 16.6 ms against Hutchinson's 28.5 at d = 50,
#: 38 against 47 at d = 100).
FUSED_EXACT_UP_TO = 100
#: A warm-started inner solve whose RMS HJB residual ends above this multiple of its warm
#: start's is solved again from a fresh network.
WARM_RESIDUAL_FACTOR = 3.0
#: ``compile=auto`` compiles the exact derivative pass in runs of at least this many epochs.
COMPILE_MIN_EPOCHS = 8000


class PINNValue(ValueFunction):
    """A trained network at a fixed design, evaluated in float64 on the CPU."""

    def __init__(self, net, rho, config: dict, problem: Optional[Problem] = None):
        import torch

        self.net = copy.deepcopy(net).to(device="cpu", dtype=torch.float64).eval()
        for p in self.net.parameters():
            p.requires_grad_(False)
        self.rho = torch.as_tensor(np.asarray(rho, float))
        self.config = dict(config)
        self.n_in = self.net.n_in
        self._M = None
        if self.net.output == "ball_bubble":
            if problem is None:
                raise ValueError("a ball_bubble network needs its problem (for the Dirichlet data M)")
            self._M = problem.torch(dtype=torch.float64).terminal_cost

    def _x(self, X):
        import torch
        return torch.as_tensor(np.atleast_2d(np.asarray(X, float)))

    def torch_value(self, rho, x):
        """V̂(ρ, x) as a differentiable torch expression (float64)."""
        V = self.net(rho, x)
        if self._M is not None:
            V = V + self._M(x, rho.expand(x.shape[0], -1) if rho.ndim == 1 else rho)
        return V

    def value(self, X):
        import torch
        with torch.no_grad():
            return self.torch_value(self.rho, self._x(X)).numpy()

    def gradient(self, X):
        import torch
        x = self._x(X).requires_grad_(True)
        with torch.enable_grad():
            return torch.autograd.grad(self.torch_value(self.rho, x).sum(), x)[0].numpy()

    def hessian(self, X):
        import torch
        x = self._x(X).requires_grad_(True)
        with torch.enable_grad():
            g = torch.autograd.grad(self.torch_value(self.rho, x).sum(), x, create_graph=True)[0]
            rows = [torch.autograd.grad(g[:, i].sum(), x, retain_graph=True)[0] for i in range(self.n_in)]
        return torch.stack(rows, dim=1).detach().numpy()

    def to_dict(self):
        return {"kind": "pinn", "rho": self.rho.tolist(), "config": self.config, "network": self.net.config(),
                "weights_file": "model.pt"}

    def save(self, out_dir) -> None:
        """Write the trained network to ``out_dir/model.pt`` (atomically)."""
        import os
        from pathlib import Path

        import torch

        path = Path(out_dir) / "model.pt"
        tmp = path.with_name(".model.pt.tmp")
        torch.save({"network": self.net.config(), "state_dict": self.net.state_dict(),
                    "rho": self.rho.tolist(), "config": self.config}, tmp)
        os.replace(tmp, path)

    @classmethod
    def load(cls, path, problem: Optional[Problem] = None) -> "PINNValue":
        """Rebuild from ``model.pt``; a bubble-head network also needs its problem."""
        import torch

        from .network import ValueNetwork

        data = torch.load(path, map_location="cpu", weights_only=True)
        net = ValueNetwork.from_config(data["network"]).to(torch.float64)
        net.load_state_dict(data["state_dict"])
        return cls(net, data["rho"], data["config"], problem)


@dataclass(frozen=True)
class PINNSolver(HJBSolver):
    """Physics-informed network for the HJB equation, parametric in ρ.

    Parameters
    ----------
    hidden
        Hidden-layer widths (paper: three layers of 64 tanh units).
    output
        ``auto`` (``quadratic`` for regulators, ``softplus`` otherwise), ``softplus``
        (paper), ``linear`` or ``quadratic`` (see :class:`~codesign.hjb.network.ValueNetwork`:
        V(0) = 0 exactly, so no boundary loss is needed for regulators).
    formulation
        ``auto`` (default: ``residual`` for stochastic exit-time problems,
        ``policy_iteration`` otherwise), ``policy_iteration`` or ``residual`` (the paper's
        eqs. (13)–(15)).
    epochs
        Epochs of Algorithm 1 (simultaneous strategy).
    nested_epochs, nested_warm_epochs
        Epochs of an inner solve in the nested strategy from a fresh network, and from
        the previous design's network (warm start). A warm-started solve whose RMS HJB
        residual ends above ``WARM_RESIDUAL_FACTOR`` (3) times its warm start's is solved
        again from a fresh network (``nested_epochs``; its info records
        ``warm_start_retrained``).
    nested_tol
        Nested strategy: an inner solve also stops once the running mean of L_HJB (over
        about 50 epochs, after at least 100) falls below this (0: the epoch budget alone).
    policy_update_every
        Epochs between refreshes of the frozen policy network (policy iteration).
    policy_warmup
        With ``formulation=residual``: epochs of policy evaluation of the LQR control of
        the linearisation before the HJB residual takes over.
    origin_weight
        Regulators: the residual is divided by ‖ξ‖² + origin_weight (0 turns this off).
    lr, lr_final
        Adam learning rate of θ, decayed by a cosine schedule to ``lr_final``.
    n_interior, n_boundary
        Samples per epoch inside 𝕏 (N_h) and on the boundary (N_b).
    resample_every
        Epochs for which an interior batch, with its ρ_i, f, g, L̂ and policy, is reused.
    mu_h, mu_b
        Loss weights.
    grad_clip
        θ's gradient norm is clipped to ``grad_clip`` times its running mean (an
        exponential average of the clipped norms; 0: no clipping), so that one bad batch
        cannot throw the network into a poor basin. Without it, on the stochastic LQR
        at d = 100, L_HJB jumped from 4e-3 to 20 at epoch 4300 and never recovered
        (the control ended 150% off).
    rho_lr, rho_lr_final, rho_lr_relative
        Adam learning rate of ρ, cosine-decayed. With ``rho_lr_relative`` (default) it is
        relative, each component's step being scaled by |ρ_i| (floored at 1% of the
        half-width of its bounds, so that ρ_i can cross 0), so that
        one default suits designs of any size, as with ``noise_relative``. The default
        is large enough that the speed limit ``rho_max_step`` sets the pace for most of
        the run: with an absolute 2e-3 (the earlier default) ρ could not travel from 1 to
        the stochastic LQR's ρ* = 7.40 at d = 100 in 10000 epochs (at most 5.85), and with
        a relative 1e-3 it reached 5.00 of 5.35 at d = 50.
    rho_beta2
        The second-moment decay of ρ's Adam. Adam's step is lr·m/√v: with PyTorch's
        0.999, v remembers the gradient of the last ~1000 steps, and on a long approach to
        a flat optimum the step fell far below the speed limit while the gradient was
        still clear. On the stochastic LQR at d = 100 (R = 8), ρ rose at the limit from 1
        to 5.2, then slowed to a crawl and stopped at 7.12 of ρ* = 7.40 (−3.7%); the same
        Adam driven by the closed-form dJ/dρ ends at 7.118, so the network's gradient was
        not at fault. With 0.99 (a ~100-step memory) the closed-form simulation reaches
        ρ* at d = 5 … 100 (and with white gradient noise of 1, 13 times |dJ/dρ| at ρ = 7.1,
        it ends 1.9% short on average at d = 100, against 5.1% with 0.999).
    rho_update_every
        N_up: epochs between ρ steps.
    rho_warmup
        Epochs of θ training before the first ρ step, so that ρ does not follow the
        gradient of an untrained network.
    rho_max_step
        Each ρ step is clipped to rho_max_step · N_up times the exploration width σ_n (a
        speed limit per epoch of training), so that ρ cannot outrun the network's
        training window (0: no clipping). Without it, on
        the stochastic LQR with d = 10, ρ ran from 1 to 2.2 in 1000 epochs, the network
        lost track (L_HJB rose from 9e-3 to 2) and ρ stalled at 2.35 instead of 3.09;
        with 0.002 it reached 3.0859.
    n_rho
        N_r: samples of ω in the ρ loss.
    noise, noise_scale, noise_relative
        Exploration noise on ρ: ``gaussian`` (standard deviation σ_n), ``uniform``
        (on [−a, a]) or ``none``. With ``noise_relative`` σ_n (or a) is
        ``noise_scale·|ρ|`` per component, so one default suits designs of any size; the
        network learns ∂V̂/∂ρ from this spread, and 15% gives ∂∫V̂/∂ρ to about 1% on the
        planar problem (σ_n = 0.1 absolute, as in the paper, biases it by about 10%).
    laplacian
        The diffusion term ½ tr(σσᵀ∂²V̂): ``exact`` (a forward pass carrying first and
        second derivatives along the n coordinate directions, or the columns of σ),
        ``hutchinson`` (∂V̂ by reverse mode, and the trace by Rademacher probes σv in two
        independent groups of ``probes``, so that the product of the two residual estimates
        is unbiased for the squared residual), or ``auto`` (exact up to n = 20, and up to
        n = 100 where the fused kernel runs it: see ``fused``).
    probes
        Hutchinson probes per group.
    dtype, device
        ``float32`` or ``float64``; ``cpu`` or ``cuda``.
    seed
        Seeds the initialisation and every sample.
    threads
        torch threads (0: leave torch's setting).
    compile
        ``auto``, ``on`` or ``off`` (True and False mean on and off): run the exact
        derivative pass through ``torch.compile`` (fused C++ or Triton kernels). The first
        epoch then pays the compile time, and every new trainer, so every inner solve of a
        nested run, pays it again. Measured on a 2-core CPU at N = 1000 (one θ step, eager
        → compiled): d = 2 5.6 → 3.7 ms, d = 10 12–15 → 7.0 ms, d = 20 21.9 → 15.4 ms, for
        a compile time of 3–11 s once inductor's on-disk cache holds some of the kernels
        (29 s with the cache empty, on a fresh machine). ``auto`` therefore compiles only where that pays off: on the CPU, for a
        stochastic problem whose diffusion term takes the exact pass, in a run of at least
        ``COMPILE_MIN_EPOCHS`` (8000) epochs, which is Algorithm 1 with the default 10000
        epochs but not the nested inner solves. ``benchmarks/laplacian.py`` measures the
        compiled step against the eager one. If compiling fails (no C++ compiler, an
        unsupported platform), training goes on uncompiled with a warning. Where the
        fused kernel (``fused``) runs the pass, ``auto`` does not compile.
    fused
        ``auto``, ``on`` or ``off``: run the exact pass with shared directions (the
        coordinate axes, for an isotropic σ) on the CPU through the hand-written kernel of
        :mod:`codesign.hjb.fused` (the batch in cache-sized blocks, one per thread, and the
        backward in θ written out), which the first trainer builds with the system's C++
        compiler in about 2 s and caches. Measured against the compiled tensor pass in
        ``benchmarks/laplacian.py``. ``auto`` uses it where it applies and builds; ``on``
        raises if it cannot be built; where it does not apply (per-point directions, a
        GPU, the Hutchinson estimator) the tensor pass runs.
    history_stride
        Epochs between history records.
    reference
        A solver name (``galerkin``, ``lqr``, ``trajopt``) to compare V̂ and its control with
        at the final ρ, for problems without an exact value: ``value_rel_l2_difference``
        and ``control_rel_l2_difference`` on samples of ω (trajopt: at its initial states,
        values only). Empty: none.
    checkpoint_every
        Epochs between checkpoints, when the run is given a checkpoint file (the CLI
        writes ``checkpoint.pt`` in the result folder). An interrupt writes one too.
    progress
        ``auto`` (a progress bar when stderr is a terminal), ``on`` or ``off``.
    verbose
        Show the progress bar even when stderr is not a terminal.
    """

    hidden: tuple[int, ...] = (64, 64, 64)
    output: str = "auto"
    formulation: str = "auto"
    epochs: int = 10000
    nested_epochs: int = 4000
    nested_warm_epochs: int = 1000
    nested_tol: float = 0.0
    policy_update_every: int = 1000
    policy_warmup: int = 0
    lr: float = 3e-3
    lr_final: float = 1e-4
    n_interior: int = 1000
    resample_every: int = 4
    n_boundary: int = 100
    origin_weight: float = 0.05
    mu_h: float = 1.0
    mu_b: float = 1.0
    grad_clip: float = 5.0
    rho_lr: float = 5e-3
    rho_lr_final: float = 5e-5
    rho_lr_relative: bool = True
    rho_beta2: float = 0.99
    rho_update_every: int = 1
    rho_warmup: int = 1000
    rho_max_step: float = 0.002
    n_rho: int = 256
    noise: str = "gaussian"
    noise_scale: float = 0.15
    noise_relative: bool = True
    laplacian: str = "auto"
    probes: int = 8
    dtype: str = "float32"
    device: str = "cpu"
    seed: int = 0
    threads: int = 0
    compile: str = "auto"
    fused: str = "auto"
    history_stride: int = 100
    reference: str = ""
    checkpoint_every: int = 500
    progress: str = "auto"
    verbose: bool = False

    name = "pinn"
    #: Nested runs keep a journal of inner solves and can be resumed.
    checkpointed_nested = True

    def save_journalled(self, sol: HJBSolution, folder) -> None:
        """Save an inner solution's network for the nested journal."""
        Path(folder).mkdir(parents=True, exist_ok=True)
        sol.value_function.save(folder)

    def load_journalled(self, folder, problem: Problem) -> "PINNValue":
        return PINNValue.load(Path(folder) / "model.pt", problem)

    def nested_ipopt_options(self) -> dict:
        """A trained network's dJ/dρ is noisy at about the 1e-2 level: stop IPOPT there."""
        return {"tol": 1e-3, "acceptable_tol": 2e-2, "acceptable_iter": 2, "max_iter": 25}

    # ------------------------------------------------------------------ checks
    def check_applicable(self, problem: Problem) -> None:
        bad = SolverNotApplicableError
        if self.formulation not in ("auto", "residual", "policy_iteration"):
            raise bad(f"pinn: formulation must be auto, residual or policy_iteration, got {self.formulation!r}")
        if self.output not in ("auto", "softplus", "linear", "quadratic", "ball_bubble"):
            raise bad(f"pinn: output must be auto, softplus, linear, quadratic or ball_bubble, got {self.output!r}")
        if self.output == "ball_bubble" and (problem.is_regulator or not isinstance(problem.domain, Ball)):
            raise bad("pinn: the ball_bubble output is for exit-time problems on a ball")
        if self.output == "quadratic" and not problem.is_regulator:
            raise bad("pinn: the quadratic output is for regulators (V(0) = 0); use softplus or linear")
        if self.noise not in ("gaussian", "uniform", "none"):
            raise bad(f"pinn: noise must be gaussian, uniform or none, got {self.noise!r}")
        if self.laplacian not in ("auto", "exact", "hutchinson"):
            raise bad(f"pinn: laplacian must be auto, exact or hutchinson, got {self.laplacian!r}")
        if _compile_mode(self.compile) is None:
            raise bad(f"pinn: compile must be auto, on or off, got {self.compile!r}")
        if _compile_mode(self.fused) is None:
            raise bad(f"pinn: fused must be auto, on or off, got {self.fused!r}")
        if int(self.probes) < 1:
            raise bad(f"pinn: probes must be ≥ 1, got {self.probes!r}")
        if self.progress not in ("auto", "on", "off"):
            raise bad(f"pinn: progress must be auto, on or off, got {self.progress!r}")
        if self.dtype not in ("float32", "float64"):
            raise bad(f"pinn: dtype must be float32 or float64, got {self.dtype!r}")
        if not self.hidden or any(int(h) < 1 for h in self.hidden):
            raise bad(f"pinn: hidden must be positive widths, got {self.hidden!r}")
        for name in ("epochs", "nested_epochs", "nested_warm_epochs", "policy_update_every", "n_interior", "n_boundary", "n_rho",
                     "resample_every",
                     "rho_update_every", "history_stride", "checkpoint_every"):
            if int(getattr(self, name)) < 1:
                raise bad(f"pinn: {name} must be ≥ 1, got {getattr(self, name)!r}")
        if not self.nested_tol >= 0:
            raise bad(f"pinn: nested_tol must be ≥ 0, got {self.nested_tol!r}")
        if not self.grad_clip >= 0:
            raise bad(f"pinn: grad_clip must be ≥ 0 (0: no clipping), got {self.grad_clip!r}")
        if not (self.lr > 0 and self.rho_lr > 0 and self.noise_scale >= 0):
            raise bad("pinn: learning rates must be positive and noise_scale ≥ 0")
        if not 0 <= self.rho_beta2 < 1:
            raise bad(f"pinn: rho_beta2 must be in [0, 1) (Adam's second-moment decay), got {self.rho_beta2!r}")
        self._torch_device()

    def resolved_formulation(self, problem: Problem) -> str:
        """The formulation ``auto`` stands for on this problem."""
        if self.formulation != "auto":
            return self.formulation
        return "residual" if problem.is_stochastic and not problem.is_regulator else "policy_iteration"

    def _torch_device(self):
        import torch

        dev = str(self.device)
        if dev.startswith("cuda"):
            if not torch.cuda.is_available():
                raise SolverNotApplicableError(
                    f"pinn: device {dev!r} was asked for, but torch sees no CUDA device on this machine "
                    "(torch.cuda.is_available() is False); use --option device=cpu")
        elif dev != "cpu":
            raise SolverNotApplicableError(f"pinn: device must be cpu or cuda[:N], got {dev!r}")
        return torch.device(dev)

    # ------------------------------------------------------------------ interface
    def solve(self, problem: Problem, rho, warm_start: Optional[HJBSolution] = None) -> HJBSolution:
        """Train V̂ around the fixed design ρ (``nested_epochs`` epochs) and report ∫ωV̂."""
        self.check_applicable(problem)
        rho = problem.check_rho(rho)
        warm = warm_start is not None and isinstance(warm_start.value_function, PINNValue)
        t0 = time.perf_counter()
        net = warm_start.value_function.net if warm else None
        sol = self._train_at(problem, rho, self.nested_warm_epochs if warm else self.nested_epochs, net, t0)
        if (warm and sol.success and np.isfinite(warm_start.residual)
                and not sol.residual <= WARM_RESIDUAL_FACTOR * warm_start.residual):
            # The short warm-started run did not carry the network to the new design. IPOPT's
            # trial steps can be long: planar's first goes from ρ = 1 to 6.2, where 1000 warm
            # epochs left an RMS residual of 3.3 against 0.015 at ρ = 1, and ∫ωV̂ 11% off.
            # Training that network on for 4000 epochs still ended 25% off (residual 0.10);
            # a fresh network's solve is within 0.2% (residual 0.0045), so solve afresh.
            first = sol
            sol = self._train_at(problem, rho, self.nested_epochs, None, t0)
            sol = dataclasses.replace(sol, nit=first.nit + sol.nit, info={
                **sol.info, "warm_start_retrained": {"epochs": first.nit, "residual": first.residual}})
        return sol

    def _train_at(self, problem, rho, epochs, net, t0) -> HJBSolution:
        """Train at the fixed design ρ for ``epochs`` epochs, from ``net`` if given."""
        tr = _Trainer(self, problem, rho, epochs=epochs)
        if net is not None:
            tr.load_network(net)
        try:
            tr.run(epochs, update_rho=False)
            if tr.interrupted:
                raise KeyboardInterrupt
        except _Diverged as e:
            return HJBSolution(problem, rho, float("nan"), np.full(problem.l, np.nan), None, float("nan"),
                               False, "diverged", str(e), False, self.name, nit=e.epoch)
        return tr.solution(time.perf_counter() - t0, rho=rho)

    def solve_simultaneous(self, problem: Problem, rho0, checkpoint=None, resume: bool = False, **_):
        """Algorithm 1 of the paper: θ and ρ updated together.

        Parameters
        ----------
        problem, rho0
            The problem and the start design.
        checkpoint
            A file for the training state, written every ``checkpoint_every`` epochs, on
            an interrupt and at the end (atomically). None: no checkpoints.
        resume
            Continue from ``checkpoint`` when it exists. The run then ends exactly where
            the uninterrupted run with the same options and seed would have ended.
        """
        from ..outer.result import CoDesignResult

        self.check_applicable(problem)
        rho0 = problem.check_rho(rho0)
        t0 = time.perf_counter()
        tr = _Trainer(self, problem, rho0, epochs=self.epochs)
        start = 0
        if resume:
            if checkpoint is None:
                raise UsageError("resume needs a checkpoint file")
            if Path(checkpoint).is_file():
                start = tr.load_checkpoint(checkpoint, rho0)
        tr.checkpoint = None if checkpoint is None else Path(checkpoint)
        try:
            tr.run(self.epochs, update_rho=True, start=start)
        except _Diverged as e:
            rho = tr.rho.detach().cpu().numpy().astype(float)
            kept = f"; the last good checkpoint ({tr.checkpoint_epoch} epochs) is kept in {tr.checkpoint}" \
                if tr.checkpoint_epoch else ""
            return CoDesignResult(
                rho=rho, fun=float("nan"), integral_V=float("nan"), design_cost=problem.evaluate_design_cost(rho),
                jac=np.full(problem.l, np.nan), success=False, status="diverged",
                message=f"Algorithm 1: {e}; lower lr or rho_lr{kept}", nit=e.epoch, nfev=e.epoch,
                strategy="simultaneous", solver=self.name, history=tuple(tr.history),
                wall_time=tr.elapsed_before + time.perf_counter() - t0, solution=None)
        wall = tr.elapsed_before + time.perf_counter() - t0
        sol = tr.solution(wall)
        ok = sol.success and not tr.interrupted
        done = tr.epoch + 1
        message = f"Algorithm 1 ({tr.formulation}): {done} epochs, N_up = {self.rho_update_every}"
        if start:
            message += f", resumed at epoch {start}"
        if tr.interrupted:
            message = f"interrupted after {done} of {self.epochs} epochs; " + message
            if tr.checkpoint is not None:
                message += f"; continue with --resume (checkpoint {tr.checkpoint})"
        return CoDesignResult(
            rho=sol.rho, fun=sol.J if sol.success else float("nan"), integral_V=sol.integral_V,
            design_cost=problem.evaluate_design_cost(sol.rho),
            jac=sol.grad_J if sol.success else np.full(problem.l, np.nan),
            success=ok, status="interrupted" if tr.interrupted else ("success" if ok else sol.status),
            message=message, nit=done, nfev=done, strategy="simultaneous", solver=self.name,
            history=tuple(tr.history), wall_time=wall, solution=sol,
            extra={**{k: v for k, v in sol.info.items()
                      if k.endswith(("_error", "_difference")) or k in ("reference", "laplacian", "compiled")},
                   "resumed_at_epoch": start},
        )

    def fingerprint(self, problem: Problem, rho0) -> dict:
        """What a checkpoint must match to be resumed: every option that changes the
        numbers, and the problem's functions at fixed points."""
        skip = {"verbose", "progress", "threads", "checkpoint_every", "history_stride", "reference"}
        opts = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in skip}
        opts["hidden"] = [int(h) for h in self.hidden]
        X = problem.sample(np.random.default_rng(7), 4)
        names = ["drift", "input_matrix", "state_cost"] + (["diffusion"] if problem.is_stochastic else []) + \
            ([] if problem.is_regulator else ["terminal_cost"])
        probe = [problem.evaluate(k, X, rho0).ravel().tolist() for k in names]
        return {"options": opts, "problem": problem.name, "n": problem.n, "l": problem.l, "n_aug": problem.n_aug,
                "rho0": [float(v) for v in rho0], "R": np.asarray(problem.control_weight, float).tolist(),
                "discount": float(problem.discount), "probe": probe}


class _Trainer:
    """All the state of one training run: network, policy copy, optimisers, ρ, samples."""

    def __init__(self, solver: PINNSolver, problem: Problem, rho0: np.ndarray, epochs: int = 0):
        import torch

        self.torch = torch
        self.s, self.pb = solver, problem
        self.formulation = solver.resolved_formulation(problem)
        if solver.threads:
            torch.set_num_threads(int(solver.threads))
        self.dtype = torch.float32 if solver.dtype == "float32" else torch.float64
        self.device = solver._torch_device()
        self.tp = problem.torch(dtype=self.dtype, device=self.device)
        self.rng = np.random.default_rng(solver.seed)
        self.torch_gen = torch.Generator(device="cpu").manual_seed(int(solver.seed) + 7919)  # Hutchinson probes
        n, na = problem.n, problem.n_aug
        dom = problem.aug_domain
        if hasattr(dom, "lower"):
            lo, hi = np.array(dom.lower), np.array(dom.upper)
            xc, xs = 0.5 * (lo + hi), 0.5 * (hi - lo)
        else:
            xc, xs = np.array(dom.center), np.full(na, dom.radius)
        # ρ̃ = (ρ − ρ0)/s with s ≈ |ρ0|: over the bounds (often a decade) the explored
        # window would be a sliver of the input, and the tanh network's smoothness would
        # flatten ∂V̂/∂ρ, which is what drives ρ.
        half = 0.5 * (problem.rho_upper - problem.rho_lower)
        rc = np.asarray(rho0, float)
        rs = np.minimum(half, np.maximum(np.abs(rc), 0.1 * half))
        self.lqr = self._lqr(rho0)
        scale = 1.0
        if self.lqr is not None:
            Xs = problem.sample(np.random.default_rng(0), 512)[:, :n]
            scale = float(np.mean(np.abs(np.einsum("ni,ij,nj->n", Xs, self.lqr, Xs)))) or 1.0
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(solver.seed)
            self.net = _network(problem, solver, xc, xs, rc, rs, scale).to(self.device, self.dtype)
        self.target = _frozen_copy(self.net)
        self.opt = _adam(self.net.parameters(), solver.lr, self.device)
        self.rho = torch.tensor(rho0, dtype=self.dtype, device=self.device, requires_grad=True)
        self.rho_opt = torch.optim.Adam([self.rho], lr=solver.rho_lr, betas=(0.9, solver.rho_beta2))
        self.lo = torch.as_tensor(problem.rho_lower, dtype=self.dtype, device=self.device)
        # the relative ρ step's floor near ρ_i = 0: 1% of the half-width of the bounds
        self.rho_floor = self._t(np.where(np.isfinite(half), np.maximum(0.01 * half, 1e-3), 1e-3))
        self.hi = torch.as_tensor(problem.rho_upper, dtype=self.dtype, device=self.device)
        self.eye = torch.eye(na, dtype=self.dtype, device=self.device)[:n]
        self.R = self.tp.R
        self.R_inv = self.tp.R_inv
        self.iso = _isotropic_diffusion(problem)
        fusable = self._fusable()
        limit = FUSED_EXACT_UP_TO if fusable else HUTCHINSON_ABOVE
        self.hutchinson = problem.is_stochastic and (
            solver.laplacian == "hutchinson" or (solver.laplacian == "auto" and problem.n > limit))
        self.fused = fusable and not self.hutchinson
        self.net.fused = self.fused
        # compiled: the derivative pass as one compiled graph (compiling the whole residual
        # measured no faster: 9.6 against 8.4 ms per step at d = 10, N = 1000)
        self.compiled = self._use_compile(epochs)
        self._derivatives = _Compiled(self.net.derivatives) if self.compiled else self.net.derivatives
        self.M_depends_on_x = problem.terminal_cost is not None and bool(
            __import__("casadi").depends_on(problem.symbolic.M, problem.symbolic.x))
        self.epoch = 0
        self.policy_round = 0
        self.policy_epochs = solver.policy_warmup
        self._cache = None
        self.grad_norm: Optional[float] = None  # running mean of θ's gradient norm (grad_clip)
        self.history: list[dict] = []
        self.last = {}
        self.Lr = float("nan")
        self.interrupted = False
        self.checkpoint: Optional[Path] = None
        self.checkpoint_epoch = 0
        self.elapsed_before = 0.0
        self._stop_requested = False
        self._done_saved = False
        self._t_run = time.perf_counter()
        self.rho0 = np.array(rho0, float)

    # --------------------------------------------------------------- helpers
    def _lqr(self, rho):
        """P of the LQR of the linearisation at 0 (at the mid-point of Φ), or None."""
        import scipy.linalg as sla

        pb = self.pb
        d = pb.linear_quadratic_data(rho, [0.5 * (u.low + u.high) for u in pb.uncertain])
        try:
            P = sla.solve_continuous_are(d.A - 0.5 * pb.discount * np.eye(pb.n), d.B,
                                         d.Q + 1e-12 * np.eye(pb.n), pb.control_weight)
        except (np.linalg.LinAlgError, ValueError):
            return None
        return 0.5 * (P + P.T) if np.all(np.isfinite(P)) else None

    def load_network(self, net):
        self.net.load_state_dict({k: v.to(self.device, self.dtype) for k, v in net.state_dict().items()})
        self.target = _frozen_copy(self.net)
        self.policy_round = 1
        self.policy_epochs = 0  # a trained network needs no warm-up

    def _t(self, a):
        return self.torch.as_tensor(a, dtype=self.dtype, device=self.device)

    def value(self, net, rho, X):
        """V̂ = network output (+ the Dirichlet data M for the bubble head)."""
        V = net(rho, X)
        if net.output == "ball_bubble":
            V = V + self.tp.terminal_cost(X, rho.expand(X.shape[0], -1) if rho.ndim == 1 else rho)
        return V

    def _terminal_derivatives(self, X, rho_i, sigma):
        """M, its derivatives along the residual's directions and its weighted second derivatives
        (the bubble head's V̂ = M + C), detached: they do not depend on θ."""
        torch, pb = self.torch, self.pb
        n = pb.n
        if not self.M_depends_on_x:
            M = self.tp.terminal_cost(X, rho_i)
            return M, X.new_zeros(X.shape[0], n), X.new_zeros(X.shape[0])
        with torch.enable_grad():
            Xg = X.detach().requires_grad_(True)
            M = self.tp.terminal_cost(Xg, rho_i)
            gM = torch.autograd.grad(M.sum(), Xg, create_graph=True)[0]
            H = torch.stack([torch.autograd.grad(gM[:, i].sum(), Xg, retain_graph=True)[0] for i in range(n)], 1)
        H = H[:, :n, :n].detach()
        if not pb.is_stochastic:
            lap = X.new_zeros(X.shape[0])
        elif self.iso is not None:
            lap = self.iso * torch.einsum("nii->n", H)
        else:
            s = sigma[:, :n]
            lap = torch.einsum("niw,nij,njw->n", s, H, s)
        return M.detach(), gM[:, :n].detach(), lap

    def _sample_rho(self, count):
        s = self.s
        base = self.rho.detach()
        scale = s.noise_scale * (np.maximum(np.abs(base.cpu().numpy()), 1e-3) if s.noise_relative else 1.0)
        if s.noise == "gaussian":
            eps = self.rng.standard_normal((count, self.pb.l)) * scale
        elif s.noise == "uniform":
            eps = self.rng.uniform(-1.0, 1.0, (count, self.pb.l)) * scale
        else:
            eps = np.zeros((count, self.pb.l))
        return self.torch.clamp(base + self._t(eps), self.lo, self.hi)

    def _boundary_points(self, count):
        pb = self.pb
        if pb.is_regulator:
            X = np.zeros((count, pb.n_aug))
            if pb.p:
                X[:, pb.n:] = pb.sample(self.rng, count)[:, pb.n:]
            return X
        Xb = pb.domain.sample_boundary(self.rng, count)
        if pb.p:
            Xb = np.hstack([Xb, pb.sample(self.rng, count)[:, pb.n:]])
        return Xb

    def _policy_gradient(self, rho_i, X):
        """∂ₓV of the frozen policy network (or of the LQR quadratic in round 0), (N, n)."""
        torch = self.torch
        with torch.no_grad():
            if self.policy_round == 0 and self.lqr is not None:
                return 2.0 * X[:, : self.pb.n] @ self._t(self.lqr)
            if self.policy_round == 0:
                return X.new_zeros(X.shape[0], self.pb.n)
        with torch.enable_grad():
            Xg = X.detach().requires_grad_(True)
            return torch.autograd.grad(self.value(self.target, rho_i, Xg).sum(), Xg)[0][:, : self.pb.n]

    def _batch(self):
        """Interior samples with everything about them that θ does not change, reused for
        ``resample_every`` epochs: ρ_i, f, g, L̂, σ and (policy iteration) the policy."""
        torch, pb, tp, s = self.torch, self.pb, self.tp, self.s
        stale = self._cache is None or self.epoch - self._cache["epoch"] >= s.resample_every
        uses_policy = self.formulation == "policy_iteration" or self.epoch < self.policy_epochs
        if not stale and uses_policy and self._cache["policy_round"] != self.policy_round:
            stale = True
        if not stale:
            return self._cache
        X = self._t(pb.sample(self.rng, s.n_interior))
        rho_i = self._sample_rho(s.n_interior)
        f, g, L = tp.drift_input_cost(X, rho_i)
        batch = {"epoch": self.epoch, "policy_round": self.policy_round, "X": X, "rho": rho_i,
                 "f": f, "g": g, "L": L, "sigma": None, "u": None}
        if pb.is_stochastic and self.iso is None:
            batch["sigma"] = tp.diffusion(X, rho_i)
        batch["M"] = (self._terminal_derivatives(X, rho_i, batch["sigma"]) if self.net.output == "ball_bubble"
                      else None)
        if uses_policy:
            gTdVt = torch.einsum("nim,ni->nm", g, self._policy_gradient(rho_i, X))
            batch["u"] = -0.5 * gTdVt @ self.R_inv.T
        self._cache = batch
        return batch

    def _hjb_residual(self, b):
        """F at the batch; with the Hutchinson Laplacian, two independent estimates (F1, F2)."""
        torch, pb = self.torch, self.pb
        n = pb.n
        X, rho_i = b["X"], b["rho"]
        if self.hutchinson:
            Xg = X.detach().requires_grad_(True)
            V = self.net(rho_i, Xg)
            D = torch.autograd.grad(V.sum(), Xg, create_graph=True)[0]
            laps = []
            for _ in range(2):
                dirs, w = self._probes(X, b["sigma"])
                laps.append(self._derivatives(rho_i, X, dirs, w)[2])
            return tuple(self._residual_from(b, V, D, lap) for lap in laps)
        if not pb.is_stochastic:
            # first derivatives only: double backward is cheaper here than the forward pass
            Xg = X.detach().requires_grad_(True)
            V = self.net(rho_i, Xg)
            D = torch.autograd.grad(V.sum(), Xg, create_graph=True)[0]
            lap = 0.0
        elif self.iso is not None:
            V, D, lap = self._derivatives(rho_i, X, self.eye, float(self.iso))
        else:
            sig = b["sigma"]  # (N, n_aug, w)
            dirs = torch.cat([self.eye.expand(X.shape[0], -1, -1), sig.transpose(1, 2)], dim=1)
            w = torch.cat([X.new_zeros(n), X.new_ones(sig.shape[2])])
            V, D, lap = self._derivatives(rho_i, X, dirs, w)
        return self._residual_from(b, V, D, lap)

    def _probes(self, X, sigma):
        """Rademacher probes d = σv (N, k, n_aug) with weights 1/k: E[Σ w dᵀHd] = tr(σσᵀH)."""
        torch = self.torch
        k, N = int(self.s.probes), X.shape[0]
        if sigma is None:  # isotropic σσᵀ = s² I on the physical coordinates
            v = torch.randint(0, 2, (N, k, self.pb.n), generator=self.torch_gen, device="cpu").to(X) * 2 - 1
            d = X.new_zeros(N, k, X.shape[1])
            d[:, :, : self.pb.n] = v * math.sqrt(self.iso)
        else:
            v = torch.randint(0, 2, (N, k, sigma.shape[2]), generator=self.torch_gen, device="cpu").to(X) * 2 - 1
            d = torch.einsum("niw,nkw->nki", sigma, v)
        return d, X.new_full((k,), 1.0 / k)

    def _residual_from(self, b, V, D, lap):
        torch, pb = self.torch, self.pb
        n = pb.n
        dV = D[:, :n]
        if b["M"] is not None:
            M, dM, lapM = b["M"]
            V, dV, lap = V + M, dV + dM, lap + lapM
        f, g, L, u = b["f"], b["g"], b["L"], b["u"]
        if u is not None:
            F = (f + torch.einsum("nim,nm->ni", g, u)).mul(dV).sum(1) + L + torch.einsum("nm,mk,nk->n", u, self.R, u)
        else:
            gTdV = torch.einsum("nim,ni->nm", g, dV)
            F = (f * dV).sum(1) - 0.25 * torch.einsum("nm,mk,nk->n", gTdV, self.R_inv, gTdV) + L
        F = F + 0.5 * lap
        if pb.discount:
            F = F - pb.discount * V
        return F

    def _lr(self, lr0, lr1, t, T):
        return lr1 + 0.5 * (lr0 - lr1) * (1 + math.cos(math.pi * min(t, T) / T))

    # --------------------------------------------------------------- training
    def theta_step(self, total):
        torch, s, pb = self.torch, self.s, self.pb
        for group in self.opt.param_groups:
            group["lr"] = self._lr(s.lr, s.lr_final, self.epoch, total)
        b = self._batch()
        X = b["X"]
        F = self._hjb_residual(b)
        if isinstance(F, tuple):  # Hutchinson: E[F1 F2] = F² for independent estimates
            loss_h = (F[0] * F[1]).mean()
        else:
            if pb.is_regulator and s.origin_weight > 0:
                # Near the origin F = O(‖x‖²): without this weight the local behaviour of V̂
                # (its Hessian at 0, which every characteristic inherits) is barely fitted.
                xi = X[:, : pb.n] / self.net.x_scale[: pb.n]
                F = F / ((xi * xi).sum(1) + s.origin_weight)
            loss_h = (F * F).mean()
        if self.net.output in ("quadratic", "ball_bubble"):
            # V(0) = 0, or V = M on the sphere, holds exactly
            loss_b = torch.zeros((), dtype=self.dtype, device=self.device)
        else:
            Xb = self._t(self._boundary_points(s.n_boundary))
            rho_b = self._sample_rho(s.n_boundary)
            Vb = self.net(rho_b, Xb)
            target = self.tp.terminal_cost(Xb, rho_b) if not pb.is_regulator else torch.zeros_like(Vb)
            loss_b = ((Vb - target) ** 2).mean()
        loss = s.mu_h * loss_h + s.mu_b * loss_b
        params = list(self.net.parameters())
        grads = torch.autograd.grad(loss, params)
        if s.grad_clip > 0:
            norm = float(torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads])))
            if self.grad_norm is None and math.isfinite(norm):
                self.grad_norm = norm
            limit = s.grad_clip * self.grad_norm if self.grad_norm is not None else math.inf
            if norm > limit:
                grads = [g * (limit / norm) for g in grads]
            if math.isfinite(norm) and self.grad_norm is not None:
                self.grad_norm = 0.99 * self.grad_norm + 0.01 * min(norm, limit)
        self.opt.zero_grad(set_to_none=True)
        for p, g in zip(params, grads):
            p.grad = g
        self.opt.step()
        return loss_h.item(), loss_b.item()

    def _use_compile(self, epochs: int) -> bool:
        """Whether the derivative pass is compiled (``compile``, for a run of ``epochs``)."""
        mode = _compile_mode(self.s.compile)
        exact_pass = self.pb.is_stochastic and not self.hutchinson
        if mode != "auto":
            return mode == "on" and exact_pass
        return exact_pass and not self.fused and self.device.type == "cpu" and epochs >= COMPILE_MIN_EPOCHS

    def _fusable(self) -> bool:
        """Whether an exact pass would run through the fused CPU kernel (``fused``)."""
        from . import fused
        mode = _compile_mode(self.s.fused)
        applies = (self.pb.is_stochastic and self.s.laplacian != "hutchinson" and self.iso is not None
                   and self.device.type == "cpu" and len(self.net.layers) >= 3)
        if mode == "off" or not applies or (mode == "auto" and _compile_mode(self.s.compile) == "on"):
            return False  # compile=on asks for the compiled tensor pass
        if fused.library() is None:
            if mode == "on":
                raise UsageError(f"pinn: fused=on, but the fused kernel could not be built ({fused.build_error}); "
                                  "install a C++ compiler (g++) or use fused=auto")
            global _FUSED_WARNED
            if not _FUSED_WARNED:
                import warnings
                warnings.warn(f"pinn: the fused Laplacian kernel could not be built ({fused.build_error}); "
                              "using the tensor implementation", RuntimeWarning, stacklevel=2)
                _FUSED_WARNED = True
            return False
        return True

    def rho_loss(self, rho, X, h):
        pb = self.pb
        V = self.value(self.net, rho, X)
        return pb.w_p * self.tp.design_cost(rho) + pb.w_c * (h * V).sum() / h.sum()

    def rho_step(self, total):
        torch, s, pb = self.torch, self.s, self.pb
        warm = min(s.rho_warmup, total - 1)
        for group in self.rho_opt.param_groups:
            group["lr"] = self._lr(s.rho_lr, s.rho_lr_final, self.epoch - warm, total - warm)
        Xn = pb.sample(self.rng, s.n_rho)
        X, h = self._t(Xn), self._t(pb.weight_density(Xn))
        Lr = self.rho_loss(self.rho, X, h)
        (grad,) = torch.autograd.grad(Lr, [self.rho])
        self.rho_opt.zero_grad(set_to_none=True)
        self.rho.grad = grad
        before = self.rho.detach().clone()
        self.rho_opt.step()
        with torch.no_grad():
            if s.rho_lr_relative:  # Adam's step is about lr per component: make it lr·|ρ_i|
                self.rho.copy_(before + (self.rho - before) * torch.maximum(before.abs(), self.rho_floor))
            if s.rho_max_step > 0:
                width = s.noise_scale * (before.abs().clamp_min(1e-3) if s.noise_relative else 1.0)
                cap = s.rho_max_step * width * s.rho_update_every  # a speed limit per epoch of training
                self.rho.copy_(before + torch.clamp(self.rho - before, -cap, cap))
            self.rho.copy_(torch.clamp(self.rho, self.lo, self.hi))
        return Lr.item()

    def run(self, epochs: int, update_rho: bool, start: int = 0):
        """Train epochs ``start, …, epochs − 1``.

        Ctrl-C or SIGTERM stops after the current epoch (a second one stops at once), so
        the state stays consistent: it is checkpointed, and ``interrupted`` is set.
        """
        s = self.s
        self._t_run = time.perf_counter()
        show = s.progress == "on" or (s.progress == "auto" and (s.verbose or sys.stderr.isatty()))
        self.bar = ProgressBar(epochs, start=start, enabled=show)
        self.interrupted = False
        self._stop_requested = False
        try:
            with self._deferred_interrupts():
                self._epochs(epochs, update_rho, start)
        except KeyboardInterrupt:  # a second signal, or one outside the main thread
            self.interrupted = True
        finally:
            self.bar.close()
        if self.checkpoint is not None and (self.interrupted or self.epoch + 1 == epochs):
            if not self._done_saved:
                self.save_checkpoint(self.checkpoint, self.epoch + 1)

    @contextlib.contextmanager
    def _deferred_interrupts(self):
        def request_stop(signum, frame):
            if self._stop_requested:
                raise KeyboardInterrupt
            self._stop_requested = True

        with interrupts_handled_by(request_stop):
            yield

    def _epochs(self, epochs, update_rho, start):
        s = self.s
        self._done_saved = False
        for k in range(start, epochs):
            self.epoch = k
            if k > 0 and k % s.policy_update_every == 0 and self.formulation == "policy_iteration":
                # refresh the frozen policy (policy iteration)
                self.target.load_state_dict(self.net.state_dict())
                self.policy_round += 1
                if self.policy_round == 1 and update_rho:
                    self.lqr = None
            lh, lb = self.theta_step(epochs)
            if not (math.isfinite(lh) and math.isfinite(lb)):
                raise _Diverged(k, lh, lb)
            if not update_rho and s.nested_tol > 0:
                self._ema = lh if k == start else 0.96 * self._ema + 0.04 * lh
                if k - start >= 100 and self._ema <= s.nested_tol:
                    self._record(k, lh, lb, stopped="nested_tol")
                    self.last = {"L_HJB": lh, "L_bdry": lb}
                    return
            if update_rho and k >= s.rho_warmup and (k + 1) % s.rho_update_every == 0:
                self.Lr = self.rho_step(epochs)
            if k % s.history_stride == 0 or k == epochs - 1:
                self._record(k, lh, lb)
            self.last = {"L_HJB": lh, "L_bdry": lb}
            if self.bar.enabled:
                rho = self.rho.detach().cpu().numpy().tolist()
                self.bar.update(k + 1, f"rho={_short(rho)} L_PINN={s.mu_h * lh + s.mu_b * lb:.2e}")
            if self.checkpoint is not None and (k + 1) % s.checkpoint_every == 0:
                self.save_checkpoint(self.checkpoint, k + 1)
                self._done_saved = k + 1 == epochs
            if self._stop_requested:
                self.interrupted = True
                return

    def _record(self, k, lh, lb, **extra) -> None:
        """One history record: epoch, ρ, the losses and the wall time."""
        s = self.s
        self.history.append({"epoch": k, "rho": self.rho.detach().cpu().numpy().tolist(), "L_HJB": lh, "L_bdry": lb,
                             "L_PINN": s.mu_h * lh + s.mu_b * lb, "L_r": self.Lr, "wall_time_s": self.elapsed(),
                             **extra})

    @functools.cached_property
    def fingerprint(self) -> dict:
        return self.s.fingerprint(self.pb, self.rho0)

    def elapsed(self) -> float:
        return self.elapsed_before + time.perf_counter() - self._t_run

    # --------------------------------------------------------------- checkpoints
    def state_dict(self, next_epoch: int) -> dict:
        """Everything the remaining epochs depend on (tensors and plain values only)."""
        torch = self.torch
        cache = None
        if self._cache is not None:
            cache = dict(self._cache)
            cache["M"] = None if cache["M"] is None else list(cache["M"])
        return {
            "format": 1, "next_epoch": int(next_epoch), "fingerprint": self.fingerprint,
            "net": self.net.state_dict(), "target": self.target.state_dict(),
            "opt": self.opt.state_dict(), "rho": self.rho.detach().clone(), "rho_opt": self.rho_opt.state_dict(),
            "rng": self.rng.bit_generator.state, "torch_gen": self.torch_gen.get_state(),
            "policy_round": self.policy_round,
            "policy_epochs": self.policy_epochs,
            "lqr": None if self.lqr is None else torch.as_tensor(self.lqr, dtype=torch.float64),
            "cache": cache, "history": list(self.history), "last": dict(self.last), "Lr": self.Lr,
            "grad_norm": self.grad_norm,
            "elapsed": self.elapsed(),
        }

    def save_checkpoint(self, path, next_epoch: int) -> None:
        """Write the training state atomically (temporary file, fsync, rename)."""
        torch = self.torch
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        with open(tmp, "wb") as fh:
            torch.save(self.state_dict(next_epoch), fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        self.checkpoint_epoch = int(next_epoch)

    def load_checkpoint(self, path, rho0) -> int:
        """Restore the state saved by :meth:`save_checkpoint`; returns the next epoch."""
        torch = self.torch
        try:
            st = torch.load(path, map_location=self.device, weights_only=True)
        except Exception as e:
            raise UsageError(f"cannot read the checkpoint {path}: {type(e).__name__}: {e}; "
                             "delete it to start afresh") from None
        if not isinstance(st, dict) or st.get("format") != 1:
            raise UsageError(f"{path} is not a codesign PINN checkpoint; delete it to start afresh")
        mine = self.fingerprint
        theirs = st["fingerprint"]
        if theirs != mine:
            diff = [k for k in mine if mine[k] != theirs.get(k)]
            if "options" in diff:
                diff.remove("options")
                diff += [f"option {k} ({theirs['options'].get(k)!r} → {v!r})"
                         for k, v in mine["options"].items() if theirs["options"].get(k) != v]
            raise UsageError(f"the checkpoint {path} was written by a different run: {', '.join(diff)} differ; "
                             "resume with the same problem, parameters, options and seed, or delete it")
        self.net.load_state_dict(st["net"])
        self.target.load_state_dict(st["target"])
        self.opt.load_state_dict(st["opt"])
        with torch.no_grad():
            self.rho.copy_(st["rho"])
        self.rho_opt.load_state_dict(st["rho_opt"])
        self.rng.bit_generator.state = st["rng"]
        self.torch_gen.set_state(st["torch_gen"].cpu())
        self.policy_round, self.policy_epochs = int(st["policy_round"]), int(st["policy_epochs"])
        self.lqr = None if st["lqr"] is None else st["lqr"].numpy()
        cache = st["cache"]
        if cache is not None and cache["M"] is not None:
            cache["M"] = tuple(cache["M"])
        self._cache = cache
        self.history, self.last, self.Lr = list(st["history"]), dict(st["last"]), float(st["Lr"])
        self.grad_norm = st.get("grad_norm")
        self.elapsed_before = float(st["elapsed"])
        self.epoch = int(st["next_epoch"]) - 1
        self.checkpoint_epoch = int(st["next_epoch"])
        return int(st["next_epoch"])

    # --------------------------------------------------------------- results
    def solution(self, wall_time: float, rho=None) -> HJBSolution:
        """The solution at ρ (default: the trained ρ, which float32 training has rounded)."""
        torch, pb = self.torch, self.pb
        rho = self.rho.detach().cpu().numpy().astype(float) if rho is None else np.asarray(rho, float)
        V = PINNValue(self.net, rho, {"hidden": list(self.s.hidden), "output": self.net.output}, pb)
        X, w = _omega_points(pb)
        r64 = torch.tensor(rho, dtype=torch.float64, requires_grad=True)
        Xt = torch.as_tensor(X)
        wt = torch.as_tensor(w)
        with torch.enable_grad():
            integral = (wt * V.torch_value(r64, Xt)).sum()
            (grad,) = torch.autograd.grad(integral, [r64])
        Xr = residual_samples(pb)
        res = float(np.sqrt(np.mean(hjb_residual(pb, rho, V, Xr) ** 2)))
        info = {"epochs": self.epoch + 1, "L_HJB": self.last.get("L_HJB"), "L_bdry": self.last.get("L_bdry"),
                "formulation": self.formulation, "wall_time_s": wall_time,
                "laplacian": ("hutchinson" if self.hutchinson else "exact") if pb.is_stochastic else "none",
                "compiled": bool(self.compiled and not getattr(self._derivatives, "failed", False)),
                "fused": bool(self.fused)}
        if pb.exact_value is not None:
            Xe = pb.sample(np.random.default_rng(2024), 4096)
            Ve = pb.evaluate("exact_value", Xe, rho)
            info["value_rel_l2_error"] = float(np.linalg.norm(V.value(Xe) - Ve) / np.linalg.norm(Ve))
            ue = _policy(pb, rho, Xe, pb.symbolic.functions, exact=True)
            uh = _policy(pb, rho, Xe, V)
            info["control_rel_l2_error"] = float(np.linalg.norm(uh - ue) / max(np.linalg.norm(ue), 1e-300))
        if self.s.reference:
            info.update(self._reference_differences(rho, V))
        ok = bool(np.isfinite(integral.item()) and np.all(np.isfinite(grad.numpy())))
        msg = (f"trained {self.epoch + 1} epochs ({self.formulation}); final L_HJB {self.last.get('L_HJB', 0):.3g}, "
               f"RMS HJB residual {res:.3g} on samples of ω")
        return HJBSolution(pb, rho, float(integral.item()), grad.numpy().astype(float), V, res, ok,
                           "trained" if ok else "failed", msg, False, self.s.name, nit=self.epoch + 1, info=info)


    def _reference_differences(self, rho, V) -> dict:
        """Relative L² differences of V̂ and its control from a named reference solver at ρ."""
        from ..errors import CodesignError
        from ..registry import make_solver
        from .trajopt import OpenLoopValue

        pb = self.pb
        try:
            ref_solver, _ = make_solver(self.s.reference, {})
            ref_solver.check_applicable(pb)
            ref = ref_solver.solve(pb, rho)
        except CodesignError as e:
            return {"reference": self.s.reference, "reference_error": str(e)}
        if not ref.success:
            return {"reference": self.s.reference, "reference_error": ref.message}
        rv = ref.value_function
        out = {"reference": self.s.reference}
        if isinstance(rv, OpenLoopValue):
            X = rv.nodes
            out["value_rel_l2_difference"] = float(np.linalg.norm(V.value(X) - rv.values) / np.linalg.norm(rv.values))
            return out
        X = pb.sample(np.random.default_rng(2024), 4096)
        Vr = rv.value(X)
        out["value_rel_l2_difference"] = float(np.linalg.norm(V.value(X) - Vr) / np.linalg.norm(Vr))
        ur, uh = _policy(pb, rho, X, rv), _policy(pb, rho, X, V)
        out["control_rel_l2_difference"] = float(np.linalg.norm(uh - ur) / max(np.linalg.norm(ur), 1e-300))
        return out


class _Diverged(Exception):
    def __init__(self, epoch, lh, lb):
        super().__init__(f"training diverged at epoch {epoch}: L_HJB = {lh}, L_bdry = {lb}")
        self.epoch = epoch


_FUSED_WARNED = False


def _compile_mode(value):
    """``auto``, ``on`` or ``off`` for a compile option (a bool or a string); None if invalid."""
    if isinstance(value, bool):
        return "on" if value else "off"
    v = str(value).strip().lower()
    return {"auto": "auto", "on": "on", "true": "on", "1": "on", "off": "off", "false": "off", "0": "off"}.get(v)


class _Compiled:
    """``fn`` through ``torch.compile``, falling back to ``fn`` itself if compiling fails."""

    def __init__(self, fn):
        import torch
        self.eager = fn
        self.fn = torch.compile(fn, dynamic=False)
        self.failed = False

    def __call__(self, *args):
        if not self.failed:
            try:
                return self.fn(*args)
            except Exception as e:  # a missing compiler or an unsupported op: run uncompiled
                import warnings
                warnings.warn(f"pinn: torch.compile failed ({type(e).__name__}: {str(e)[:200]}); "
                              "training continues without it", RuntimeWarning, stacklevel=2)
                self.failed = True
        return self.eager(*args)


def _short(values) -> str:
    return "[" + ", ".join(f"{v:.4g}" for v in values) + "]"


def _adam(params, lr, device):
    import torch
    try:  # the fused kernel is about twice as fast on CPU and CUDA
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):
        return torch.optim.Adam(params, lr=lr)


def _frozen_copy(net):
    target = copy.deepcopy(net)
    for p in target.parameters():
        p.requires_grad_(False)
    return target


def _output(problem, solver) -> str:
    if solver.output != "auto":
        return solver.output
    if problem.is_regulator:
        return "quadratic"
    return "ball_bubble" if isinstance(problem.domain, Ball) else "softplus"


def _network(problem, solver, xc, xs, rc, rs, scale):
    from .network import ValueNetwork
    return ValueNetwork(problem.n_aug, problem.l, tuple(int(h) for h in solver.hidden), x_center=xc, x_scale=xs,
                        rho_center=rc, rho_scale=rs, value_scale=scale, output=_output(problem, solver),
                        n_quad=problem.n)


def _isotropic_diffusion(problem: Problem) -> Optional[float]:
    """s² when σσᵀ = s² I is constant in x and ρ (then one set of directions serves ∂V and ΔV)."""
    import casadi as ca

    if not problem.is_stochastic:
        return None
    s = problem.symbolic
    if ca.depends_on(s.sigma_phys, ca.vertcat(s.xa, s.rho)):
        return None
    S = np.asarray(ca.Function("S", [], [s.sigma_phys @ s.sigma_phys.T])()["o0"])
    s2 = float(np.trace(S) / problem.n)
    return s2 if np.allclose(S, s2 * np.eye(problem.n), rtol=1e-12, atol=1e-14) else None


def _omega_points(problem: Problem):
    """Fixed points and weights for ∫ω: the quadrature rule of ω up to 4 dimensions, else 2¹⁶ samples."""
    if problem.n_aug <= 4:
        return problem.omega_rule
    X = problem.sample(np.random.default_rng(99), 2**16)
    w = problem.weight_density(X)
    return X, w / w.sum()


def _policy(problem, rho, X, V, exact=False):
    """u = −½ R⁻¹ gᵀ ∂ₓV for a ValueFunction, or for the problem's exact value (CasADi gradient)."""
    import casadi as ca

    if exact:
        s = problem.symbolic
        key = "_exact_grad"
        if key not in s.functions:
            s.functions[key] = ca.Function("exact_grad", [s.xa, s.rho], [ca.gradient(s.V_exact, s.xa)])
        dV = np.asarray(s.functions[key](X.T, rho)).T
    else:
        dV = V.gradient(X)
    g = problem.evaluate("input_matrix", X, rho)
    return -0.5 * np.einsum("nim,ni->nm", g, dV) @ np.linalg.inv(problem.control_weight).T
