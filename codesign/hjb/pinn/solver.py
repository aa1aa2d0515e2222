"""The PINN inner solver: its options, the nested inner solve and Algorithm 1."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional, final

import numpy as np

from ...errors import SolverNotApplicableError, UsageError
from ...problem import Problem
from ...vocabulary import HistoryRecord, InnerStatus, RunStatus
from ..base import HJBSolution, JointTrainingOutcome, JointTrainingSolver, JournalledSolver, NoisySolver
from .acceleration import Compiled
from .checkpoint import fingerprint, load_checkpoint
from .loop import Diverged, training_threads, train
from .options import validate_options
from .finish import finish
from .stopping import CONVERGED, MAX_EPOCHS, stop_rule
from .value import PINNValue, evaluated_solution

__all__ = ["PINNSolver", "WARM_RESIDUAL_FACTOR"]

#: A warm-started inner solve whose RMS HJB residual ends above this multiple of its warm
#: start's is solved again from a fresh network.
WARM_RESIDUAL_FACTOR = 3.0
#: A fixed-design solve's L-BFGS finish may take this multiple of its Adam epochs' time, and
#: at least FINISH_MIN_SECONDS.
FINISH_TIME_FACTOR = 3.0
FINISH_MIN_SECONDS = 10.0

@final
@dataclass(frozen=True)
class PINNSolver(JournalledSolver, JointTrainingSolver, NoisySolver):
    """Physics-informed network V̂(ρ, x; θ) for the HJB equation, parametric in ρ.

    Every default is chosen to reach the accuracy of the README's tables without tuning;
    The design notes (``docs/notes/pinn-defaults.md``) give the measurement behind each one.

    Parameters
    ----------
    hidden
        Hidden-layer widths, tanh (default three of 64, as in the paper).
    output
        ``auto`` (default: ``riccati`` for deterministic regulators without uncertain
        parameters whose linearisation has an LQR, ``quadratic`` for other regulators,
        ``ball_bubble`` for exit-time problems on a ball, ``softplus`` otherwise),
        ``softplus`` (the paper's), ``linear``, ``quadratic``, ``riccati`` or ``ball_bubble``:
        see :class:`~codesign.hjb.pinn.network.ValueNetwork`.
    formulation
        ``auto`` (default: ``residual`` for stochastic exit-time problems,
        ``policy_iteration`` otherwise), ``policy_iteration`` (the generalised HJB of a frozen
        policy, refreshed every ``policy_update_every`` epochs and started from the LQR of the
        linearisation: excludes the regulator HJB's spurious solutions) or ``residual`` (the
        paper's eq. (14)). See :mod:`~codesign.hjb.pinn.residual`.
    epochs
        The most epochs of Algorithm 1 (10000); ``stop`` ends it earlier once converged.
    stop, stop_window, rho_tol, loss_rtol, stop_cooldown
        Algorithm 1's convergence stop (``auto``/``on``: on; ``off``: run all ``epochs``). At the
        end of each window of ``stop_window`` epochs (250, one policy round) it tests whether
        the window's mean ρ moved by at most ``rho_tol`` (1e-2: ρ need only be within reach of
        the polish that follows, :mod:`~codesign.outer.polish`) relative from the last
        window's, and whether the window's mean L_HJB is not below (1 − ``loss_rtol``) (0.2)
        × the last window's (0.2 ≈ 1 − √0.65: per epoch, 35% per 500-epoch window). The first time both hold both rates decay over ``stop_cooldown``
        (250) epochs, ρ becomes the mean of its cool-down iterates and the run stops,
        converged. See :mod:`~codesign.hjb.pinn.stopping`.
    nested_epochs, nested_warm_epochs
        The most epochs of a nested inner solve from a fresh network (4000) and from the
        previous design's network (1000). With ``stop`` on, an inner solve ends once its HJB
        loss has settled (the loss test of Algorithm 1's stop, then the cool-down; its info
        records ``stop``). A warm solve whose RMS residual ends above
        ``WARM_RESIDUAL_FACTOR`` (3) × its warm start's is solved again afresh, and so is
        (by the nested strategy) one whose closed loop realises a cost more than the
        self-check's tolerance away from its ∫ωV̂ (:mod:`codesign.outer.callback`); its info
        records ``warm_started``.
    nested_tol
        An inner solve also stops once the running mean of L_HJB falls below this (0: off).
    finish_iterations
        A solve at a fixed design (nested inner solves, ``evaluate``, the stochastic polish's
        solves) whose network leaves a relative HJB residual above 0.2% on held-out points
        ends with at most this many L-BFGS iterations on the HJB loss at 4 · ``n_interior``
        fixed points of ω (1000; 0: off), until it meets 0.2%, for at most 3× as long as its
        Adam epochs took (at least 10 s), kept only where it lowers the RMS residual on the
        held-out points; its info records ``finish``. See :mod:`~codesign.hjb.pinn.finish`.
    policy_update_every, policy_warmup
        Epochs between refreshes of the frozen policy (250); with ``formulation=residual``,
        epochs of policy evaluation of the LQR control before the residual takes over (0).
    origin_weight, lr, lr_final
        Regulators: the residual is divided by ‖ξ‖² + origin_weight (0.05; 0 turns it off).
        θ's Adam rate, cosine-decayed (3e-3 → 1e-4).
    n_interior, n_boundary, resample_every
        Samples per epoch inside 𝕏 (1000) and on the boundary (100); epochs an interior
        batch is reused (4).
    mu_h, mu_b, grad_clip
        Loss weights (1, 1); θ's gradient norm clipped to this multiple of its running mean (5; 0: off).
    rho_lr, rho_lr_final, rho_lr_relative, rho_beta2
        ρ's Adam rate, cosine-decayed (2e-3 → 5e-5), relative to |ρ_i| by default (floored
        at 1% of the half-width of its bounds); its second-moment decay (0.99). Near the
        optimum the rate sets how far ρ's noisy steps wander; the cool-down's mean and the
        polish take that out.
    rho_update_every, rho_warmup, rho_max_step, rho_track
        N_up, epochs between ρ steps (1); θ epochs before the first ρ step (300); each ρ
        step is clipped to rho_max_step · N_up exploration widths (0.015, about 2e-3 of |ρ|
        per epoch; 0: off), times min(1, rho_track · L*/L̄), L̄ a 50-epoch mean of L_HJB and
        L* its lowest (4; 0: off): ρ moves only as fast as V̂ keeps up.
    n_rho, noise, noise_scale, noise_relative
        N_r, samples of ω in the ρ loss (256). Exploration noise ρ_i = ρ + ε_i: ``gaussian``
        (default), ``uniform`` or ``none``, of width noise_scale (0.15), relative to |ρ| by
        default; the network learns ∂V̂/∂ρ from it.
    laplacian, probes
        The diffusion term: ``exact`` (a forward pass of first and second derivatives),
        ``hutchinson`` (two groups of ``probes`` = 8 Rademacher probes) or ``auto`` (default:
        exact up to n = 20, up to n = 100 where the fused kernel runs it).
    dtype, device, seed
        ``float32`` (default) or ``float64``; ``cpu`` (default) or ``cuda[:N]``; the seed of
        the initialisation and of every sample (0).
    threads, torch_threads
        threads of the fused kernel (0, default: the CPUs this process may use; the numbers
        do not depend on it) and of torch's own CPU operations (1; more stall when another
        process holds a core, ``benchmarks/under_load.py``, and change the numbers).
    compile, fused
        ``auto`` (default), ``on`` or ``off``: compile the exact tensor pass with
        ``torch.compile`` (auto: CPU runs of ≥ 8000 epochs without the fused kernel), and run
        it through the fused CPU kernel (auto: where it applies and builds). See
        :mod:`~codesign.hjb.pinn.acceleration`.
    history_stride, checkpoint_every, progress, verbose
        Epochs between history records (100) and checkpoints (500); a progress bar: ``auto``
        (on a terminal), ``on`` or ``off``; ``verbose`` shows it anywhere.

    Examples
    --------
    >>> import codesign
    >>> solver = codesign.PINNSolver(epochs=4000, seed=1)
    >>> solver.epochs, solver.seed
    (4000, 1)
    >>> res = codesign.solve("planar", solver, "simultaneous")   # Algorithm 1   # doctest: +SKIP
    """

    hidden: tuple[int, ...] = (64, 64, 64)
    output: Literal["auto", "softplus", "linear", "quadratic", "riccati", "ball_bubble"] = "auto"
    formulation: Literal["auto", "residual", "policy_iteration"] = "auto"
    epochs: int = 10000
    stop: Literal["auto", "on", "off"] = "auto"
    stop_window: int = 250
    rho_tol: float = 1e-2
    loss_rtol: float = 0.2
    stop_cooldown: int = 250
    nested_epochs: int = 4000
    nested_warm_epochs: int = 1000
    nested_tol: float = 0.0
    finish_iterations: int = 1000
    policy_update_every: int = 250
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
    rho_lr: float = 2e-3
    rho_lr_final: float = 5e-5
    rho_lr_relative: bool = True
    rho_beta2: float = 0.99
    rho_update_every: int = 1
    rho_warmup: int = 300
    rho_max_step: float = 0.015
    rho_track: float = 4.0
    n_rho: int = 256
    noise: Literal["gaussian", "uniform", "none"] = "gaussian"
    noise_scale: float = 0.15
    noise_relative: bool = True
    laplacian: Literal["auto", "exact", "hutchinson"] = "auto"
    probes: int = 8
    dtype: Literal["float32", "float64"] = "float32"
    device: str = "cpu"
    seed: int = 0
    threads: int = 0
    torch_threads: int = 1
    compile: str = "auto"
    fused: str = "auto"
    history_stride: int = 100
    checkpoint_every: int = 500
    progress: Literal["auto", "on", "off"] = "auto"
    verbose: bool = False

    name = "pinn"

    def __post_init__(self):
        """Check every option when the solver is built, before any solve."""
        validate_options(self)

    # ------------------------------------------------------------------ checks
    def check_applicable(self, problem: Problem) -> None:
        from ...domains import Ball

        bad = SolverNotApplicableError
        if self.output == "ball_bubble" and (problem.is_regulator or not isinstance(problem.domain, Ball)):
            raise bad("pinn: the ball_bubble output is for exit-time problems on a ball")
        if self.output == "quadratic" and not problem.is_regulator:
            raise bad("pinn: the quadratic output is for regulators (V(0) = 0); use softplus or linear")
        if self.output == "riccati" and not (problem.is_regulator and not problem.is_stochastic and not problem.p):
            raise bad("pinn: the riccati output is for deterministic regulators without uncertain parameters "
                      "(where the Hessian of V at 0 is the LQR's); use quadratic")
        self.torch_device()

    def resolved_formulation(self, problem: Problem) -> str:
        """The formulation ``auto`` stands for on this problem."""
        if self.formulation != "auto":
            return self.formulation
        return "residual" if problem.is_stochastic and not problem.is_regulator else "policy_iteration"

    def torch_device(self):
        """The torch device, or a clear error where it is not there."""
        import torch

        dev = str(self.device)
        if dev.startswith("cuda") and not torch.cuda.is_available():
            raise SolverNotApplicableError(
                f"pinn: device {dev!r} was asked for, but torch sees no CUDA device on this machine "
                "(torch.cuda.is_available() is False); set the option device='cpu'")
        return torch.device(dev)

    def nested_ipopt_options(self) -> dict:
        """A trained network's dJ/dρ is noisy at about the 1e-2 level: stop IPOPT there."""
        return {"tol": 1e-3, "acceptable_tol": 2e-2, "acceptable_iter": 2, "max_iter": 25}

    # ------------------------------------------------------------------ the journal
    def fingerprint(self, problem: Problem, rho0) -> dict:
        return fingerprint(self, problem, rho0)

    def save_journalled(self, solution: HJBSolution, folder) -> None:
        Path(folder).mkdir(parents=True, exist_ok=True)
        solution.value_function.save(folder)

    def load_journalled(self, folder, problem: Problem) -> PINNValue:
        return PINNValue.load(Path(folder) / "model.pt", problem)

    # ------------------------------------------------------------------ nested: one design
    def solve(self, problem: Problem, rho, warm_start: Optional[HJBSolution] = None) -> HJBSolution:
        """Train V̂ around the fixed design ρ (``nested_epochs`` epochs) and report ∫ωV̂."""
        self.check_applicable(problem)
        rho = problem.check_rho(rho)
        warm = warm_start is not None and isinstance(warm_start.value_function, PINNValue)
        t0 = time.perf_counter()
        net = warm_start.value_function.net if warm else None
        with training_threads(self.threads, self.torch_threads):
            sol = self._train_at(problem, rho, self.nested_warm_epochs if warm else self.nested_epochs, net, t0)
            if (warm and sol.success and np.isfinite(warm_start.residual)
                    and not sol.residual <= WARM_RESIDUAL_FACTOR * warm_start.residual):
                # The short warm-started run did not carry the network to the new design (IPOPT's
                # trial steps can be long); a fresh network's solve is far closer, so solve afresh.
                first = sol
                sol = self._train_at(problem, rho, self.nested_epochs, None, t0)
                sol = dataclasses.replace(sol, nit=first.nit + sol.nit, info={
                    **sol.info, "warm_start_retrained": {"epochs": first.nit, "residual": first.residual}})
                warm = False
        return dataclasses.replace(sol, info={**sol.info, "warm_started": bool(warm)})

    def _train_at(self, problem, rho, epochs, net, t0) -> HJBSolution:
        """Train at the fixed design ρ for ``epochs`` epochs, from ``net`` if given."""
        from .trainer import Trainer

        tr = Trainer(self, problem, rho, epochs=epochs)
        if net is not None:
            tr.load_network(net)
        # the loss test alone (ρ is fixed): the solve ends once L_HJB has stopped improving
        tr.stop = stop_rule(self, tr, update_rho=False)
        try:
            t_train = time.perf_counter()
            train(tr, epochs, update_rho=False)
            if tr.interrupted:
                raise KeyboardInterrupt
        except Diverged as e:
            return HJBSolution.failed(problem, rho, InnerStatus.DIVERGED, str(e), self.name, nit=e.epoch)
        finished = None
        if self.finish_iterations > 0:
            finished = finish(tr, rho, self.finish_iterations, max(FINISH_MIN_SECONDS, FINISH_TIME_FACTOR * (time.perf_counter() - t_train)))
            if tr.interrupted:
                raise KeyboardInterrupt
        sol = _solution(tr, time.perf_counter() - t0, rho=rho)
        stop = tr.stop.summary(tr.epoch + 1, epochs)
        extra = {"stop": {k: stop[k] for k in _INNER_STOP}}
        if finished is not None:
            extra["finish"] = finished
        return dataclasses.replace(sol, info={**sol.info, **extra})

    # ------------------------------------------------------------------ Algorithm 1
    def train_jointly(self, problem: Problem, rho0, checkpoint=None, resume: bool = False) -> JointTrainingOutcome:
        """Algorithm 1 of the paper: θ and ρ updated together.

        ``checkpoint`` is a file for the training state, written every ``checkpoint_every``
        epochs, on an interrupt and at the end (atomically); with ``resume`` the run
        continues from it when it exists, and ends exactly where the uninterrupted run with
        the same options and seed would have ended.
        """
        from .trainer import Trainer

        self.check_applicable(problem)
        rho0 = problem.check_rho(rho0)
        t0 = time.perf_counter()
        with training_threads(self.threads, self.torch_threads):
            tr = Trainer(self, problem, rho0, epochs=self.epochs)
            tr.stop = stop_rule(self, tr, update_rho=True)
            start = 0
            fresh = False
            if resume:
                if checkpoint is None:
                    raise UsageError("resume needs a checkpoint file")
                if Path(checkpoint).is_file():
                    start = load_checkpoint(tr, checkpoint)
                else:
                    fresh = True
            tr.checkpoint = None if checkpoint is None else Path(checkpoint)
            try:
                train(tr, self.epochs, update_rho=True, start=start)
            except Diverged as e:
                kept = f"; the last good checkpoint ({tr.checkpoint_epoch} epochs) is kept in {tr.checkpoint}" \
                    if tr.checkpoint_epoch else ""
                return JointTrainingOutcome(
                    rho=tr.rho.detach().cpu().numpy().astype(float), solution=None, status=RunStatus.DIVERGED,
                    message=f"Algorithm 1: {e}; lower lr or rho_lr{kept}", epochs=e.epoch,
                    history=_records(tr), wall_time=tr.elapsed_before + time.perf_counter() - t0)
            wall = tr.elapsed_before + time.perf_counter() - t0
            sol = _solution(tr, wall)
        done = tr.epoch + 1
        stop = tr.stop.summary(done, self.epochs)
        message = f"Algorithm 1 ({tr.formulation}): {done} epochs, N_up = {self.rho_update_every}"
        if stop["reason"] == CONVERGED:
            message += (f", converged (ρ settled at epoch {stop['rho_settled_at']}, the HJB loss at "
                        f"{stop['loss_settled_at']}, rates decayed from {stop['cooldown_from']})")
        elif tr.stop.enabled and stop["reason"] == MAX_EPOCHS:
            message += (f"; the maximum of {self.epochs} epochs was reached before ρ and the HJB loss settled "
                        f"(ρ settled: {_at(stop['rho_settled_at'])}, loss: {_at(stop['loss_settled_at'])}); "
                        "raise epochs, or resume the run with a larger epochs")
        if start:
            message += f", resumed at epoch {start}"
        if fresh:
            message += f"; resuming found no checkpoint ({checkpoint}), so the run started afresh"
        if tr.interrupted:
            message = f"interrupted after {done} of {self.epochs} epochs; " + message
            if tr.checkpoint is not None:
                message += f"; resume the run to continue it (checkpoint {tr.checkpoint})"
        status = RunStatus.INTERRUPTED if tr.interrupted else (RunStatus.SUCCESS if sol.success else sol.status)
        if status == RunStatus.SUCCESS and tr.stop.enabled and stop["reason"] != CONVERGED:
            status = RunStatus.MAXIMUM_ITERATIONS_EXCEEDED
        extra = {k: v for k, v in sol.info.items() if k.endswith("_error") or k in ("laplacian", "compiled")}
        return JointTrainingOutcome(rho=sol.rho, solution=sol, status=status, message=message, epochs=done,
                                    history=_records(tr), wall_time=wall,
                                    extra={**extra, "resumed_at_epoch": start, "stop": stop})

    def solution_at(self, solution: HJBSolution, rho) -> HJBSolution:
        """The trained network of ``solution`` evaluated at the design ρ (V̂ is parametric in ρ).
        The Riccati head keeps its expansion about the trained design, the one its training saw
        for the explored designs ρ_i around it."""
        pb = solution.problem
        rho = pb.check_rho(rho)
        V = solution.value_function
        V = PINNValue(V.net, rho, V.config, pb)
        info = {**solution.info, "trained_at_rho": [float(v) for v in solution.rho]}
        what = (f"the network trained at ρ = {np.round(solution.rho, 6).tolist()} ({solution.nit} epochs), "
                f"evaluated at ρ = {np.round(rho, 6).tolist()}")
        return evaluated_solution(pb, V, rho, info, what, self.name, solution.nit)


