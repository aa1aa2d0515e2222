"""Run the benchmarks and write one Markdown summary of their tables.

Each benchmark is a script here that writes ``results/<name>.json`` and ``results/<name>.md``;
this runner runs the chosen ones one after another (never two at once: the timings
would share the cores) and collects their tables into ``results/SUMMARY.md``. With
``--summary-only`` it only rebuilds the summary from the results already there.

    python benchmarks/run.py [--only laplacian,high_dim,...] [--summary-only]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"

#: (script, result name, what it measures), in the order of the summary.
BENCHMARKS = [
    ("laplacian", "laplacian", "PINN training step: naive loop of d backward passes (baseline), exact forward "
                               "Laplacian, Hutchinson, torch.compile; thread count"),
    ("high_dim", "high_dim", "stochastic LQR co-design at d = 5…100 with the PINN defaults, against the closed form"),
    ("time_to_rho", "time_to_rho", "time to ρ*: planar and the stochastic LQR at d = 5 and 10, every strategy"),
    ("callback_overhead", "callback_overhead", "the CasADi Callback's cost per call against the inner solve"),
    ("galerkin_dimension", "galerkin_dimension", "Galerkin cost against degree and dimension"),
    ("galerkin_degree", "galerkin_planar", "planar co-design time by Galerkin degree"),
    ("pinn_planar", "pinn_planar", "planar Algorithm 1 by seed, against Galerkin degree 10"),
    ("trajopt_tradeoff", "trajopt_tradeoff", "the open-loop baseline against its discretisation"),
    ("compare_planar", "compare_planar_time", "`codesign compare planar`: every solver × strategy"),
    ("export_speed", "export_speed", "one call of the exported controller per format against the library's feedback"),
]


def summary() -> None:
    parts = ["# Benchmark results\n", "Written by `python benchmarks/run.py`; each section is one script's table "
             "(its JSON beside it records the machine). Ratios are against the baseline measured in the same run.\n"]
    for script, name, what in BENCHMARKS:
        md = RESULTS / f"{name}.md"
        if md.exists():
            try:
                stamp = "measured " + json.loads((RESULTS / f"{name}.json").read_text())["machine"]["date"]
            except (OSError, ValueError, KeyError):
                stamp = "date not recorded"
            parts.append(f"\n## {script}: {what}\n\n`python benchmarks/{script}.py` ({stamp})\n\n"
                         + md.read_text().strip() + "\n")
    tmp = RESULTS / ".SUMMARY.md.tmp"
    tmp.write_text("\n".join(parts))
    os.replace(tmp, RESULTS / "SUMMARY.md")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", default=",".join(b[0] for b in BENCHMARKS))
    ap.add_argument("--summary-only", action="store_true")
    a = ap.parse_args()
    chosen = a.only.split(",")
    unknown = sorted(set(chosen) - {b[0] for b in BENCHMARKS})
    if unknown:
        sys.exit(f"unknown benchmark(s) {', '.join(unknown)}; choose from {', '.join(b[0] for b in BENCHMARKS)}")
    if not a.summary_only:
        for script in chosen:
            print(f"== {script}", flush=True)
            subprocess.run([sys.executable, str(HERE / f"{script}.py")], check=True)
    summary()
    print(f"wrote {RESULTS / 'SUMMARY.md'}")


if __name__ == "__main__":
    main()
