"""The core set against a baseline revision, in one run: every case run with this tree and with
the baseline's, alternately, each as the whole command a user types.

    python benchmarks/core_set.py --baseline REV [--only planar,lqr5,...] [--repeats 1]

The baseline is checked out into a temporary folder (``git worktree``) and run from there with
the same interpreter and packages (``PYTHONPATH``), so that the two differ only in the
library's code. Each case records the command's wall time, the run's own ``wall_time_s``,
ρ, J, the status and, where the case has an exact or a reference design, ρ's distance from it.
Writes ``results/core_set.json`` and ``results/core_set.md``.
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results"

#: (name, command arguments after `codesign solve`, reference ρ or None, what the reference is)
CASES = [
    ("planar", ["problems/planar.py", "--solver", "pinn", "--strategy", "simultaneous"], [2.12823], "trajopt"),
    ("planar_nested", ["problems/planar.py", "--solver", "pinn", "--strategy", "nested"], [2.12823], "trajopt"),
    ("lqr5", ["problems/stochastic_lqr.py", "--solver", "pinn", "--strategy", "simultaneous"], [0.97324755131957],
     "closed form"),
    ("lqr20", ["problems/stochastic_lqr.py", "--solver", "pinn", "--strategy", "simultaneous", "--param", "d=20",
               "--param", "R=4"], [3.25346], "closed form"),
    ("mixed_quartic20", ["problems/mixed_quartic.py", "--solver", "pinn", "--strategy", "simultaneous", "--param",
                         "d=20"], None, "closed form (in the result's errors)"),
    ("plant", ["problems/load_positioning.py", "--solver", "pinn", "--strategy", "simultaneous"], None, ""),
    ("pendulum", ["problems/inverted_pendulum.py", "--solver", "pinn", "--strategy", "simultaneous"], None, ""),
    ("planar_saturated", ["problems/planar_saturated.py", "--solver", "pinn", "--strategy", "simultaneous"],
     [2.15809], "trajopt"),
]


def _run(tree: Path, args: list, out: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [sys.executable, "-m", "codesign", "solve", *args, "--seed", "0", "--out", str(out)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    row = {"command_s": wall, "exit": proc.returncode}
    try:
        r = json.loads((out / "result.json").read_text())
    except (OSError, ValueError):
        row["error"] = (proc.stderr or proc.stdout)[-400:]
        return row
    row.update(rho=r["rho"], J=r["J"], status=r["status"], run_s=r.get("wall_time_s"),
               interval=(r.get("rho_interval") or {}).get("half_width"),
               value_error=r.get("value_rel_l2_error"))
    return row


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--baseline", required=True, help="the git revision to compare with (e.g. a release's commit)")
    ap.add_argument("--only", default=",".join(c[0] for c in CASES))
    ap.add_argument("--repeats", type=int, default=1)
    a = ap.parse_args()
    chosen = [c for c in CASES if c[0] in a.only.split(",")]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "baseline"
        subprocess.run(["git", "worktree", "add", "--detach", str(base), a.baseline], cwd=ROOT, check=True,
                       capture_output=True)
        try:
            for name, args, ref, what in chosen:
                for k in range(a.repeats):
                    for label, tree in (("baseline", base), ("this tree", ROOT)):
                        print(f"{name} [{label}] {k + 1}/{a.repeats}", flush=True)
                        row = _run(tree, args, Path(tmp) / f"{name}-{label.replace(' ', '_')}-{k}")
                        if ref is not None and "rho" in row:
                            row["rho_error"] = max(abs(x - y) / abs(y) for x, y in zip(row["rho"], ref))
                        rows.append({"case": name, "code": label, "repeat": k, "reference": ref, **row})
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(base)], cwd=ROOT, capture_output=True)
    RESULTS.mkdir(exist_ok=True)
    payload = {"machine": machine(), "baseline": a.baseline, "rows": rows}
    tmpf = RESULTS / ".core_set.json.tmp"
    tmpf.write_text(json.dumps(payload, indent=1))
    os.replace(tmpf, RESULTS / "core_set.json")
    (RESULTS / "core_set.md").write_text(table(rows, a.baseline))
    print(table(rows, a.baseline))


def table(rows, baseline) -> str:
    out = ["| case | code | status | ρ | ρ error | interval ± | J | run s | command s |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        rho = ", ".join(f"{v:.5g}" for v in r.get("rho", [])) or "—"
        err = f"{r['rho_error']:.2%}" if "rho_error" in r else "—"
        iv = ", ".join(f"{v:.2g}" for v in r["interval"]) if r.get("interval") else "—"
        J = f"{r['J']:.6g}" if "J" in r else "—"
        run = f"{r['run_s']:.1f}" if r.get("run_s") is not None else "—"
        code = r["code"] if r["code"] != "baseline" else f"baseline {baseline}"
        out.append(f"| {r['case']} | {code} | {r.get('status', r.get('error', '?'))} | {rho} | {err} | {iv} | {J} | "
                   f"{run} | {r['command_s']:.1f} |")
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    main()
