"""The thread count of the BLAS libraries that NumPy and SciPy bring, for a block.

NumPy and SciPy each load their own BLAS (OpenBLAS on most Linux wheels), whose worker
threads spin for a while after each call. Inside a torch training loop the small LAPACK calls
of a step (a 4 × 4 Riccati equation, a Lyapunov solve) leave those threads spinning on the
cores that torch's own threads need (measured once on a 2-core machine as a fourfold slower
epoch, and since as no difference beyond the noise: the design notes, "Speed").
:func:`single_threaded_blas` limits every loaded BLAS (OpenBLAS, MKL, BLIS, through
threadpoolctl) to one thread for a block and restores the previous counts after.
"""

from __future__ import annotations

import contextlib

__all__ = ["single_threaded_blas", "blas_thread_counts"]


def blas_thread_counts() -> list[tuple[str, int]]:
    """(library path, thread count) of each BLAS loaded in this process."""
    from threadpoolctl import threadpool_info

    return [(info["filepath"], int(info["num_threads"])) for info in threadpool_info() if info["user_api"] == "blas"]


@contextlib.contextmanager
def single_threaded_blas():
    """Every loaded BLAS on one thread for the block, its thread count restored after."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield
