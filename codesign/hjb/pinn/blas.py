"""The thread count of the OpenBLAS libraries that NumPy and SciPy bring, for a block.

NumPy and SciPy each load their own OpenBLAS, whose worker threads spin for a while after
each call. Inside a torch training loop the small LAPACK calls of a step (a 4 × 4 Riccati
equation, a Lyapunov solve) leave those threads spinning on the cores that torch's own
threads need: measured on the 2-core machine, a load-positioning epoch went from 6.9 ms
to 27 ms. :func:`single_threaded_blas` sets every loaded OpenBLAS to one thread for a
block and restores the previous counts after; where no OpenBLAS is loaded (MKL,
Accelerate, or not Linux) it does nothing.
"""

from __future__ import annotations

import contextlib
import ctypes
import os

__all__ = ["single_threaded_blas", "openblas_libraries"]


def openblas_libraries() -> list[tuple[str, ctypes.CDLL, str]]:
    """(path, library, symbol prefix) of each OpenBLAS mapped into this process (Linux only)."""
    try:
        with open("/proc/self/maps", encoding="utf-8") as fh:
            paths = sorted({line.split()[-1] for line in fh if "openblas" in line.lower() and "/" in line})
    except OSError:
        return []
    found = []
    for path in paths:
        if not os.path.isfile(path):
            continue
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for prefix, suffix in (("scipy_openblas", "64_"), ("scipy_openblas", ""), ("openblas", "")):
            if hasattr(lib, f"{prefix}_set_num_threads{suffix}") and hasattr(lib, f"{prefix}_get_num_threads{suffix}"):
                found.append((path, lib, f"{prefix}|{suffix}"))
                break
    return found


def _functions(lib, tag):
    prefix, suffix = tag.split("|")
    get = getattr(lib, f"{prefix}_get_num_threads{suffix}")
    put = getattr(lib, f"{prefix}_set_num_threads{suffix}")
    get.restype = ctypes.c_int
    put.argtypes = [ctypes.c_int]
    return get, put


@contextlib.contextmanager
def single_threaded_blas():
    """Every loaded OpenBLAS on one thread for the block, its thread count restored after."""
    saved = []
    for _, lib, tag in openblas_libraries():
        get, put = _functions(lib, tag)
        saved.append((put, int(get())))
        put(1)
    try:
        yield
    finally:
        for put, count in saved:
            put(count)
