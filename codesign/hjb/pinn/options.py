"""The PINN solver's settings, grouped as the method is: the network, the HJB loss and where
it is sampled, θ's optimiser, ρ's design step, the exploration of designs around ρ, the
convergence stop, the fixed-design (nested) solves, and the runtime.

Each group is a frozen dataclass that checks its own fields when it is built. A group may
also be given as a dict of its fields (``PINNSolver(stop={"rho_tol": 0.02})``), and the
command line names a field by its dotted path (``--option stop.rho_tol=0.02``).
:data:`RENAMED` maps the flat names of version 0.5 to their dotted ones.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal, Optional

from ...errors import SettingError
from ...settings import check_choices

__all__ = ["Network", "Loss", "Collocation", "Optimiser", "DesignStep", "Exploration", "Stopping",
           "InnerSolve", "Runtime", "GROUPS", "RENAMED", "renamed", "validate_options"]


def _at_least(group, minimum, *names):
    for key in names:
        value = getattr(group, key)
        if not (isinstance(value, (int, float)) and value >= minimum):
            raise SettingError(f"pinn: {group.PREFIX}.{key} must be ≥ {minimum}, got {value!r}")


def _finite_non_negative(group, *names):
    for key in names:
        value = getattr(group, key)
        if not (isinstance(value, (int, float)) and 0 <= value < float("inf")):
            raise SettingError(f"pinn: {group.PREFIX}.{key} must be ≥ 0 and finite (0: off), got {value!r}")


def _positive(group, *names):
    for key in names:
        value = getattr(group, key)
        if not (isinstance(value, (int, float)) and 0 < value < float("inf")):
            raise SettingError(f"pinn: {group.PREFIX}.{key} must be positive and finite, got {value!r}")


@dataclass(frozen=True)
class Network:
    """V̂'s network: tanh hidden layers and the output head."""

    PREFIX = "network"
    #: hidden-layer widths (three of 64, as in the paper)
    hidden: tuple[int, ...] = (64, 64, 64)
    #: the head: ``auto`` (``riccati`` for deterministic regulators whose linearisation has an
    #: LQR and no uncertain parameters, ``quadratic`` for other regulators, ``ball_bubble`` for
    #: exit-time problems on a ball, ``softplus`` otherwise), or one of them by name
    output: Literal["auto", "softplus", "linear", "quadratic", "riccati", "ball_bubble"] = "auto"
    #: the quadratic heads' quartic terms, V̂ += s‖μ ⊙ (Cξ) ⊙ (Dξ)‖² (μ = 1 + K of the trunk's outputs):
    #: ``auto`` (K = n, the state dimension), or K by number (0: none)
    quartic: object = "auto"
    #: the quadratic heads' correction: ``auto`` (low rank where it has fewer weights than the
    #: full (q × q) one: rank = the last hidden width H where q² − 2q > H), 0 (full), or the rank r
    rank: object = "auto"

    def __post_init__(self):
        check_choices(self, "pinn: network")
        if isinstance(self.hidden, list):
            object.__setattr__(self, "hidden", tuple(self.hidden))
        if not self.hidden or any(isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in self.hidden):
            raise SettingError(f"pinn: network.hidden must be positive whole widths, got {self.hidden!r}")
        for key, zero in (("quartic", "no quartic terms"), ("rank", "the full correction")):
            value = getattr(self, key)
            if isinstance(value, str) and value.strip().isdigit():  # from the command line
                object.__setattr__(self, key, value := int(value))
            if value != "auto" and (isinstance(value, bool) or not isinstance(value, int) or value < 0):
                raise SettingError(f"pinn: network.{key} must be 'auto' or a whole number ≥ 0 (0: {zero}), "
                                   f"got {value!r}")

    def quartic_terms(self, output: str, n: int) -> int:
        """K for a network with head ``output`` on n states (0 for heads other than the quadratic ones)."""
        if output not in ("quadratic", "riccati"):
            return 0
        return n if self.quartic == "auto" else int(self.quartic)

    def correction_rank(self, output: str, n: int) -> int:
        """r for a network with head ``output`` on n states (0: the full correction)."""
        if output not in ("quadratic", "riccati"):
            return 0
        if self.rank != "auto":
            return int(self.rank)
        H = self.hidden[-1]
        return H if n * n - 2 * n > H else 0


