"""The PINN inner solver: its options, the nested inner solve and Algorithm 1."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, final

import numpy as np

from ...errors import SolverNotApplicableError, UsageError
from ...problem import Problem
from ...vocabulary import HistoryRecord, InnerStatus, RunStatus
from ..base import (HJBSolution, JointTrainingOutcome, JointTrainingSolver, JournalledSolver, NoisySolver,
                    RefiningSolver)
from .acceleration import Compiled
from .checkpoint import fingerprint, load_checkpoint
from .loop import Diverged, training_threads, train
from .options import (Collocation, DesignStep, Exploration, InnerSolve, Loss, Network, Optimiser, Runtime,
                      RENAMED, Stopping, renamed, validate_options)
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
#: The refinement at a settled design may take this multiple of the training's time (at least
#: FINISH_MIN_SECONDS). Its iterations are on as many points as the network has weights, tens
#: of times an epoch's: at mixed_quartic d = 50 its 1000 iterations took 314 s against 35 s of
#: epochs (2026-12-24). A ratio of times, so that a machine shared with other work slows both.
REFINE_TIME_FACTOR = 10.0
#: The refinement at a settled design (:meth:`PINNSolver.refined`) starts where the held-out
#: relative HJB residual is above this, and then goes to the finish's target (0.2%). V̂'s error
#: is of the order of that residual: planar's Algorithm 1 network, at 0.31%, gained nothing
#: from it (J +0.07% → −0.05% of Galerkin's) for a fifth more time; mixed_quartic d = 20's, at
#: 1.2%, went from V̂ 1.6% to 0.18%.
REFINE_ABOVE = 5e-3

@final
@dataclass(frozen=True)
class PINNSolver(JournalledSolver, JointTrainingSolver, NoisySolver, RefiningSolver):
    """Physics-informed network V̂(ρ, x; θ) for the HJB equation, parametric in ρ.

    Every default is chosen to reach the accuracy of the README's tables without tuning;
    The design notes (``docs/notes/pinn-defaults.md``) give the measurement behind each one.

    The settings are grouped as the method is (:mod:`codesign.hjb.pinn.options`); give a
    group as its dataclass or as a dict of the fields that differ from its defaults. The
    command line names a field by its dotted path (``--option stop.rho_tol=0.02``).

    Parameters
    ----------
    epochs
        The most epochs of Algorithm 1 (10000); ``stop`` ends it earlier once converged.
    seed
        The seed of the initialisation and of every sample (0).
    network
        :class:`~codesign.hjb.pinn.options.Network`: ``hidden`` widths, tanh (three of 64, as
        in the paper), and the ``output`` head (``auto``: ``riccati`` for deterministic
        regulators without uncertain parameters whose linearisation has an LQR,
        ``quadratic`` for other regulators, ``ball_bubble`` for exit-time problems on a ball,
        ``softplus`` otherwise; see :class:`~codesign.hjb.pinn.network.ValueNetwork`); the
        quadratic heads' ``quartic`` terms (``auto``: one per state) and the ``rank`` of their
        correction (``auto``: low rank where it has fewer weights than the full one).
    loss
        :class:`~codesign.hjb.pinn.options.Loss`: the ``formulation`` (``auto``: ``residual``
        for stochastic exit-time problems, ``policy_iteration`` otherwise: the generalised HJB
        of a frozen policy, refreshed every ``policy_update_every`` = 250 epochs and started
        from the LQR of the linearisation, which excludes the regulator HJB's spurious
        solutions; ``residual`` is the paper's eq. (14), after ``policy_warmup`` epochs of
        policy evaluation); regulators' residual divided by ‖ξ‖² + ``origin_weight`` (0.05);
        the weights ``mu_h``, ``mu_b`` (1, 1); the diffusion term ``laplacian`` (``auto``:
        exact up to n = 20, up to n = 100 where the fused kernel runs it, ``sampled`` above:
        two groups of ``probes`` = 8 of σ's columns (the coordinate axes for an isotropic σ)
        drawn without replacement; ``hutchinson``: two groups of ``probes`` Rademacher
        probes; the estimate's variance is recorded in the solution's info). See
        :mod:`~codesign.hjb.pinn.residual`.
    collocation
        :class:`~codesign.hjb.pinn.options.Collocation`: samples per epoch inside 𝕏
        (``n_interior`` = 1000) and on the boundary (``n_boundary`` = 100); epochs an
        interior batch is reused (``resample_every`` = 4); on a ball, the fraction drawn at a
        radius uniform on [0, R] (``radial`` = 0.5), so that a ball in many dimensions is
        sampled inside as well as near its surface.
    optimiser
        :class:`~codesign.hjb.pinn.options.Optimiser`: θ's Adam rate, cosine-decayed
        (``lr`` 3e-3 → ``lr_final`` 1e-4); its gradient norm clipped to ``grad_clip`` (5; 0:
        off) times its running mean.
    design
        :class:`~codesign.hjb.pinn.options.DesignStep`: ρ's Adam rate, cosine-decayed (``lr``
        2e-3 → ``lr_final`` 5e-5), ``relative`` to |ρᵢ| (floored at 1% of the half-width of
        its bounds), second-moment decay ``beta2`` (0.99); N_up = ``update_every`` (1) epochs
        between ρ steps after ``warmup`` (300) θ epochs; each step clipped to ``max_step`` ·
        N_up exploration widths (0.015; 0: off), times min(1, ``track`` · L*/L̄), L̄ a 50-epoch
        mean of L_HJB and L* its lowest (4; 0: off): ρ moves only as fast as V̂ keeps up.
    exploration
        :class:`~codesign.hjb.pinn.options.Exploration`: N_r = ``n_rho`` samples of ω in the ρ
        loss (256), at designs ρᵢ = ρ + εᵢ, ``noise`` ``gaussian`` (default), ``uniform`` or
        ``none``, of width ``scale`` (0.15), ``relative`` to |ρ|; the network learns ∂V̂/∂ρ
        from it.
    stop
        :class:`~codesign.hjb.pinn.options.Stopping`: Algorithm 1's convergence stop
        (``enabled``; False runs every epoch). At the end of each ``window`` of 250 epochs
        (one policy round) it tests whether the window's mean ρ moved by at most ``rho_tol``
        (1e-2: ρ need only be within reach of the polish that follows,
        :mod:`~codesign.outer.polish`) relative from the last window's, and whether the
        window's mean L_HJB is not below (1 − ``loss_rtol``) (0.2 ≈ 1 − √0.65: per epoch,
        35% per 500-epoch window) × the last window's. The first time both hold, both rates
        decay over ``cooldown`` (250) epochs, ρ becomes the mean of its cool-down iterates
        and the run stops, converged. See :mod:`~codesign.hjb.pinn.stopping`.
    inner
        :class:`~codesign.hjb.pinn.options.InnerSolve`: a solve at a fixed design (the nested
        strategy's inner solves, ``evaluate``, the stochastic polish's solves) runs at most
        ``epochs`` (4000) from a fresh network and ``warm_epochs`` (1000) from the previous
        design's, and ends once its HJB loss has settled (the loss test of the stop, then the
        cool-down; its info records ``stop``), or once the running mean of L_HJB falls below
        ``tol`` (None: off). A warm solve whose RMS residual ends above
        ``WARM_RESIDUAL_FACTOR`` (3) × its warm start's is solved again afresh, and so is (by
        the nested strategy) one whose closed loop realises a cost more than the self-check's
        tolerance away from its ∫ωV̂; its info records ``warm_started``. A solve whose network
        leaves a relative HJB residual above 0.2% on held-out points ends with at most
        ``finish_iterations`` (1000; 0: off) L-BFGS iterations on the HJB loss at as many
        fixed points as the network has weights (at least 4 · ``n_interior``), until it meets
        0.2%, for at most 3× as long as its Adam epochs took (at least 10 s), kept only where it
        lowers the held-out residual; its info records ``finish``. The same finish refines a
        network at the design the outer loop settles on (:meth:`refined`). See
        :mod:`~codesign.hjb.pinn.finish`.
    runtime
        :class:`~codesign.hjb.pinn.options.Runtime`: ``dtype`` ``float32`` (default) or
        ``float64``; ``device`` ``cpu`` (default) or ``cuda[:N]``; ``threads`` of the fused
        kernel (None: the CPUs this process may use; the numbers do not depend on it) and
        ``torch_threads`` of torch's own CPU operations (1; more stall when another process
        holds a core, ``benchmarks/under_load.py``, and change the numbers); ``compile``
        (torch.compile of the exact tensor pass; None: CPU runs of ≥ 8000 epochs without the
        fused kernel) and ``fused`` (the fused CPU kernel; None: where it applies and builds),
        see :mod:`~codesign.hjb.pinn.acceleration`; epochs between history records
        (``history_stride`` = 100) and checkpoints (``checkpoint_every`` = 500); a
        ``progress`` bar (None: on a terminal), which ``verbose`` shows anywhere.

    Examples
    --------
    >>> import codesign
    >>> solver = codesign.PINNSolver(epochs=4000, seed=1, stop={"rho_tol": 0.02})
    >>> solver.epochs, solver.seed, solver.stop.rho_tol
    (4000, 1, 0.02)
    >>> res = codesign.solve("planar", solver, "simultaneous")   # Algorithm 1   # doctest: +SKIP
    """

    epochs: int = 10000
    seed: int = 0
    network: Network = field(default_factory=Network)
    loss: Loss = field(default_factory=Loss)
    collocation: Collocation = field(default_factory=Collocation)
    optimiser: Optimiser = field(default_factory=Optimiser)
    design: DesignStep = field(default_factory=DesignStep)
    exploration: Exploration = field(default_factory=Exploration)
    stop: Stopping = field(default_factory=Stopping)
    inner: InnerSolve = field(default_factory=InnerSolve)
    runtime: Runtime = field(default_factory=Runtime)

    name = "pinn"
    #: version 0.5's flat option names and their dotted ones (:mod:`~codesign.hjb.pinn.options`)
    RENAMED = RENAMED
    renamed = staticmethod(renamed)

    def __post_init__(self):
        """Check every option when the solver is built, before any solve; a group given as a
        dict becomes its dataclass."""
        validate_options(self)

    # ------------------------------------------------------------------ checks
    def check_applicable(self, problem: Problem) -> None:
        from ...domains import Ball

        bad = SolverNotApplicableError
        if self.network.output == "ball_bubble" and (problem.is_regulator or not isinstance(problem.domain, Ball)):
            raise bad("pinn: the ball_bubble output is for exit-time problems on a ball")
        if self.network.output == "quadratic" and not problem.is_regulator:
            raise bad("pinn: the quadratic output is for regulators (V(0) = 0); use softplus or linear")
        if self.network.output == "riccati" and not (problem.is_regulator and not problem.is_stochastic and not problem.p):
            raise bad("pinn: the riccati output is for deterministic regulators without uncertain parameters "
                      "(where the Hessian of V at 0 is the LQR's); use quadratic")
        self.torch_device()

    def resolved_formulation(self, problem: Problem) -> str:
        """The formulation ``auto`` stands for on this problem."""
        if self.loss.formulation != "auto":
            return self.loss.formulation
        return "residual" if problem.is_stochastic and not problem.is_regulator else "policy_iteration"

    def torch_device(self):
        """The torch device, or a clear error where it is not there."""
        import torch

        dev = str(self.runtime.device)
        if dev.startswith("cuda") and not torch.cuda.is_available():
            raise SolverNotApplicableError(
                f"pinn: device {dev!r} was asked for, but torch sees no CUDA device on this machine "
                "(torch.cuda.is_available() is False); set the option runtime.device=cpu")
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
        """Train V̂ around the fixed design ρ (``inner.epochs`` epochs, ``inner.warm_epochs`` from a warm start) and report ∫ωV̂."""
        self.check_applicable(problem)
        rho = problem.check_rho(rho)
        warm = warm_start is not None and isinstance(warm_start.value_function, PINNValue)
        t0 = time.perf_counter()
        net = warm_start.value_function.net if warm else None
        with training_threads(self.runtime.threads, self.runtime.torch_threads):
            sol = self._train_at(problem, rho, self.inner.warm_epochs if warm else self.inner.epochs, net, t0)
            if (warm and sol.success and np.isfinite(warm_start.residual)
                    and not sol.residual <= WARM_RESIDUAL_FACTOR * warm_start.residual):
                # The short warm-started run did not carry the network to the new design (IPOPT's
                # trial steps can be long); a fresh network's solve is far closer, so solve afresh.
                first = sol
                sol = self._train_at(problem, rho, self.inner.epochs, None, t0)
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
        if self.inner.finish_iterations > 0:
            finished = finish(tr, rho, self.inner.finish_iterations, max(FINISH_MIN_SECONDS, FINISH_TIME_FACTOR * (time.perf_counter() - t_train)))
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

        ``checkpoint`` is a file for the training state, written every ``runtime.checkpoint_every``
        epochs, on an interrupt and at the end (atomically); with ``resume`` the run
        continues from it when it exists, and ends exactly where the uninterrupted run with
        the same options and seed would have ended.
        """
        from .trainer import Trainer

        self.check_applicable(problem)
        rho0 = problem.check_rho(rho0)
        t0 = time.perf_counter()
        with training_threads(self.runtime.threads, self.runtime.torch_threads):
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
                    message=f"Algorithm 1: {e}; lower optimiser.lr or design.lr{kept}", epochs=e.epoch,
                    history=_records(tr), wall_time=tr.elapsed_before + time.perf_counter() - t0)
            wall = tr.elapsed_before + time.perf_counter() - t0
            sol = _solution(tr, wall)
        done = tr.epoch + 1
        stop = tr.stop.summary(done, self.epochs)
        message = f"Algorithm 1 ({tr.formulation}): {done} epochs, N_up = {self.design.update_every}"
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
        extra = {k: v for k, v in sol.info.items() if k.endswith("_error") or k in ("laplacian", "compiled", "laplacian_estimate")}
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

    # ------------------------------------------------------------------ the final design
    def refined(self, solution: HJBSolution) -> HJBSolution:
        """``solution``'s network refined at its design by the L-BFGS finish
        (:mod:`~codesign.hjb.pinn.finish`): Algorithm 1's network once the polish has chosen
        the design, or a network evaluated away from the design it was trained at. Adam's
        epochs over the explored designs leave a residual that the finish at the one design
        removes (mixed_quartic d = 20: V̂ 1.6% → 0.18%). It starts where the held-out relative
        residual is above :data:`REFINE_ABOVE`. The finish takes at most
        :data:`REFINE_TIME_FACTOR` times the training's seconds; where it does not lower the
        held-out residual, or does not apply, the solution is returned as it was, its info
        saying why. The network of ``solution`` is not changed."""
        from .trainer import Trainer

        V, rho = solution.value_function, np.asarray(solution.rho, float)
        if (not isinstance(V, PINNValue) or self.inner.finish_iterations == 0 or not solution.success
                or np.array_equal(solution.info.get("finish", {}).get("rho", ()), rho)):
            return solution  # nothing to refine, or finished at this design already
        if solution.info.get("laplacian") in ("sampled", "hutchinson"):  # before a trainer's LQR is solved
            return dataclasses.replace(solution, info={**solution.info, "finish": {
                "applied": False, "reason": "the diffusion term is a random estimate; a line search needs a fixed loss"}})
        pb, t0 = solution.problem, time.perf_counter()
        with training_threads(self.runtime.threads, self.runtime.torch_threads):
            tr = Trainer(self, pb, rho)
            if tr.net.output != V.net.output:
                return dataclasses.replace(solution, info={**solution.info, "finish": {
                    "applied": False, "reason": f"the head at this design would be {tr.net.output}, not {V.net.output}"}})
            tr.load_network(V.net)
            tr.refresh_region()
            seconds = max(FINISH_MIN_SECONDS, REFINE_TIME_FACTOR * float(solution.info.get("wall_time_s") or 0.0))
            record = finish(tr, rho, self.inner.finish_iterations, seconds, above=REFINE_ABOVE)
        record["seconds_total"] = time.perf_counter() - t0
        info = {**solution.info, "finish": record}
        if not record.get("kept"):
            return dataclasses.replace(solution, info=info)
        W = PINNValue(tr.net, rho, V.config, pb)
        tr.refresh_riccati(W.net, rho)
        what = (f"the network of {solution.nit} epochs, refined at ρ = {np.round(rho, 6).tolist()} by "
                f"{record['iterations']} L-BFGS iterations")
        return evaluated_solution(pb, W, rho, info, what, self.name, solution.nit)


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
    V = PINNValue(tr.net, rho, {"hidden": list(tr.s.network.hidden), "output": tr.net.output}, pb)
    tr.refresh_riccati(V.net, rho)  # the Hessian at 0 exactly P(ρ), in float64
    info = {"epochs": tr.epoch + 1, "L_HJB": tr.last.get("L_HJB"), "L_bdry": tr.last.get("L_bdry"),
            "formulation": tr.formulation, "wall_time_s": wall_time,
            "laplacian": tr.laplacian,
            "compiled": bool(tr.compiled and not (isinstance(tr._derivatives, Compiled) and tr._derivatives.failed)),
            "fused": bool(tr.fused or tr.fused_gradient)}
    if tr.estimate_noise is not None:
        # the estimate's variance in F (mean over the batch, an exponential mean over about 50
        # epochs) and that variance relative to L_HJB
        variance, loss = tr.estimate_noise
        info["laplacian_estimate"] = {"probes": int(tr.s.loss.probes), "variance": variance,
                                      "relative_variance": variance / loss if loss > 0 else None}
    what = f"trained {tr.epoch + 1} epochs ({tr.formulation}); final L_HJB {tr.last.get('L_HJB', 0):.3g}"
    return evaluated_solution(pb, V, rho, info, what, tr.s.name, tr.epoch + 1)
