"""How the PINN's exact derivative pass runs: the fused CPU kernel, ``torch.compile``, or eager
tensor operations, and when an estimate (sampled coordinates, or Hutchinson probes) replaces
the exact Laplacian.

The measurements behind the thresholds are in the documentation's design notes
(``docs/notes/speed.md``: one training step by method and dimension, ``benchmarks/laplacian.py``).
"""

from __future__ import annotations

import warnings
from typing import Optional

import numpy as np

from ...errors import UsageError
from . import fused

__all__ = ["EXACT_UP_TO", "FUSED_EXACT_UP_TO", "laplacian_pass", "COMPILE_MIN_EPOCHS", "compile_mode", "Compiled",
           "isotropic_diffusion", "fused_kernel_applies", "fused_gradient_applies",
           "FUSED_GRADIENT_UP_TO", "use_compile"]

#: ``loss.laplacian=auto`` switches to the sampled estimate above this state dimension ...
EXACT_UP_TO = 20
#: ... or, where the fused kernel runs the exact pass, above this one (the fused exact
#: step was faster than Hutchinson's 2 × 8 probes up to here; the exact pass has no variance).
FUSED_EXACT_UP_TO = 100
#: A deterministic residual takes ∂ₓV̂ from the fused kernel's forward pass up to this many
#: network inputs, and from torch's double backward above: the forward pass carries one
#: derivative per input through every layer, the reverse pass a fixed few (at d = 20 the
#: Riccati head's step took 161 ms forward against 15 ms reverse).
FUSED_GRADIENT_UP_TO = 2
#: ``runtime.compile`` None (automatic) compiles the exact derivative pass in runs of at least this many epochs
#: (the compile, seconds, is paid back after some hundreds of steps).
COMPILE_MIN_EPOCHS = 8000


def compile_mode(value: Optional[bool]) -> str:
    """``auto`` (None), ``on`` (True) or ``off`` (False) for the compile or fused setting."""
    return "auto" if value is None else ("on" if value else "off")


class Compiled:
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
                warnings.warn(f"pinn: torch.compile failed ({type(e).__name__}: {str(e)[:200]}); "
                              "training continues without it", RuntimeWarning, stacklevel=2)
                self.failed = True
        return self.eager(*args)


def isotropic_diffusion(problem) -> Optional[float]:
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


def fused_kernel_applies(solver, problem, iso: Optional[float], device, n_layers: int) -> bool:
    """Whether an exact pass would run through the fused CPU kernel (the ``fused`` option).

    It applies on the CPU to shared directions (an isotropic σ) and networks of at least two
    hidden layers; ``runtime.compile=True`` asks for the compiled tensor pass instead. Where it would
    apply but cannot be built, ``runtime.fused=True`` raises and None warns (once per process, by
    Python's warning filter) and uses the tensor pass.
    """
    mode = compile_mode(solver.runtime.fused)
    applies = (problem.is_stochastic and solver.loss.laplacian != "hutchinson" and iso is not None
               and device.type == "cpu" and n_layers >= 3)
    if mode == "off" or not applies or (mode == "auto" and compile_mode(solver.runtime.compile) == "on"):
        return False
    return _kernel_built(mode, "the fused Laplacian kernel", "the tensor implementation")


def _kernel_built(mode: str, what: str, instead: str) -> bool:
    """Whether the fused kernel is built; where it is not, ``runtime.fused=True`` raises and None
    warns (once per process) that ``instead`` is used."""
    if fused.library() is not None:
        return True
    if mode == "on":
        raise UsageError(f"pinn: runtime.fused=True, but the fused kernel could not be built ({fused.build_error}); "
                         "install a C++ compiler (g++) or leave runtime.fused automatic (None)")
    warnings.warn(f"pinn: {what} could not be built ({fused.build_error}); using {instead}", RuntimeWarning,
                  stacklevel=4)
    return False


def fused_gradient_applies(solver, problem, device, n_layers: int, output: str) -> bool:
    """Whether a deterministic problem's residual takes V̂ and ∂ₓV̂ from the fused kernel
    (:meth:`ValueNetwork.value_and_gradient`: one forward pass of first derivatives with the
    kernel's backward) instead of torch's double backward. The forward pass costs in
    proportion to the number of inputs (and, for the quadratic heads, to the n² outputs), so
    it is used up to :data:`FUSED_GRADIENT_UP_TO` inputs; ``runtime.fused=True`` asks for it
    in any dimension, ``False`` never, and otherwise as for :func:`fused_kernel_applies`."""
    mode = compile_mode(solver.runtime.fused)
    applies = (not problem.is_stochastic and device.type == "cpu" and n_layers >= 3 and output != "ball_bubble")
    if mode == "off" or not applies or (mode == "auto" and problem.n_aug > FUSED_GRADIENT_UP_TO):
        return False
    return _kernel_built(mode, "the fused kernel", "torch's double backward")


def laplacian_pass(solver, problem, fusable: bool) -> str:
    """The diffusion term's pass: ``none`` (a deterministic problem), ``exact``, ``sampled`` or
    ``hutchinson`` (the ``loss.laplacian`` setting; ``auto``: exact up to :data:`EXACT_UP_TO`
    states, or :data:`FUSED_EXACT_UP_TO` where the fused kernel runs it, sampled above)."""
    if not problem.is_stochastic:
        return "none"
    if solver.loss.laplacian != "auto":
        return solver.loss.laplacian
    return "exact" if problem.n <= (FUSED_EXACT_UP_TO if fusable else EXACT_UP_TO) else "sampled"


def use_compile(solver, problem, laplacian: str, fused_pass: bool, device, epochs: int) -> bool:
    """Whether the exact derivative pass is compiled (``compile``, for a run of ``epochs``)."""
    mode = compile_mode(solver.runtime.compile)
    exact_pass = laplacian == "exact"
    if mode != "auto":
        return mode == "on" and exact_pass
    return exact_pass and not fused_pass and device.type == "cpu" and epochs >= COMPILE_MIN_EPOCHS
