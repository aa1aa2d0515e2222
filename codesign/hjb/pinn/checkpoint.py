"""A PINN run's checkpoint and the fingerprint a resumed run must match.

A checkpoint holds everything the remaining epochs depend on (network, frozen policy, both
optimisers, ρ, both random generators, the cached batch, the history), as tensors and plain
values that ``torch.load(weights_only=True)`` reads back. A resumed run therefore ends bit
for bit where the uninterrupted run ends. Files are written atomically.
"""

from __future__ import annotations

import numpy as np

from ...domains import Box
from ...errors import UsageError
from ...io import atomic_file
from ...settings import flatten
from .residual import Batch

__all__ = ["fingerprint", "save_checkpoint", "load_checkpoint", "FINGERPRINT_SEED"]

#: Seed of the fixed states at which a fingerprint probes the problem's functions.
FINGERPRINT_SEED = 7
#: Options that do not change the numbers, left out of the fingerprint; and ``epochs``, a
#: maximum, which a resumed run may raise to go on from where it stopped.
_NOT_NUMERICAL = {"runtime.verbose", "runtime.progress", "runtime.threads", "runtime.checkpoint_every",
                  "runtime.history_stride", "epochs"}


def fingerprint(solver, problem, rho0) -> dict:
    """What a checkpoint must match to be resumed: every option that changes the numbers,
    and the problem's functions at fixed points."""
    opts = {k: v for k, v in flatten(solver).items() if k not in _NOT_NUMERICAL}
    opts["network.hidden"] = [int(h) for h in solver.network.hidden]
    X = problem.sample(np.random.default_rng(FINGERPRINT_SEED), 4)
    names = ["drift", "input_matrix", "state_cost"] + (["diffusion"] if problem.is_stochastic else []) + \
        ([] if problem.is_regulator else ["terminal_cost"])
    probe = [problem.evaluate(k, X, rho0).ravel().tolist() for k in names]
    out = {"options": opts, "problem": problem.name, "n": problem.n, "l": problem.l, "n_aug": problem.n_aug,
           "rho0": [float(v) for v in rho0], "R": np.asarray(problem.control_weight, float).tolist(),
           "discount": float(problem.discount), "probe": probe}
    if problem.is_bounded:  # (absent for an unbounded problem, whose checkpoints predate the field)
        out["control_limit"] = [problem.saturation, problem.control_limit_at(np.asarray(rho0, float)).tolist()]
    return out


def _state_dict(tr, next_epoch: int) -> dict:
    torch = tr.torch
    return {
        "format": 2, "next_epoch": int(next_epoch), "fingerprint": tr.fingerprint,
        "net": tr.net.state_dict(), "target": tr.target.state_dict(),
        "opt": tr.opt.state_dict(), "rho": tr.rho.detach().clone(), "rho_opt": tr.rho_opt.state_dict(),
        "rng": tr.rng.bit_generator.state, "torch_gen": tr.torch_gen.get_state(),
        "policy_round": tr.policy_round,
        "policy_epochs": tr.policy_epochs,
        "lqr": None if tr.lqr is None else torch.as_tensor(tr.lqr, dtype=torch.float64),
        "region": None if tr.region is None else torch.as_tensor([tr.region.lower, tr.region.upper],
                                                                 dtype=torch.float64),
        "cache": None if tr._cache is None else tr._cache.state(), "history": list(tr.history),
        "last": dict(tr.last), "Lr": tr.Lr, "grad_norm": tr.grad_norm, "elapsed": tr.elapsed(),
        "stop": tr.stop.state(), "track": [tr.loss_mean, tr.loss_best],
        "estimate_noise": tr.estimate_noise,
    }


def save_checkpoint(tr, path, next_epoch: int) -> None:
    """Write the training state of ``tr`` atomically (temporary file, fsync, rename)."""
    with atomic_file(path) as tmp:
        tr.torch.save(_state_dict(tr, next_epoch), tmp)
    tr.checkpoint_epoch = int(next_epoch)


def load_checkpoint(tr, path) -> int:
    """Restore into ``tr`` the state saved by :func:`save_checkpoint`; returns the next epoch."""
    torch = tr.torch
    try:
        st = torch.load(path, map_location=tr.device, weights_only=True)
    except Exception as e:
        # not torch's own advice (weights_only=False would run code from the file)
        raise UsageError(f"cannot read the checkpoint {path}: it is truncated, corrupt or not a codesign "
                         f"checkpoint ({type(e).__name__}); delete it to start afresh") from None
    if not isinstance(st, dict) or "format" not in st:
        raise UsageError(f"{path} is not a codesign PINN checkpoint; delete it to start afresh")
    if st["format"] != 2:
        raise UsageError(f"{path} was written by another version of codesign (checkpoint format {st['format']}, "
                         "this one reads 2); delete it to start afresh")
    mine = tr.fingerprint
    theirs = st["fingerprint"]
    if theirs != mine:
        diff = [k for k in mine if mine[k] != theirs.get(k)]
        if "options" in diff:
            diff.remove("options")
            diff += [f"option {k} ({theirs['options'].get(k)!r} → {v!r})"
                     for k, v in mine["options"].items() if theirs["options"].get(k) != v]
        raise UsageError(f"the checkpoint {path} was written by a different run: {', '.join(diff)} differ; "
                         "resume with the same problem, parameters, options and seed, or delete it")
    tr.net.load_state_dict(st["net"])
    tr.target.load_state_dict(st["target"])
    tr.opt.load_state_dict(st["opt"])
    with torch.no_grad():
        tr.rho.copy_(st["rho"])
    tr.rho_opt.load_state_dict(st["rho_opt"])
    tr.rng.bit_generator.state = st["rng"]
    tr.torch_gen.set_state(st["torch_gen"].cpu())
    tr.policy_round, tr.policy_epochs = int(st["policy_round"]), int(st["policy_epochs"])
    tr.lqr = None if st["lqr"] is None else st["lqr"].numpy()
    region = st.get("region")
    tr.region = None if region is None else Box(tuple(region[0].tolist()), tuple(region[1].tolist()))
    tr._cache = None if st["cache"] is None else Batch.from_state(st["cache"])
    tr.history, tr.last, tr.Lr = list(st["history"]), dict(st["last"]), float(st["Lr"])
    tr.grad_norm = st.get("grad_norm")
    tr.loss_mean, tr.loss_best = st.get("track", [None, None])
    tr.estimate_noise = st.get("estimate_noise")
    tr.stop = tr.stop.resumed(st["stop"])  # this run's settings, the checkpoint's progress
    tr.elapsed_before = float(st["elapsed"])
    tr.epoch = int(st["next_epoch"]) - 1
    tr.checkpoint_epoch = int(st["next_epoch"])
    return int(st["next_epoch"])
