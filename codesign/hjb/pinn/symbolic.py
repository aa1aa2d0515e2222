"""A trained value network written out as a CasADi expression, in float64.

The same graph as :meth:`ValueNetwork.forward` at one design ρ: the input normalisation,
the tanh trunk and every head (softplus with torch's threshold, linear, the quadratic and
Riccati heads with their quartic terms, the bubble), so that CasADi's code generator and ``Function.save`` carry the
network out of the library with nothing re-implemented by hand.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .network import QUADRATIC_HEADS
from .quadratic_head import correction_outputs

__all__ = ["network_expression"]

#: torch.nn.functional.softplus returns its input above this (its ``threshold``).
SOFTPLUS_THRESHOLD = 20.0


def _dm(t) -> ca.DM:
    return ca.DM(np.asarray(t.detach().cpu().double().numpy(), float))


def _trunk(net, z):
    *hidden, last = net.layers
    for layer in hidden:
        z = ca.tanh(ca.mtimes(_dm(layer.weight), z) + _dm(layer.bias))
    return ca.mtimes(_dm(last.weight), z) + _dm(last.bias)


def _inputs(net, rho: np.ndarray, x):
    rt = (rho - net.rho_center.double().numpy()) / net.rho_scale.double().numpy()
    xt = (x - _dm(net.x_center)) / _dm(net.x_scale)
    return ca.vertcat(ca.DM(rt), xt)


def network_expression(net, rho, x) -> ca.SX:
    """V̂(ρ, x) of ``net`` (without the Dirichlet data M the bubble head's caller adds) as an
    expression of the (n_in,) column x, ρ fixed at ``rho``."""
    rho = np.asarray(rho, float).reshape(-1)
    o = _trunk(net, _inputs(net, rho, x))
    vs = float(net.value_scale)
    if net.output in QUADRATIC_HEADS:
        q, r = net.n_quad, net.rank
        xi = x[:q] / _dm(net.x_scale)[:q]
        c = correction_outputs(q, r)
        lt = None
        if net.output == "riccati":
            lt = ca.DM(net.riccati_lt.double().numpy() + np.tensordot(
                rho - net.riccati_rho.double().numpy(), net.riccati_dlt.double().numpy(), axes=1))
            o0 = _trunk(net, _inputs(net, rho, ca.DM.zeros(net.n_in)))
        if not r:
            A = ca.reshape(o[:c], q, q).T  # torch's reshape(-1, q, q) is row-major
            if lt is not None:
                A = lt + (A - ca.reshape(o0[:c], q, q).T)
            y = ca.mtimes(A, xi)
        else:  # Lᵀξ + U((f − f(0)) ⊙ Vᵀξ)
            phi = o[:c] - o0[:c] if lt is not None else o[:c]
            y = ca.mtimes(_dm(net.rank_left), phi * ca.mtimes(_dm(net.rank_right).T, xi))
            if lt is not None:
                y = y + ca.mtimes(lt, xi)
        value = ca.dot(y, y)
        if net.quartic:  # t = (1 + o_K) ⊙ (Cξ) ⊙ (Dξ)
            t = (1 + o[c:]) * ca.mtimes(_dm(net.quartic_left), xi) * ca.mtimes(_dm(net.quartic_right), xi)
            value = value + ca.dot(t, t)
        return vs * value
    if net.output == "softplus":
        return vs * ca.if_else(o > SOFTPLUS_THRESHOLD, o, ca.log1p(ca.exp(o)))
    if net.output == "ball_bubble":
        q = net.n_quad
        xi = (x[:q] - _dm(net.x_center)[:q]) / _dm(net.x_scale)[:q]
        return vs * (1 - ca.dot(xi, xi)) * o
    return vs * o
