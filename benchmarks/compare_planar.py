"""`codesign compare planar` with default options: every solver with every strategy.

Writes the comparison into benchmarks/results/compare_planar/ and the total wall time,
which the issue bounds by 5 minutes on this 2-core machine.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, machine, write  # noqa: E402

from codesign.compare import compare  # noqa: E402
from codesign.loading import load_problem  # noqa: E402


def main():
    pb = load_problem("planar")[0]
    t0 = time.perf_counter()
    rows = compare(pb, "planar", RESULTS / "compare_planar")
    wall = time.perf_counter() - t0
    table = (RESULTS / "compare_planar" / "comparison.md").read_text()
    write("compare_planar_time", {"machine": machine(), "wall_s": wall, "pairs": len(rows)},
          table + f"\nTotal wall time of `codesign compare planar` (solves and simulations): {wall:.0f} s.\n")


if __name__ == "__main__":
    main()
