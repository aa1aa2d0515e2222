"""The quasi-Newton finish of a fixed-design solve: L-BFGS on the HJB loss at fixed points.

Adam's steps on resampled batches settle where the loss is a long, flat valley: the
residual that is left is smooth and of one sign, and V̂ carries its solution (the residual's
image under the inverse of the linearised HJB operator), which no further epoch removes. A
curvature-aware method on a fixed set of points crosses such a valley in tens of iterations,
as is common practice for PINNs (Adam, then L-BFGS). The finish is made at the solve's design
alone (no exploration over ρ), on points drawn as the epochs' are
(:meth:`.trainer.Trainer.collocation_points`), as many as the network has weights and at least
``4 · n_interior`` (:func:`finish_points`: on fewer, L-BFGS fits the points' own noise; on
mixed_quartic d = 50, 16 000 points for 30 500 weights took V̂ from 3.3% to 2.7% in 400
iterations, 32 000 to 1.8%), and it is judged on as many fresh points: it is made only where Adam's network leaves a relative residual above
:data:`TARGET` there, it stops once that target is met or once :data:`PATIENCE` chunks in a
row have not lowered the held-out residual, and the network kept is the iterate (Adam's
included) with the lowest RMS HJB residual there. The record (``info["finish"]`` of the
solution) holds both relative residuals, the iterations, the seconds and whether the finish
was kept.

The finish needs a deterministic loss: a Hutchinson estimate of the diffusion term draws new
probes at each evaluation, which a line search cannot compare, so it is skipped there (and
the record says why).
"""

from __future__ import annotations

import contextlib
import math
import time

import numpy as np

from ...heartbeat import stage
from ..base import residual_sample_count
from . import fused
from .loop import deferred_interrupts

__all__ = ["finish", "finish_points", "FINISH_SEED", "CHUNK"]

#: Seed of the finish's fixed points (and, + 1, of its held-out points).
FINISH_SEED = 104729
#: L-BFGS iterations between the checks of time, progress and interrupts.
CHUNK = 25
#: The relative HJB residual (:func:`codesign.hjb.base.relative_hjb_residual`) on held-out
#: points at which the finish stops, and below which it is not made.
TARGET = 2e-3
#: Chunks in a row without a lower held-out residual that end the finish.
PATIENCE = 3
#: Points of the finish per interior point of an epoch, at least.
POINTS_PER_INTERIOR = 4
#: The most points of the finish: their derivative pass holds about points · n · Σ widths
#: numbers (at d = 50 with three layers of 64, 32 000 points are 3e8 of them).
MAX_ENTRIES = 4e8
#: The points the relative residual's scale is taken on, at most (its terms are evaluated
#: point by point, with the problem's dense matrices: fewer where they are large,
#: :func:`codesign.hjb.base.residual_sample_count`).
SCALE_POINTS = 1024