@dataclass(frozen=True)
class Loss:
    """The HJB loss: its formulation, weights and diffusion term."""

    PREFIX = "loss"
    #: ``auto`` (``residual`` for stochastic exit-time problems, ``policy_iteration`` otherwise),
    #: ``policy_iteration`` (the generalised HJB of a frozen policy) or ``residual`` (eq. (14))
    formulation: Literal["auto", "residual", "policy_iteration"] = "auto"
    #: epochs between refreshes of the frozen policy
    policy_update_every: int = 250
    #: with ``formulation=residual``: epochs of policy evaluation of the LQR control first
    policy_warmup: int = 0
    #: regulators: the residual is divided by ‖ξ‖² + origin_weight (0: off)
    origin_weight: float = 0.05
    #: weights of the interior and the boundary loss
    mu_h: float = 1.0
    mu_b: float = 1.0
    #: the diffusion term: ``exact``, ``sampled`` (two groups of ``probes`` of σ's columns, the
    #: coordinate axes for an isotropic σ, drawn without replacement: SDGD's sampled dimensions),
    #: ``hutchinson`` (two groups of ``probes`` Rademacher probes σv) or ``auto`` (exact up to
    #: n = 20, up to n = 100 where the fused kernel runs it; sampled above)
    laplacian: Literal["auto", "exact", "sampled", "hutchinson"] = "auto"
    probes: int = 8

    def __post_init__(self):
        check_choices(self, "pinn: loss")
        _at_least(self, 1, "policy_update_every", "probes")
        _at_least(self, 0, "policy_warmup")
        _finite_non_negative(self, "origin_weight", "mu_h", "mu_b")


@dataclass(frozen=True)
class Collocation:
    """Where the HJB residual is sampled."""

    PREFIX = "collocation"
    #: samples per epoch inside 𝕏 and on its boundary
    n_interior: int = 1000
    n_boundary: int = 100
    #: epochs an interior batch is reused
    resample_every: int = 4
    #: on a ball, the fraction of interior samples drawn at a radius uniform on [0, R] (the
    #: rest uniform on the ball): uniform samples leave the inside of a ball in many
    #: dimensions empty, and the residual is then never met there
    radial: float = 0.5

    def __post_init__(self):
        _at_least(self, 1, "n_interior", "n_boundary", "resample_every")
        if not (isinstance(self.radial, (int, float)) and 0.0 <= self.radial <= 1.0):
            raise SettingError(f"pinn: collocation.radial must lie in [0, 1], got {self.radial!r}")


@dataclass(frozen=True)
class Optimiser:
    """θ's Adam and its cosine schedule."""

    PREFIX = "optimiser"
    lr: float = 3e-3
    lr_final: float = 1e-4
    #: θ's gradient norm clipped to this multiple of its running mean (0: off)
    grad_clip: float = 5.0

    def __post_init__(self):
        _positive(self, "lr", "lr_final")
        _finite_non_negative(self, "grad_clip")


@dataclass(frozen=True)
class DesignStep:
    """ρ's Adam step in Algorithm 1."""

    PREFIX = "design"
    #: ρ's rate, cosine-decayed, relative to |ρᵢ| (floored at 1% of its bounds' half-width)
    lr: float = 2e-3
    lr_final: float = 5e-5
    relative: bool = True
    #: Adam's second-moment decay
    beta2: float = 0.99
    #: N_up, epochs between ρ steps, and θ epochs before the first one
    update_every: int = 1
    warmup: int = 300
    #: each step clipped to max_step · N_up exploration widths (0: off), times
    #: min(1, track · L*/L̄), L̄ a 50-epoch mean of L_HJB and L* its lowest (0: off)
    max_step: float = 0.015
    track: float = 4.0

    def __post_init__(self):
        _positive(self, "lr", "lr_final")
        _at_least(self, 1, "update_every")
        _at_least(self, 0, "warmup")
        _finite_non_negative(self, "max_step", "track")
        if not 0 <= self.beta2 < 1:
            raise SettingError(f"pinn: design.beta2 must be in [0, 1) (Adam's second-moment decay), got {self.beta2!r}")


