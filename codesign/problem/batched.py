"""Per-point CasADi functions evaluated on the rows of NumPy arrays, without copies through Python.

Calling a ``casadi.Function`` on NumPy arrays converts each argument to a ``DM`` element by
element (about 130 ns an element on this machine): at n = 100 states and 512 paths the
arguments of one Euler–Maruyama step's ∂_ρH took 20 ms to convert and 1 ms to evaluate. Here
the function is mapped over the batch (``Function.map``) and called through its buffer
(``Function.buffer``), whose arguments and results are the arrays' own memory: a column-major
(k, N) argument is a row-major (N, k) array, one point per row. The batch is padded to the
next power of two (at least :data:`SMALLEST_BATCH`) so that a shrinking set of paths reuses a
few mapped functions; each thread keeps its own, as a buffer holds pointers between calls.
Results are the same numbers as a plain call (the same compiled expression graph). A large
function is mapped in native code (:mod:`.native`).
"""

from __future__ import annotations

import threading

import casadi as ca
import numpy as np

from .native import native

__all__ = ["batched_call", "SMALLEST_BATCH"]

#: The smallest padded batch (a batch of one point is evaluated as one of this size).
SMALLEST_BATCH = 16

_local = threading.local()


def batched_call(F: ca.Function, args, count: int) -> list[np.ndarray]:
    """F's outputs at ``count`` points: ``args`` are (count, size_in(i)) arrays, one point a row,
    or 1-D arrays shared by every point; returns one (count, rows, cols) array per output
    (each point's output as a dense matrix)."""
    if count == 0:
        return [np.zeros((0, F.size1_out(j), F.size2_out(j))) for j in range(F.n_out())]
    size = max(SMALLEST_BATCH, 1 << max(0, count - 1).bit_length())
    buffer, evaluate = _mapped(F, size)
    keep = []  # the arrays whose memory the buffer points into, alive until the evaluation
    for i, a in enumerate(args):
        a = np.asarray(a, dtype=float)
        rows = a.reshape(1, -1) if a.ndim == 1 else a.reshape(len(a), -1)
        if rows.shape[1] != F.numel_in(i) or (a.ndim > 1 and len(rows) != count):
            raise ValueError(f"{F.name()}: argument {i} has shape {a.shape}; expected {count} rows (or one "
                             f"shared row) of {F.numel_in(i)} entries")
        padded = np.empty((size, rows.shape[1]))
        padded[: len(rows)] = rows
        padded[len(rows):] = rows[-1]  # a shared row fills the batch; a batch is padded by its last point
        keep.append(padded)
        buffer.set_arg(i, memoryview(padded))
    outs = []
    for j in range(F.n_out()):
        r, c = F.size1_out(j), F.size2_out(j)
        out = np.empty((size, c, r))
        keep.append(out)
        buffer.set_res(j, memoryview(out))
        outs.append(out)
    evaluate()
    return [o[:count].transpose(0, 2, 1) for o in outs]


def _mapped(F: ca.Function, size: int):
    """(the buffer of the map of F's dense form over ``size`` points, its evaluation), cached per thread."""
    cache = getattr(_local, "cache", None)
    if cache is None:
        cache = _local.cache = {}
    key = (id(F), size)
    hit = cache.get(key)
    if hit is None or hit[0] is not F:
        if not all(F.sparsity_out(j).is_dense() for j in range(F.n_out())) or \
                not all(F.sparsity_in(i).is_dense() for i in range(F.n_in())):
            ins = F.sx_in() if F.is_a("SXFunction") else F.mx_in()
            dense = ca.Function(F.name(), ins, [ca.densify(o) for o in F.call(ins)])
        else:  # only a dense function is compiled: a densified one is mostly stores of zeros
            dense = native(F)
        mapped = dense.map(size)
        hit = cache[key] = (F, mapped, *mapped.buffer())  # the map is kept with its buffer
    return hit[2:]
