"""Shared helpers: machine description, medians, result files."""

from __future__ import annotations

import os
import platform
import statistics
import time
from pathlib import Path

from codesign.io import write_json_atomic

RESULTS = Path(__file__).resolve().parent / "results"


def machine() -> dict:
    import casadi
    import numpy
    return {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "python": platform.python_version(), "platform": platform.platform(), "cpus": os.cpu_count(),
            "numpy": numpy.__version__, "casadi": casadi.__version__}


def median_time(fn, repeats: int = 3, warmup: int = 1) -> tuple[float, object]:
    out = None
    for _ in range(warmup):
        out = fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def write(name: str, record: dict, table_md: str) -> None:
    write_json_atomic(RESULTS / f"{name}.json", record)
    tmp = RESULTS / f".{name}.md.tmp"
    tmp.write_text(table_md)
    os.replace(tmp, RESULTS / f"{name}.md")


def save_figure(fig, path: Path) -> None:
    """Grid every axis, lay out and write the figure atomically (PNG, 120 dpi)."""
    for a in fig.axes:
        a.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=120)
    tmp.replace(path)
