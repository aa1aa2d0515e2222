"""Bounded inputs: Algorithm 1's cost with a saturating actuator, as a ratio to the same run without.

Workloads, each ``codesign solve … --solver pinn --strategy simultaneous`` with a fixed number of
epochs (``stop=off``, so that both do the same work) and the default polish and self-check:

* ``planar``: the unbounded main job;
* ``planar_saturated``: the same plant with |u| ≤ 1 (clip), whose residual carries the
  actuator's minimum and whose closed loops saturate;
* ``planar_saturated tanh``: the non-quadratic cost.

The runs are interleaved in rounds (a rotating order), and each bounded run's time is divided
by the unbounded run's of the same round: the machine's drift cancels. Training time is
``result.json``'s ``wall_time_s``; the command's includes start-up, the polish and the check.
Time it alone::

    python benchmarks/bounded.py [--rounds 3] [--epochs 1500]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _common import machine, write  # noqa: E402

WORKLOADS = {
    "planar": ["planar"],
    "planar_saturated": ["planar_saturated"],
    "planar_saturated tanh": ["planar_saturated", "--param", "saturation=tanh"],
}


def run(name: str, epochs: int, out: Path) -> tuple[float, float, dict]:
    cmd = [sys.executable, "-m", "codesign", "solve", *WORKLOADS[name], "--solver", "pinn", "--strategy",
           "simultaneous", "--option", "stop.enabled=false", "--option", f"epochs={epochs}", "--out", str(out)]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=False, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    rec = json.loads((out / "result.json").read_text())
    return wall, float(rec["wall_time_s"]), rec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--epochs", type=int, default=1500)
    args = ap.parse_args()
    names = list(WORKLOADS)
    times = {k: [] for k in names}
    records = {}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.rounds):
            order = names[k % len(names):] + names[: k % len(names)]
            for name in order:
                wall, train, rec = run(name, args.epochs, Path(tmp) / f"{name.replace(' ', '_')}-{k}")
                times[name].append((wall, train))
                records[name] = {"rho": rec["rho"], "J": rec["J"], "status": rec["status"]}
                print(f"round {k}: {name}: {wall:.1f} s (training {train:.1f} s), status {rec['status']}", flush=True)
    rows = ["| run | command [s] (median) | training [s] (median) | × unbounded, command | × unbounded, training | ρ | status |",
            "|---|---|---|---|---|---|---|"]
    base = times["planar"]
    for name in names:
        w = [t[0] for t in times[name]]
        tr = [t[1] for t in times[name]]
        rw = [a[0] / b[0] for a, b in zip(times[name], base)]
        rt = [a[1] / b[1] for a, b in zip(times[name], base)]
        rows.append(f"| {name} | {statistics.median(w):.1f} | {statistics.median(tr):.1f} | "
                    f"{statistics.median(rw):.2f} ({min(rw):.2f}–{max(rw):.2f}) | "
                    f"{statistics.median(rt):.2f} ({min(rt):.2f}–{max(rt):.2f}) | "
                    f"{records[name]['rho'][0]:.5f} | {records[name]['status']} |")
    table = "\n".join(rows)
    md = (f"Bounded Algorithm 1 against the unbounded run, {args.epochs} epochs each (stop=off), {args.rounds} "
          f"interleaved rounds; {machine()['date']}\n\n{table}\n")
    print(md)
    write("bounded", {"machine": machine(), "epochs": args.epochs, "times": times, "records": records}, md)


if __name__ == "__main__":
    main()