def finish(tr, rho, iterations: int, max_seconds: float, above: float = TARGET) -> dict:
    """L-BFGS on ``tr.net`` at the fixed design ``rho`` until the relative HJB residual on
    held-out points is at most :data:`TARGET`, for at most ``iterations`` iterations and
    ``max_seconds``; returns the record. Nothing is done where Adam's network's relative
    residual is at most ``above`` (the target, by default). ``tr.net`` ends with the iterate,
    Adam's included, of lowest RMS residual on the held-out points."""
    torch = tr.torch
    if tr.estimated:
        return {"applied": False, "reason": f"the diffusion term is a random estimate ({tr.laplacian}: "
                                            f"{'sampled coordinates' if tr.laplacian == 'sampled' else 'Hutchinson probes'}); "
                                            "a line search needs a fixed loss"}
    t0 = time.perf_counter()
    count = finish_points(tr)
    held = _fixed_batch(tr, rho, count, FINISH_SEED + 1)
    scale = _term_scale(tr, rho, held.X[:residual_sample_count(tr.pb, SCALE_POINTS)])
    before = _rms_residual(tr, held)
    record = {"applied": False, "rho": [float(v) for v in np.asarray(rho, float)], "target": TARGET, "points": count,
              "held_out_relative_before": before / scale}
    if not before > max(above, TARGET) * scale:
        return {**record, "reason": "Adam's network meets the target" if above <= TARGET else
                f"Adam's network's relative residual is below {above:g}, where the finish starts"}
    fit = _fixed_batch(tr, rho, count, FINISH_SEED)
    saved = {k: v.detach().clone() for k, v in tr.net.state_dict().items()}
    opt = torch.optim.LBFGS([p for p in tr.net.parameters() if p.requires_grad], lr=1.0, max_iter=CHUNK,
                            history_size=50, tolerance_grad=0.0, tolerance_change=0.0, line_search_fn="strong_wolfe")
    boundary = None if tr.net.meets_boundary_exactly else _boundary(tr, rho, count)

    def closure():
        opt.zero_grad(set_to_none=True)
        loss = tr.s.loss.mu_h * tr.hjb_loss(fit)
        if boundary is not None:
            loss = loss + tr.s.loss.mu_b * tr.boundary_loss(*boundary)
        loss.backward()
        return loss

    done, best, worse, stopped = 0, before, 0, "iterations"
    with deferred_interrupts(tr), _batch_threads(torch):
        while done < iterations:
            stage(f"pinn: L-BFGS finish at rho = {np.round(np.asarray(rho, float), 6).tolist()}, iteration "
                  f"{done} of {iterations}, relative residual {best / scale:.3g} (target {TARGET:g})")
            opt.param_groups[0]["max_iter"] = step = min(CHUNK, iterations - done)
            opt.step(closure)
            done += step
            now = _rms_residual(tr, held)
            if now < best:  # the held-out points decide which iterate is kept (early stopping)
                best, worse = now, 0
                saved = {k: v.detach().clone() for k, v in tr.net.state_dict().items()}
            else:
                worse += 1
            stopped = ("not finite" if not math.isfinite(now) else "interrupted" if tr.stop_requested
                       else "target" if best <= TARGET * scale
                       else "held-out residual rising" if worse >= PATIENCE
                       else "max_seconds" if time.perf_counter() - t0 > max_seconds else None)
            if stopped:
                break
    tr.net.load_state_dict(saved)  # the best iterate on the held-out points (Adam's, if none is better)
    if tr.stop_requested:
        tr.interrupted = True
    return {**record, "applied": True, "kept": bool(best < before), "iterations": done, "stopped": stopped,
            "held_out_relative_after": best / scale, "seconds": time.perf_counter() - t0}


@contextlib.contextmanager
def _batch_threads(torch):
    """torch's operations on the kernel's threads for the block. An epoch's operations are
    small and run on one thread (:func:`.loop.training_threads`); the finish's are on tens of
    thousands of points, where threads pay: at d = 50 an iteration on 32 000 points took 0.9 s
    on two threads and 1.3 s on one (2026-12-24)."""
    before = torch.get_num_threads()
    torch.set_num_threads(max(before, fused.threads()))
    try:
        yield
    finally:
        torch.set_num_threads(before)


def finish_points(tr) -> int:
    """The finish's points: as many as the network has weights, at least ``4 · n_interior``, at
    most what :data:`MAX_ENTRIES` allows."""
    weights = sum(p.numel() for p in tr.net.parameters() if p.requires_grad)
    least = POINTS_PER_INTERIOR * int(tr.s.collocation.n_interior)
    cap = int(MAX_ENTRIES // (tr.pb.n_aug * sum(int(h) for h in tr.s.network.hidden)))
    return max(1, min(cap, max(least, weights)))


def _term_scale(tr, rho, X) -> float:
    """The RMS of the sum of the HJB terms' magnitudes at X under the current network, the
    scale of :func:`codesign.hjb.base.relative_hjb_residual`."""
    from ..base import hjb_residual_norms
    from .value import PINNValue

    V = PINNValue(tr.net, rho, {}, tr.pb)
    tr.refresh_riccati(V.net, tr.torch.as_tensor(np.asarray(rho, float)))
    res, rel = hjb_residual_norms(tr.pb, rho, V, X.detach().cpu().double().numpy()[:, : tr.pb.n_aug])
    return res / rel if rel > 0 else 1.0


def _fixed_batch(tr, rho, count: int, seed: int):
    """``count`` points of the residual's sampling region at the design ``rho`` alone."""
    from .network import tile_designs

    rng = np.random.default_rng(seed)
    X = tr._t(tr.collocation_points(rng, count))
    design = tr._t(np.asarray(rho, float)).reshape(1, -1)
    rho_i = tile_designs(design, count)
    return tr.batch_at(X, rho_i, design if tr.net.output == "riccati" else None)


def _boundary(tr, rho, count: int):
    from .region import boundary_points

    Xb = tr._t(boundary_points(tr.pb, np.random.default_rng(FINISH_SEED + 2), max(count // 10, 1)))
    return Xb, tr._t(np.asarray(rho, float)).reshape(1, -1).expand(Xb.shape[0], -1)


def _rms_residual(tr, b) -> float:
    """The RMS of the HJB residual F (unweighted) at the batch."""
    F = tr._hjb_residual(b)
    return float(tr.torch.sqrt((F * F).mean()).detach())