#: What an inner solve's info records about its stop.
_INNER_STOP = ("reason", "epochs", "max_epochs", "loss_settled_at", "cooldown_from")


def _at(epoch) -> str:
    return "never" if epoch is None else f"at epoch {epoch}"


def _records(tr) -> tuple[HistoryRecord, ...]:
    return tuple(HistoryRecord.from_mapping(h) for h in tr.history)


def _solution(tr, wall_time: float, rho=None) -> HJBSolution:
    """The solution at ρ (default: the trained ρ, which float32 training has rounded)."""
    pb = tr.pb
    rho = tr.rho.detach().cpu().numpy().astype(float) if rho is None else np.asarray(rho, float)
    V = PINNValue(tr.net, rho, {"hidden": list(tr.s.hidden), "output": tr.net.output}, pb)
    tr.refresh_riccati(V.net, rho)  # the Hessian at 0 exactly P(ρ), in float64
    info = {"epochs": tr.epoch + 1, "L_HJB": tr.last.get("L_HJB"), "L_bdry": tr.last.get("L_bdry"),
            "formulation": tr.formulation, "wall_time_s": wall_time,
            "laplacian": ("hutchinson" if tr.hutchinson else "exact") if pb.is_stochastic else "none",
            "compiled": bool(tr.compiled and not (isinstance(tr._derivatives, Compiled) and tr._derivatives.failed)),
            "fused": bool(tr.fused or tr.fused_gradient)}
    what = f"trained {tr.epoch + 1} epochs ({tr.formulation}); final L_HJB {tr.last.get('L_HJB', 0):.3g}"
    return evaluated_solution(pb, V, rho, info, what, tr.s.name, tr.epoch + 1)
