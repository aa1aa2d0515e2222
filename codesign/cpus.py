"""How many CPUs this process may use: its affinity mask, capped by a cgroup CPU quota.

``os.cpu_count()`` and torch's default thread count count the machine's cores, which a
container, a ``taskset`` or a CI runner's quota may not grant: threads beyond the grant only
wait for each other. :func:`usable_cpus` is the default thread count of the PINN's fused
kernel and the core count :mod:`codesign.sweep` divides among its workers.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
from pathlib import Path
from typing import Optional

__all__ = ["usable_cpus", "affinity_cpus", "cgroup_quota", "torch_on_one_thread"]


def affinity_cpus() -> int:
    """CPUs in this process's affinity mask (``os.cpu_count()`` where there is none)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def cgroup_quota(root: Path = Path("/sys/fs/cgroup"), cgroup_file: Path = Path("/proc/self/cgroup")) -> Optional[float]:
    """The CPU quota of this process's cgroup in CPUs (quota / period), or None if unlimited or unknown.

    cgroup v2: ``cpu.max`` (``"max 100000"`` or ``"200000 100000"``) of the process's cgroup
    and each of its parents (the tightest one); cgroup v1: ``cpu.cfs_quota_us`` and
    ``cpu.cfs_period_us`` (a quota of −1 is none)."""
    try:
        lines = cgroup_file.read_text().splitlines()
    except OSError:
        lines = []
    quotas = []
    for line in lines:
        parts = line.split(":", 2)
        if len(parts) != 3:
            continue
        _, controllers, path = parts
        rel = path.strip().lstrip("/")
        if controllers == "":  # v2 unified hierarchy: this cgroup and its parents
            here = root / rel if rel else root
            for folder in [here, *here.parents]:
                q = _v2(folder / "cpu.max")
                if q is not None:
                    quotas.append(q)
                if folder == root:
                    break
        elif "cpu" in controllers.split(","):
            for base in (root / "cpu", root / "cpu,cpuacct", root / controllers):
                q = _v1(base / rel) if rel else _v1(base)
                if q is None and rel:
                    q = _v1(base)  # a container sees its own cgroup at the mount's root
                if q is not None:
                    quotas.append(q)
                    break
    if not lines:  # no /proc/self/cgroup: look at the mount itself
        for q in (_v2(root / "cpu.max"), _v1(root / "cpu")):
            if q is not None:
                quotas.append(q)
    return min(quotas) if quotas else None


def _v2(path: Path) -> Optional[float]:
    try:
        quota, period = path.read_text().split()[:2]
    except (OSError, ValueError):
        return None
    if quota == "max":
        return None
    try:
        q, p = float(quota), float(period)
    except ValueError:
        return None
    return q / p if q > 0 and p > 0 else None


def _v1(folder: Path) -> Optional[float]:
    try:
        q = float((folder / "cpu.cfs_quota_us").read_text())
        p = float((folder / "cpu.cfs_period_us").read_text())
    except (OSError, ValueError):
        return None
    return q / p if q > 0 and p > 0 else None


def usable_cpus() -> int:
    """The affinity mask's CPU count, capped by the cgroup quota rounded up (at least 1)."""
    n = affinity_cpus()
    q = cgroup_quota()
    if q is not None:
        n = min(n, max(1, math.ceil(q - 1e-9)))
    return max(1, n)


@contextlib.contextmanager
def torch_on_one_thread():
    """torch's intra-op threads set to one for the block (where torch is loaded), restored after.

    For work made of many small torch operations (a simulation's batched feedback, a
    self-check): on one thread they are as fast alone, and they do not stall when another
    process holds a core (``benchmarks/under_load.py``)."""
    torch = sys.modules.get("torch")
    if torch is None:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)
