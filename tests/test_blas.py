"""codesign/hjb/pinn/blas.py: NumPy's and SciPy's BLAS on one thread for a block, restored after."""

import numpy as np
import pytest
import scipy.linalg  # noqa: F401  (loads SciPy's own BLAS where it has one)

from codesign.hjb.pinn.blas import blas_thread_counts, single_threaded_blas


def test_every_loaded_blas_runs_on_one_thread_in_the_block_and_is_restored():
    before = blas_thread_counts()
    if not before:
        pytest.skip("no BLAS that threadpoolctl knows is loaded here: the block does nothing")
    with single_threaded_blas():
        assert [n for _, n in blas_thread_counts()] == [1] * len(before)
        np.linalg.solve(np.eye(3) * 2.0, np.ones(3))  # still computes
    assert blas_thread_counts() == before