@dataclass(frozen=True)
class Exploration:
    """The designs ρᵢ = ρ + εᵢ around ρ at which the ρ loss samples ω."""

    PREFIX = "exploration"
    #: N_r, samples of ω in the ρ loss
    n_rho: int = 256
    noise: Literal["gaussian", "uniform", "none"] = "gaussian"
    #: the width of εᵢ, relative to |ρ| by default
    scale: float = 0.15
    relative: bool = True

    def __post_init__(self):
        check_choices(self, "pinn: exploration")
        _at_least(self, 1, "n_rho")
        _finite_non_negative(self, "scale")


@dataclass(frozen=True)
class Stopping:
    """Algorithm 1's convergence stop (:mod:`codesign.hjb.pinn.stopping`)."""

    PREFIX = "stop"
    #: False: run every epoch
    enabled: bool = True
    #: epochs per window (one policy round)
    window: int = 250
    #: the window's mean ρ moved by at most this, relative, from the last window's ...
    rho_tol: float = 1e-2
    #: ... and the window's mean L_HJB is not below (1 − loss_rtol) × the last window's
    loss_rtol: float = 0.2
    #: epochs over which both rates decay before the run stops
    cooldown: int = 250

    def __post_init__(self):
        if not isinstance(self.enabled, bool):
            raise SettingError(f"pinn: stop.enabled must be true or false, got {self.enabled!r}")
        _at_least(self, 1, "window", "cooldown")
        if not (self.rho_tol >= 0 and 0 <= self.loss_rtol < 1):
            raise SettingError(f"pinn: stop.rho_tol must be ≥ 0 and stop.loss_rtol in [0, 1), "
                               f"got {self.rho_tol!r}, {self.loss_rtol!r}")


@dataclass(frozen=True)
class InnerSolve:
    """A solve at a fixed design: the nested strategy's inner solves, ``evaluate``, the
    stochastic polish's solves."""

    PREFIX = "inner"
    #: the most epochs from a fresh network, and from the previous design's network
    epochs: int = 4000
    warm_epochs: int = 1000
    #: the solve also stops once the running mean of L_HJB falls below this (None: off)
    tol: Optional[float] = None
    #: L-BFGS iterations of the finish (0: off), :mod:`codesign.hjb.pinn.finish`
    finish_iterations: int = 1000

    def __post_init__(self):
        _at_least(self, 1, "epochs", "warm_epochs")
        _at_least(self, 0, "finish_iterations")
        if self.tol is not None:
            _positive(self, "tol")


@dataclass(frozen=True)
class Runtime:
    """Where and how the numbers are computed, and what the run reports. None: decided by the
    run (the CPUs this process may use; compile and the fused kernel where they pay; a
    progress bar on a terminal)."""

    PREFIX = "runtime"
    dtype: Literal["float32", "float64"] = "float32"
    #: ``cpu`` or ``cuda[:N]``
    device: str = "cpu"
    #: the fused kernel's threads (None: the usable CPUs; the numbers do not depend on it) and
    #: torch's own (more stall when another process holds a core, and change the numbers)
    threads: Optional[int] = None
    torch_threads: int = 1
    #: torch.compile for the exact tensor pass (None: CPU runs of ≥ 8000 epochs without the kernel)
    compile: Optional[bool] = None
    #: the fused CPU kernel (None: where it applies and builds)
    fused: Optional[bool] = None
    #: epochs between history records and checkpoints
    history_stride: int = 100
    checkpoint_every: int = 500
    #: a progress bar (None: on a terminal, or with verbose)
    progress: Optional[bool] = None
    verbose: bool = False

    def __post_init__(self):
        check_choices(self, "pinn: runtime")
        for key in ("compile", "fused", "progress"):
            if getattr(self, key) not in (None, True, False):
                raise SettingError(f"pinn: runtime.{key} must be true, false or None (automatic), "
                                   f"got {getattr(self, key)!r}")
        if self.threads is not None:
            _at_least(self, 1, "threads")
        _at_least(self, 1, "torch_threads", "history_stride", "checkpoint_every")
        dev = str(self.device)
        if not (dev == "cpu" or dev.startswith("cuda")):
            raise SettingError(f"pinn: runtime.device must be cpu or cuda[:N], got {dev!r}")


