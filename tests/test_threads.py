"""The threads of a PINN run, and runs whose cores are shared.

The reference for the bit-for-bit tests is the same run on one thread, alone: the fused
kernel's blocks do not depend on the thread count and are reduced in block order, and
torch's own operations run on one thread in training (codesign.hjb.pinn.loop.training_threads).
"""

import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from codesign.cpus import cgroup_quota, usable_cpus
from codesign.hjb.pinn import PINNSolver, fused
from codesign.hjb.pinn.loop import training_threads
from codesign.loading import load_problem

SHORT = dict(epochs=120, seed=5, design={"warmup": 30}, network={"hidden": (32, 32)}, collocation={"n_interior": 300},
             exploration={"n_rho": 64}, stop={"enabled": False}, loss={"policy_update_every": 60})


def _run(problem, threads, fused=None):
    out = PINNSolver(**SHORT, runtime={"threads": threads, "fused": fused, "progress": False}).train_jointly(
        problem, problem.rho0)
    return out.rho, out.solution.integral_V, [h.L_HJB for h in out.history]


@pytest.fixture(scope="module")
def slqr():
    return load_problem("stochastic_lqr", {"d": "5"})[0]


@pytest.mark.parametrize("fused_pass", [None, False])
def test_training_gives_the_same_bits_on_one_and_two_threads(slqr, fused_pass):
    """Algorithm 1 on the stochastic LQR (d = 5), through the fused kernel and the tensor pass."""
    one = _run(slqr, 1, fused=fused_pass)
    two = _run(slqr, 2, fused=fused_pass)
    assert np.array_equal(one[0], two[0]) and one[1] == two[1] and one[2] == two[2]


def test_training_gives_the_same_bits_beside_busy_processes(slqr):
    """Two CPU-bound processes on this machine's cores change the run's time, not its numbers."""
    alone = _run(slqr, 2)
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        time.sleep(0.2)
        loaded = _run(slqr, 2)
    finally:
        for p in busy:
            p.kill()
            p.wait()
    assert np.array_equal(alone[0], loaded[0]) and alone[1] == loaded[1] and alone[2] == loaded[2]


def test_training_threads_sets_and_restores_both_counts():
    torch_before, kernel_before = torch.get_num_threads(), fused.set_threads(0)
    fused.set_threads(kernel_before)
    with training_threads(3):
        assert torch.get_num_threads() == 1 and fused.threads() == 3
    with training_threads(0):
        assert fused.threads() == usable_cpus()
    assert torch.get_num_threads() == torch_before and fused.set_threads(kernel_before) == kernel_before


def _cgroup(tmp_path, lines, files):
    (tmp_path / "proc").mkdir(parents=True)
    (tmp_path / "proc" / "cgroup").write_text("".join(line + "\n" for line in lines))
    for rel, text in files.items():
        path = tmp_path / "fs" / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return cgroup_quota(tmp_path / "fs", tmp_path / "proc" / "cgroup")


def test_cgroup_quota_v2_takes_the_tightest_of_the_cgroup_and_its_parents(tmp_path):
    q = _cgroup(tmp_path, ["0::/user.slice/job"], {"user.slice/job/cpu.max": "max 100000\n",
                                                    "user.slice/cpu.max": "150000 100000\n",
                                                    "cpu.max": "400000 100000\n"})
    assert q == 1.5


def test_cgroup_quota_v2_unlimited_and_v1(tmp_path):
    assert _cgroup(tmp_path / "a", ["0::/"], {"cpu.max": "max 100000\n"}) is None
    q = _cgroup(tmp_path / "b", ["4:cpu,cpuacct:/docker/x"], {"cpu,cpuacct/docker/x/cpu.cfs_quota_us": "50000\n",
                                                               "cpu,cpuacct/docker/x/cpu.cfs_period_us": "100000\n"})
    assert q == 0.5
    assert _cgroup(tmp_path / "c", ["4:cpu,cpuacct:/"], {"cpu,cpuacct/cpu.cfs_quota_us": "-1\n",
                                                          "cpu,cpuacct/cpu.cfs_period_us": "100000\n"}) is None


def test_usable_cpus_respects_the_affinity_mask():
    import os

    assert 1 <= usable_cpus() <= len(os.sched_getaffinity(0))
