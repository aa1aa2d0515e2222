"""Bounded inputs: the control law, its running cost and the Hamiltonian's minimum, written once.

A problem with ``control_limit`` confines each input to |u_i| ≤ a_i(ρ). With a diagonal
R = diag(r), the Hamiltonian's control part splits by input, and with s = gᵀ∂ₓV:

* ``clip`` (the cost stays uᵀRu, u confined to the box):
  u_i = clip(−s_i / (2r_i), −a_i, a_i),   min_u = Σ_i r_i u_i² + s_i u_i;
* ``tanh`` (Lyshevski 1998; Abu-Khalaf & Lewis 2005): the non-quadratic cost
  W(u) = 2 Σ_i r_i a_i ∫₀^{u_i} atanh(v / a_i) dv = Σ_i r_i a_i² [(1 + y)ln(1 + y) + (1 − y)ln(1 − y)],
  y = u_i / a_i, whose minimiser is u_i = −a_i tanh(z_i), z_i = s_i / (2 r_i a_i), and
  min_u = −2 Σ_i r_i a_i² ln cosh z_i.

Both minima are C¹ in s (their s-gradient is the control u), so a Newton step on the HJB with
either substituted is a policy-iteration step, as for the quadratic cost. As a → ∞ both tend
to u = −½R⁻¹s, −¼ sᵀR⁻¹s.

The formulas are written once against a small namespace (:data:`NUMPY`, :data:`TORCH`,
:data:`CASADI`): batches of shape (N, m) in NumPy and torch, (m, 1) columns in CasADi.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["Actuator", "SATURATIONS", "NUMPY", "TORCH", "CASADI"]

#: The saturation models a bounded problem may name.
SATURATIONS = ("clip", "tanh")

_LN2 = math.log(2.0)


class _Numpy:
    """NumPy batches: (N, m) arrays, the last axis the inputs."""

    @staticmethod
    def clip(v, lo, hi):
        return np.minimum(np.maximum(v, lo), hi)

    tanh = staticmethod(np.tanh)

    @staticmethod
    def logcosh(z):
        return np.logaddexp(z, -z) - _LN2

    @staticmethod
    def xlogx(x):
        return np.where(x > 0, x * np.log(np.where(x > 0, x, 1.0)), 0.0)

    @staticmethod
    def total(v):
        return np.sum(v, axis=-1)

    @staticmethod
    def const(r, like):
        return np.asarray(r, float)


class _Torch:
    """torch batches: (N, m) tensors, autograd-ready."""

    @staticmethod
    def clip(v, lo, hi):
        import torch

        return torch.clamp(v, min=lo, max=hi)

    @staticmethod
    def tanh(z):
        return z.tanh()

    @staticmethod
    def logcosh(z):
        import torch

        return z.abs() + torch.nn.functional.softplus(-2.0 * z.abs()) - _LN2

    @staticmethod
    def xlogx(x):
        import torch

        return torch.xlogy(x, x)

    @staticmethod
    def total(v):
        return v.sum(-1)

    def __init__(self):
        self._consts = {}

    def const(self, r, like):
        import torch

        key = (id(r), like.dtype, like.device)
        hit = self._consts.get(key)
        if hit is None or hit[0] is not r:
            hit = (r, torch.tensor(np.asarray(r, float), dtype=like.dtype, device=like.device))
            self._consts[key] = hit
        return hit[1]


class _Casadi:
    """CasADi columns: (m, 1) SX/MX expressions."""

    @staticmethod
    def clip(v, lo, hi):
        import casadi as ca

        return ca.fmin(ca.fmax(v, lo), hi)

    @staticmethod
    def tanh(z):
        import casadi as ca

        return ca.tanh(z)

    @staticmethod
    def logcosh(z):
        # ln cosh of z clamped to ±30 plus the linear growth beyond: smooth at 0 to every order (a form
        # through |z| there has CasADi's second derivative at 0 wrong), finite for every z
        import casadi as ca

        zc = ca.fmin(ca.fmax(z, -30.0), 30.0)
        return ca.log(ca.cosh(zc)) + ca.fabs(z) - ca.fabs(zc)

    @staticmethod
    def xlogx(x):
        import casadi as ca

        return ca.if_else(x > 0, x * ca.log(ca.fmax(x, 1e-300)), 0.0)

    @staticmethod
    def total(v):
        import casadi as ca

        return ca.sum1(v)

    @staticmethod
    def const(r, like):
        import casadi as ca

        return ca.DM(np.asarray(r, float).reshape(-1, 1))


NUMPY, TORCH, CASADI = _Numpy(), _Torch(), _Casadi()


class Actuator:
    """The saturation model of a bounded problem: ``kind`` (``clip`` or ``tanh``) and r = diag(R).

    Every method takes the limit ``a`` (the inputs' bounds at the design, broadcast against
    ``s`` or ``u``) and a namespace ``ns`` (:data:`NUMPY`, :data:`TORCH` or :data:`CASADI`).
    """

    def __init__(self, kind: str, r):
        self.kind = kind
        self.r = np.asarray(r, float).ravel()

    def law(self, s, a, ns=NUMPY):
        """The minimising control of W(u) + sᵀu over |u| ≤ a, s = gᵀ∂ₓV."""
        r = ns.const(self.r, s)
        if self.kind == "clip":
            return ns.clip(-s / (2.0 * r), -a, a)
        return -a * ns.tanh(s / (2.0 * r * a))

    def hamiltonian_min(self, s, a, ns=NUMPY):
        """min_{|u| ≤ a} W(u) + sᵀu, summed over the inputs."""
        r = ns.const(self.r, s)
        if self.kind == "clip":
            u = ns.clip(-s / (2.0 * r), -a, a)
            return ns.total(r * u * u + s * u)
        return ns.total(-2.0 * r * a * a * ns.logcosh(s / (2.0 * r * a)))

    def cost(self, u, a, ns=NUMPY):
        """The running cost W(u) of the control, summed over the inputs (uᵀRu for ``clip``)."""
        r = ns.const(self.r, u)
        if self.kind == "clip":
            return ns.total(r * u * u)
        y = ns.clip(u / a, -1.0, 1.0)  # |u| ≤ a; rounding may put u a hair beyond
        return ns.total(r * a * a * (ns.xlogx(1.0 + y) + ns.xlogx(1.0 - y)))

    def hamiltonian_min_da(self, s, a):
        """∂/∂a of :meth:`hamiltonian_min` at fixed s, per input (NumPy): where the limit binds,
        2ra − |s| (clip; zero where it does not), −4ra ln cosh z + s tanh z (tanh)."""
        r = self.r
        if self.kind == "clip":
            return np.where(np.abs(s) > 2.0 * r * a, 2.0 * r * a - np.abs(s), 0.0)
        z = s / (2.0 * r * a)
        return -4.0 * r * a * NUMPY.logcosh(z) + s * np.tanh(z)

    def saturate(self, v, a, ns=NUMPY):
        """A control v confined to the bounds the way the model saturates: clip(v, −a, a), or
        a tanh(v / a) (the tanh model's image of a linear law; both equal v for small v)."""
        return ns.clip(v, -a, a) if self.kind == "clip" else a * ns.tanh(v / a)

    # ------------------------------------------------ a bounded variable for an optimiser
    # An NLP (the trajopt baseline) works on the variable y = u / a with simple bounds, |y| ≤ 1
    # (clip) or |y| ≤ 1 − TANH_MARGIN (tanh), in which the dynamics are linear and the control's
    # cost is convex. (A free w with u = a tanh(w) is not: deep in tanh's flat tails the cost's
    # w-gradient vanishes, and IPOPT stops there at a stationary point that is no optimum.)

    #: tanh: |y| stays this far inside 1, where W's slope 2ra·atanh(y) is finite and a bound that
    #: IPOPT relaxes by its bound_relax_factor (1e-8) still keeps ln(1 − |y|) defined. The optimal
    #: control reaches |y| = 1 − 1e-7 only where |z| > 8.4, and the cut changes u by at most 1e-7·a.
    TANH_MARGIN = 1e-7

    def from_variable(self, w, a, ns=NUMPY):
        """The control u = a ⊙ w of the optimiser's variable w."""
        return a * w

    def to_variable(self, v, a):
        """The variable w of a control v (NumPy): v / a confined to the variable's bounds
        (a tanh start a little further inside, where the cost's slope is moderate)."""
        y = np.asarray(v, float) / a
        bound = 1.0 if self.kind == "clip" else 0.999
        return np.clip(y, -bound, bound)

    def variable_bound(self) -> float:
        """|w| ≤ this: 1 for clip, 1 − :attr:`TANH_MARGIN` for tanh."""
        return 1.0 if self.kind == "clip" else 1.0 - self.TANH_MARGIN

    def cost_of_variable(self, w, a, ns=NUMPY):
        """W(u(w)) summed over the inputs: :meth:`cost` of u = a ⊙ w, r a² w² (clip) or
        r a² [(1 + w) ln(1 + w) + (1 − w) ln(1 − w)] (tanh), strictly convex in w on (−1, 1)."""
        return self.cost(self.from_variable(w, a, ns), a, ns)

    def saturated(self, u, a, tol: float = 1e-9):
        """Where each input is at its limit (NumPy): |u_i| ≥ (1 − tol) a_i (``clip``), or
        within 1% of it for ``tanh``, whose control reaches its bound only asymptotically."""
        t = tol if self.kind == "clip" else 1e-2
        return np.abs(u) >= (1.0 - t) * np.asarray(a, float)
