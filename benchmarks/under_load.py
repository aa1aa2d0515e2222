"""PINN runs whose cores are shared: each time as a ratio to the same run alone.

Workloads, each a ``codesign solve … --solver pinn --strategy simultaneous`` with a fixed
number of epochs (``stop=off``) and the default self-check:

* ``planar``: the README's main job, 1500 epochs (ρ moves from epoch 1000 on; a deterministic problem: its residual
  needs first derivatives only, by double backward, so it always takes the tensor pass);
* ``slqr10``: the stochastic LQR at d = 10, R = 4, 800 epochs (ρ moves from epoch 300 on,
  ``rho_warmup=300``, so that "the same ρ" tests a moving design), through the fused kernel;
* ``slqr10-tensor``: the same with ``--option runtime.fused=false`` (a machine without a compiler).

Scenarios: alone (before and after the others, to show the machine's drift; the ratios
are to their mean), beside one and beside two CPU-bound processes
(``python -c 'while True: pass'``), and two identical runs started together (each run's
time; the table shows the slower). The time is the whole process's wall time, start-up
and self-check included; the training's own wall time (``result.json``) is kept too.

``--baseline DIR`` runs every workload and scenario from another checkout as well (for
example ``git worktree add /tmp/before <commit>``), interleaved with this one's, so that
"before" and "after" meet the same machine::

    python benchmarks/under_load.py [--baseline /tmp/before] [--workloads planar,slqr10,slqr10-tensor]

Time it alone: the busy processes are the only load it should have.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _common import machine, write  # noqa: E402

ROOT = HERE.parent
WORKLOADS = {
    "planar": ["planar", "--option", "epochs=1500"],
    "slqr10": ["stochastic_lqr", "--param", "d=10", "--param", "R=4", "--option", "epochs=800",
               "--option", "design.warmup=300"],
    "slqr10-tensor": ["stochastic_lqr", "--param", "d=10", "--param", "R=4", "--option", "epochs=800",
                      "--option", "design.warmup=300", "--option", "runtime.fused=false"],
}
SCENARIOS = ("alone", "busy1", "busy2", "pair", "alone_after")
LIMITS = {"busy1": 2.5, "busy2": 4.0, "pair": 2.5}  # the acceptance, as ratios to alone


def _command(tree: Path, workload: str, out: Path) -> list[str]:
    return [sys.executable, "-m", "codesign", "solve", *WORKLOADS[workload], "--solver", "pinn",
            "--strategy", "simultaneous", "--option", "stop.enabled=false", "--option", "runtime.progress=false", "--seed", "0",
            "--out", str(out)]


def _env(tree: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(tree) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _solves(tree: Path, workload: str, count: int, scratch: Path, timeout: float = 1800) -> list[dict]:
    """``count`` identical solves started together; each one's wall time, training time and ρ."""
    procs = []
    for i in range(count):
        out = scratch / f"{workload}-{time.monotonic_ns()}-{i}"
        procs.append((out, time.perf_counter(), subprocess.Popen(
            _command(tree, workload, out), cwd=tree, env=_env(tree), stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE, text=True)))
    rows = []
    for out, t0, p in procs:
        try:
            _, err = p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            _, err = p.communicate()
        wall = time.perf_counter() - t0
        try:
            rec = json.loads((out / "result.json").read_text())
            rows.append({"wall_s": wall, "train_s": rec.get("wall_time_s"), "rho": rec.get("rho"),
                         "status": rec.get("status"), "rc": p.returncode})
        except (OSError, ValueError):
            rows.append({"wall_s": wall, "train_s": None, "rho": None, "status": "no result", "rc": p.returncode,
                         "stderr": (err or "")[-300:]})
    return rows


def _busy(count: int) -> list[subprocess.Popen]:
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(count)]
    time.sleep(0.5)
    return procs


