"""The epoch loop of a PINN training run: θ steps, ρ steps (Algorithm 1), policy refreshes,
history records, checkpoints, the progress bar and interrupts.

Ctrl-C or SIGTERM stops a run after the current epoch (a second one stops at once), so the
state stays consistent: it is checkpointed and the trainer is marked ``interrupted``.
"""

from __future__ import annotations

import contextlib
import math
import sys
import time
from typing import Optional

from .blas import single_threaded_blas
from ...cpus import usable_cpus
from ...interrupts import interrupts_handled_by
from .progress import ProgressBar
from .checkpoint import save_checkpoint
from .stopping import CONVERGED

__all__ = ["Diverged", "train", "training_threads"]

#: Nested strategy: ``nested_tol`` is tested on an exponential mean of L_HJB (weight 0.04
#: per epoch, about 25 epochs of memory) from this many epochs on.
NESTED_TOL_MIN_EPOCHS = 100


class Diverged(Exception):
    """Training produced a non-finite loss."""

    def __init__(self, epoch, lh, lb):
        super().__init__(f"training diverged at epoch {epoch}: L_HJB = {lh}, L_bdry = {lb}")
        self.epoch = epoch


@contextlib.contextmanager
def training_threads(count: Optional[int], torch_count: int = 1):
    """The threads of a training run for the block, restored after it.

    The fused kernel's pool runs on ``count`` threads (None: the CPUs this process may use,
    :func:`codesign.cpus.usable_cpus`). torch's own operations run on one thread: a step is
    hundreds of operations of some microseconds each, and each parallel one is an OpenMP
    region whose end waits for every thread of the team, so when another process holds a
    core a run slowed 4-9 times (``benchmarks/under_load.py``); on one thread (``torch_count``,
    default 1) they lose 10-25% of an epoch alone at d = 10, and the numbers do not depend
    on ``count``. NumPy's and
    SciPy's OpenBLAS run on one thread too (:mod:`codesign.hjb.pinn.blas`): their spinning workers
    would take the cores from the kernel's."""
    import torch

    from . import fused

    before = torch.get_num_threads()
    # resolved once: usable_cpus() reads the cgroup files, 0.4 ms at each of a run's kernel calls
    kernel_before = fused.set_threads(count or usable_cpus())
    torch.set_num_threads(max(1, int(torch_count)))
    try:
        with single_threaded_blas():
            yield
    finally:
        torch.set_num_threads(before)
        fused.set_threads(kernel_before)


def train(tr, epochs: int, update_rho: bool, start: int = 0) -> None:
    """Train epochs ``start, …, epochs − 1`` (with ρ steps when ``update_rho``); raises :class:`Diverged`."""
    s = tr.s
    tr.t_run = time.perf_counter()
    show = s.runtime.progress if s.runtime.progress is not None else (s.runtime.verbose or sys.stderr.isatty())
    tr.bar = ProgressBar(epochs, start=start, enabled=show)
    tr.interrupted = False
    tr.stop_requested = False
    done_saved = False
    try:
        with deferred_interrupts(tr):
            done_saved = _epochs(tr, epochs, update_rho, start)
    except KeyboardInterrupt:  # a second signal, or one outside the main thread
        tr.interrupted = True
    finally:
        tr.bar.close()
    if tr.checkpoint is not None and (tr.interrupted or tr.epoch + 1 == epochs or tr.stop.reason) \
            and not done_saved:
        save_checkpoint(tr, tr.checkpoint, tr.epoch + 1)


@contextlib.contextmanager
def deferred_interrupts(tr):
    """Inside the block a first SIGINT or SIGTERM asks ``tr`` to stop at its next check; a second interrupts."""
    def request_stop(signum, frame):
        if tr.stop_requested:
            raise KeyboardInterrupt
        tr.stop_requested = True

    with interrupts_handled_by(request_stop):
        yield


def _epochs(tr, epochs, update_rho, start) -> bool:
    """The loop itself; returns whether the last epoch's checkpoint is already written."""
    s = tr.s
    done_saved = False
    if tr.stop.reason == CONVERGED:  # a converged run, resumed: nothing left to do
        return True
    for k in range(start, epochs):
        tr.epoch = k
        if k > 0 and k % s.loss.policy_update_every == 0 and tr.formulation == "policy_iteration":
            # refresh the frozen policy (policy iteration)
            tr.target.load_state_dict(tr.net.state_dict())
            tr.policy_round += 1
            if tr.policy_round == 1 and update_rho:
                tr.lqr = None
        if k > 0 and k % s.loss.policy_update_every == 0 and update_rho:
            tr.refresh_region()  # the residual's sampling box follows ρ
        lh, lb = tr.theta_step(epochs)
        if not (math.isfinite(lh) and math.isfinite(lb)):
            raise Diverged(k, lh, lb)
        if not update_rho and s.inner.tol is not None:
            tr.ema = lh if k == start else 0.96 * tr.ema + 0.04 * lh
            if k - start >= NESTED_TOL_MIN_EPOCHS and tr.ema <= s.inner.tol:
                _record(tr, k, lh, lb, stopped="nested_tol")
                tr.last = {"L_HJB": lh, "L_bdry": lb}
                return done_saved
        tr.track(lh)
        if update_rho and k >= s.design.warmup and (k + 1) % s.design.update_every == 0:
            tr.Lr = tr.rho_step(epochs)
        tr.last = {"L_HJB": lh, "L_bdry": lb}
        if tr.stop.observe(k, lh, lambda: tr.rho.detach().cpu().numpy(), epochs) == CONVERGED:
            if update_rho:  # the mean of the cool-down's iterates (stopping.py)
                with tr.torch.no_grad():
                    tr.rho.copy_(tr.torch.as_tensor(tr.stop.average(), dtype=tr.rho.dtype))
            _record(tr, k, lh, lb, stopped=CONVERGED)
            return done_saved
        if k % s.runtime.history_stride == 0 or k == epochs - 1:
            _record(tr, k, lh, lb)
        if tr.bar.enabled:
            rho = tr.rho.detach().cpu().numpy().tolist()
            tr.bar.update(k + 1, f"rho={_short(rho)} L_PINN={s.loss.mu_h * lh + s.loss.mu_b * lb:.2e}")
        if tr.checkpoint is not None and (k + 1) % s.runtime.checkpoint_every == 0:
            save_checkpoint(tr, tr.checkpoint, k + 1)
            done_saved = k + 1 == epochs
        if tr.stop_requested:
            tr.interrupted = True
            return done_saved
    return done_saved


def _record(tr, k, lh, lb, **extra) -> None:
    """One history record: epoch, ρ, the losses and the wall time (a plain dict, checkpointable)."""
    s = tr.s
    tr.history.append({"epoch": k, "rho": tr.rho.detach().cpu().numpy().tolist(), "L_HJB": lh, "L_bdry": lb,
                       "L_PINN": s.loss.mu_h * lh + s.loss.mu_b * lb, "L_r": tr.Lr, "wall_time_s": tr.elapsed(), **extra})


def _short(values) -> str:
    return "[" + ", ".join(f"{v:.4g}" for v in values) + "]"
