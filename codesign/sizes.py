"""Size estimates made before any work: what a run would allocate, against what the machine has.

A request that cannot fit (a billion Monte Carlo paths, a basis of 10¹⁰ functions) is refused
at once with its numbers and what to change, never left to fail deep inside NumPy or torch
(a MemoryError, an allocation of terabytes) or to run until it is killed.
"""

from __future__ import annotations

import math
import os

from .errors import UsageError

__all__ = ["available_memory", "BYTES_PER_PATH", "MAX_PATHS", "check_paths"]

#: Bytes a closed-loop simulation holds per path and state coordinate (the state, its increments,
#: the feedback's intermediate arrays and the network's activations at a batch), and per path.
BYTES_PER_PATH = (128, 4096)
#: A path count that no memory estimate allows, whatever the machine (the estimate's own floor).
MAX_PATHS = 10 ** 9


def available_memory() -> float:
    """Bytes of memory available to a new allocation (MemAvailable; physical memory where
    /proc/meminfo cannot be read; infinity where neither can)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return float(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):
        return math.inf


def path_memory(paths: int, n: int = 1) -> float:
    """Estimated peak bytes of a simulation of ``paths`` paths in ``n`` state coordinates."""
    per_coordinate, per_path = BYTES_PER_PATH
    return float(paths) * (per_coordinate * n + per_path)


def check_paths(paths: int, what: str, n: int = 1) -> None:
    """Refuse ``paths`` simulated paths (``what`` names the setting) where their arrays would
    take more than half the memory available now."""
    need, have = path_memory(paths, n), available_memory()
    if paths > MAX_PATHS or need > 0.5 * have:
        largest = int(min(MAX_PATHS, 0.5 * have / path_memory(1, n)))
        raise UsageError(f"{what} = {paths} paths would need about {need / 1e9:.3g} GB of memory "
                         f"(this machine has {have / 1e9:.3g} GB available); give at most {largest}")