def scenario(tree: Path, workload: str, name: str, scratch: Path) -> dict:
    busy = _busy({"busy1": 1, "busy2": 2}.get(name, 0))
    try:
        rows = _solves(tree, workload, 2 if name == "pair" else 1, scratch)
    finally:
        for p in busy:
            p.kill()
            p.wait()
    return {"scenario": name, "runs": rows, "wall_s": max(r["wall_s"] for r in rows),
            "train_s": max((r["train_s"] or float("nan")) for r in rows)}


def _table(results: dict, trees: dict) -> str:
    lines = ["| workload | code | alone (s) | beside 1 busy | beside 2 busy | 2 runs together | same ρ in all |",
             "|---|---|---|---|---|---|---|"]
    for workload, per_tree in results.items():
        for label in trees:
            cells = {c["scenario"]: c for c in per_tree[label]}
            alone = (cells["alone"]["wall_s"] + cells["alone_after"]["wall_s"]) / 2
            rhos = {json.dumps(r["rho"]) for c in per_tree[label] for r in c["runs"]}
            ratio = [f"{cells[s]['wall_s'] / alone:.2f}×" + ("" if cells[s]['wall_s'] / alone <= LIMITS[s] else " ✗")
                     for s in ("busy1", "busy2", "pair")]
            lines.append(f"| {workload} | {label} | {alone:.1f} ({cells['alone']['wall_s']:.1f}, "
                         f"{cells['alone_after']['wall_s']:.1f}) | " + " | ".join(ratio)
                         + f" | {'yes' if len(rhos) == 1 else 'no: ' + ', '.join(sorted(rhos))} |")
    if "before" in trees:
        lines += ["", "Alone, this code against the baseline in the same run (mean of the two alone runs):", ""]
        for workload, per_tree in results.items():
            a = {lab: sum(c["wall_s"] for c in per_tree[lab] if c["scenario"].startswith("alone")) / 2 for lab in trees}
            t = {lab: sum(c["train_s"] for c in per_tree[lab] if c["scenario"].startswith("alone")) / 2 for lab in trees}
            lines.append(f"- {workload}: whole run {a['after']:.1f} s vs {a['before']:.1f} s "
                         f"({a['after'] / a['before']:.2f}×); training {t['after']:.1f} s vs {t['before']:.1f} s "
                         f"({t['after'] / t['before']:.2f}×)")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", type=Path, default=None, help="another checkout to run beside this one")
    ap.add_argument("--workloads", default=",".join(WORKLOADS), help="comma-separated (default all)")
    args = ap.parse_args(argv)
    trees = {"after": ROOT}
    if args.baseline is not None:
        trees = {"before": args.baseline.resolve(), "after": ROOT}
    workloads = [w for w in args.workloads.split(",") if w]
    bad = [w for w in workloads if w not in WORKLOADS]
    if bad:
        ap.error(f"unknown workload(s) {bad}; choose from {sorted(WORKLOADS)}")
    results = {}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="under_load-") as tmp:
        scratch = Path(tmp)
        for workload in workloads:
            per_tree = {label: [] for label in trees}
            for name in SCENARIOS:
                for label, tree in trees.items():  # before and after meet the same minute of the machine
                    cell = scenario(tree, workload, name, scratch)
                    per_tree[label].append(cell)
                    print(f"{workload:14s} {label:6s} {name:12s} wall {cell['wall_s']:7.1f} s  "
                          f"train {cell['train_s']:7.1f} s  rho {[r['rho'] for r in cell['runs']]}", flush=True)
            results[workload] = per_tree
    table = _table(results, trees)
    print(table)
    record = {"machine": machine(), "usable_cpus": _usable(), "trees": {k: str(v) for k, v in trees.items()},
              "workloads": {w: WORKLOADS[w] for w in workloads}, "limits": LIMITS, "results": results,
              "total_s": time.perf_counter() - t0}
    write("under_load", record, "# Under load (benchmarks/under_load.py)\n\n" + table)
    return 0


def _usable() -> int:
    from codesign.cpus import usable_cpus

    return usable_cpus()


if __name__ == "__main__":
    sys.exit(main())
