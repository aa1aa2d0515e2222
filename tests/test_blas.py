"""codesign/hjb/pinn/blas.py: NumPy's and SciPy's OpenBLAS on one thread for a block, restored after."""

import numpy as np
import pytest
import scipy.linalg  # noqa: F401  (loads SciPy's own OpenBLAS where it has one)

from codesign.hjb.pinn.blas import _functions, openblas_libraries, single_threaded_blas


def test_every_loaded_openblas_runs_on_one_thread_in_the_block_and_is_restored():
    libs = openblas_libraries()
    if not libs:
        pytest.skip("no OpenBLAS loaded here (MKL, Accelerate or not Linux): the block does nothing")
    counts = [_functions(lib, tag) for _, lib, tag in libs]
    before = [int(get()) for get, _ in counts]
    with single_threaded_blas():
        assert [int(get()) for get, _ in counts] == [1] * len(counts)
        np.linalg.solve(np.eye(3) * 2.0, np.ones(3))  # still computes
    assert [int(get()) for get, _ in counts] == before