#: The groups, by the PINN solver's field name.
GROUPS = {"network": Network, "loss": Loss, "collocation": Collocation, "optimiser": Optimiser,
          "design": DesignStep, "exploration": Exploration, "stop": Stopping, "inner": InnerSolve,
          "runtime": Runtime}

#: Version 0.5's flat option names and the dotted names that replaced them.
RENAMED = {
    "hidden": "network.hidden", "output": "network.output",
    "formulation": "loss.formulation", "policy_update_every": "loss.policy_update_every",
    "policy_warmup": "loss.policy_warmup", "origin_weight": "loss.origin_weight", "mu_h": "loss.mu_h",
    "mu_b": "loss.mu_b", "laplacian": "loss.laplacian", "probes": "loss.probes",
    "n_interior": "collocation.n_interior", "n_boundary": "collocation.n_boundary",
    "resample_every": "collocation.resample_every",
    "lr": "optimiser.lr", "lr_final": "optimiser.lr_final", "grad_clip": "optimiser.grad_clip",
    "rho_lr": "design.lr", "rho_lr_final": "design.lr_final", "rho_lr_relative": "design.relative",
    "rho_beta2": "design.beta2", "rho_update_every": "design.update_every", "rho_warmup": "design.warmup",
    "rho_max_step": "design.max_step", "rho_track": "design.track",
    "n_rho": "exploration.n_rho", "noise": "exploration.noise", "noise_scale": "exploration.scale",
    "noise_relative": "exploration.relative",
    "stop": "stop.enabled", "stop_window": "stop.window", "rho_tol": "stop.rho_tol",
    "loss_rtol": "stop.loss_rtol", "stop_cooldown": "stop.cooldown",
    "nested_epochs": "inner.epochs", "nested_warm_epochs": "inner.warm_epochs", "nested_tol": "inner.tol",
    "finish_iterations": "inner.finish_iterations",
    "dtype": "runtime.dtype", "device": "runtime.device", "threads": "runtime.threads",
    "torch_threads": "runtime.torch_threads", "compile": "runtime.compile", "fused": "runtime.fused",
    "history_stride": "runtime.history_stride", "checkpoint_every": "runtime.checkpoint_every",
    "progress": "runtime.progress", "verbose": "runtime.verbose",
}

_SWITCH = {"auto": None, "on": True, "off": False}


def renamed(old: str, value):
    """(dotted name, value) of a version-0.5 option: ``auto``/``on``/``off`` become None, True
    and False, and 0 for ``threads`` and ``nested_tol`` (automatic, off) becomes None."""
    new = RENAMED[old]
    if old in ("compile", "fused", "progress") and isinstance(value, str):
        value = _SWITCH.get(value.strip().lower(), value)
    elif old == "stop" and isinstance(value, str):
        value = value.strip().lower() != "off"
    elif old in ("threads", "nested_tol") and value == 0:
        value = None
    return new, value


def validate_options(solver) -> None:
    """Turn a group given as a dict into its dataclass (its own checks run as it is built),
    and check the solver's own fields; :class:`~codesign.errors.SettingError` on the first
    bad one."""
    for name, group in GROUPS.items():
        value = getattr(solver, name)
        if isinstance(value, dict):
            unknown = sorted(set(value) - {f.name for f in dataclasses.fields(group)})
            if unknown:
                raise SettingError(f"pinn: {name} has no setting {', '.join(unknown)}; its settings: "
                                   f"{', '.join(f.name for f in dataclasses.fields(group))}")
            value = group(**value)
            object.__setattr__(solver, name, value)
        elif not isinstance(value, group):
            raise SettingError(f"pinn: {name} must be a {group.__name__} or a dict of its settings, got {value!r}")
    for key in ("epochs", "seed"):
        if isinstance(getattr(solver, key), bool) or not isinstance(getattr(solver, key), int):
            raise SettingError(f"pinn: {key} must be a whole number, got {getattr(solver, key)!r}")
    if solver.epochs < 1:
        raise SettingError(f"pinn: epochs must be ≥ 1, got {solver.epochs!r}")
    if not 0 <= solver.seed < 2 ** 32:
        raise SettingError(f"pinn: seed must be a whole number 0 … {2 ** 32 - 1}, got {solver.seed!r}")
