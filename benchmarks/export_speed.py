"""One call of the exported controller u(x), V(x) per format, against the library's own feedback.

For each solution (planar Galerkin and PINN, the stochastic LQR at d = 10 by Riccati and by
the PINN), in the same run:

* ``library``: the in-process feedback u = −½R⁻¹gᵀ∂ₓV̂ from the value function (the torch
  policy for a network: its autograd input gradient; NumPy/CasADi for Galerkin and Riccati);
* ``casadi``: the ``.casadi`` file loaded by ``casadi.Function.load``, called on one state;
* ``c (ctypes)``: the generated C compiled with the system compiler, one call through ctypes
  (Python's call overhead included);
* ``c (native)``: the same code called in a C loop (what a controller on a target pays);
* ``onnx``: onnxruntime on one state (a network; only where the extra ``[onnx]`` is installed).

Also one batch of 256 states through the library and through the CasADi function's map.
Every format is first checked by :func:`codesign.export.export_controller` (the check's
differences are in the table).

    python benchmarks/export_speed.py
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import machine, write  # noqa: E402

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402

from codesign.export import CONTROLLER_NAME, export_controller  # noqa: E402
from codesign.export.formats import load_c  # noqa: E402
from codesign.hjb import GalerkinSolver, PINNSolver, RiccatiSolver  # noqa: E402
from codesign.loading import load_problem  # noqa: E402

CASES = [
    ("planar", {}, [2.128], "galerkin degree 8", lambda: GalerkinSolver(degree=8)),
    ("planar", {}, [2.128], "pinn", lambda: PINNSolver(epochs=1500, seed=0)),
    ("stochastic_lqr", {"d": "10"}, None, "riccati", lambda: RiccatiSolver()),
    ("stochastic_lqr", {"d": "10"}, None, "pinn", lambda: PINNSolver(epochs=1500, seed=0)),
]
BATCH = 256

HARNESS = r"""
#include <stdio.h>
#include <time.h>
#include "%(name)s.h"
int main(void) {
    long long sz_arg, sz_res, sz_iw, sz_w;
    %(name)s_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    static long long iw[100000]; static double w[1000000];
    double x[%(n)d] = {%(x)s}, u[%(m)d], v[1];
    const double* arg[8] = {x}; double* res[8] = {u, v};
    double acc = 0; struct timespec t0, t1; long calls = %(calls)d;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (long i = 0; i < calls; ++i) { x[0] += 1e-12; %(name)s(arg, res, iw, w, 0); acc += u[0]; }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    printf("%%.6e %%g\n", ((t1.tv_sec - t0.tv_sec) + 1e-9 * (t1.tv_nsec - t0.tv_nsec)) / calls, acc);
    return 0;
}
"""


def per_call(fn, min_time: float = 0.3) -> float:
    """Median seconds per call over 5 rounds of at least ``min_time`` each."""
    fn()
    n = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        if time.perf_counter() - t0 >= min_time / 5:
            break
        n *= 2
    rounds = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        rounds.append((time.perf_counter() - t0) / n)
    return statistics.median(rounds)


def native_c(folder: Path, x: np.ndarray, m: int) -> float:
    """Seconds per call of the generated C in a C loop, compiled -O2 beside it."""
    src = folder / "harness.c"
    src.write_text(HARNESS % {"name": CONTROLLER_NAME, "n": len(x), "m": m, "calls": 20000,
                              "x": ", ".join(repr(float(v)) for v in x)})
    exe = folder / "harness"
    subprocess.run(["cc", "-O2", "-o", str(exe), str(src), str(folder / f"{CONTROLLER_NAME}.c"), "-lm"],
                   check=True, capture_output=True)
    return statistics.median(float(subprocess.run([str(exe)], check=True, capture_output=True, text=True)
                                   .stdout.split()[0]) for _ in range(5))


def library_feedback(problem, rho, vf):
    if hasattr(vf, "control"):
        return vf.control
    return lambda X: problem.feedback(X, rho, vf.gradient(X))


def measure(name, params, rho, label, make) -> dict:
    problem, _ = load_problem(name, params)
    rho = np.asarray(rho if rho is not None else problem.rho0, float)
    t0 = time.perf_counter()
    vf = make().solve(problem, rho).value_function
    solve_time = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    x1, XB = problem.sample(rng, 1), problem.sample(rng, BATCH)
    lib = library_feedback(problem, rho, vf)
    row = {"problem": name, "params": params, "solution": label, "solve_s": solve_time, "n": problem.n_aug,
           "library_s": per_call(lambda: lib(x1)), "library_batch_s": per_call(lambda: lib(XB))}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        rec = export_controller(problem, rho, vf, "casadi", folder / "casadi", source={"problem": name})
        f = ca.Function.load(str(folder / "casadi" / f"{CONTROLLER_NAME}.casadi"))
        fmap = f.map(BATCH)
        row["casadi_s"] = per_call(lambda: f(x1[0]))
        row["casadi_batch_s"] = per_call(lambda: fmap(XB.T))
        row["casadi_check"] = rec["check"]["agreement"]
        rec = export_controller(problem, rho, vf, "c", folder / "c", source={"problem": name})
        lib_c = load_c(folder / "c" / f"lib{CONTROLLER_NAME}.so", CONTROLLER_NAME, problem.n_aug, problem.m)
        row["c_ctypes_s"] = per_call(lambda: lib_c(x1))
        row["c_native_s"] = native_c(folder / "c", x1[0], problem.m)
        row["c_check"] = rec["check"]["agreement"]
        if label == "pinn" and _has_onnxruntime():
            from codesign.export.onnx_graph import load_onnx

            rec = export_controller(problem, rho, vf, "onnx", folder / "onnx", source={"problem": name})
            ort = load_onnx(folder / "onnx" / f"{CONTROLLER_NAME}.onnx")
            row["onnx_s"] = per_call(lambda: ort(x1))
            row["onnx_check"] = rec["check"]["agreement"]
    return row


def _has_onnxruntime() -> bool:
    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        return False
    return True


def table(rows) -> str:
    us = lambda s: f"{1e6 * s:.3g}" if s is not None else "—"  # noqa: E731
    lines = ["| solution | n | library µs | casadi µs | C ctypes µs | C native µs | ONNX µs | library 256 µs | "
             "casadi map 256 µs | max rel. diff u (casadi / C / ONNX) |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |"]
    for r in rows:
        diffs = " / ".join(f"{r[k]['u_max_relative']:.1e}" if k in r else "—"
                           for k in ("casadi_check", "c_check", "onnx_check"))
        lines.append(f"| {r['problem']} {r['solution']} | {r['n']} | {us(r['library_s'])} | {us(r['casadi_s'])} | "
                     f"{us(r['c_ctypes_s'])} | {us(r['c_native_s'])} | {us(r.get('onnx_s'))} | "
                     f"{us(r['library_batch_s'])} | {us(r['casadi_batch_s'])} | {diffs} |")
    return "\n".join(lines) + "\n"


def main():
    if "--table-only" in sys.argv:  # rebuild the table from the last results
        import json
        record = json.loads((Path(__file__).resolve().parent / "results" / "export_speed.json").read_text())
        rows, when = record["rows"], record["machine"]
    else:
        rows, when = [measure(*case) for case in CASES], machine()
    md = (f"One call of u(x), V(x) on one state, per format, against the library's feedback, in the same run "
          f"({when['date']}):\n\n" + table(rows))
    write("export_speed", {"machine": when, "rows": rows}, md)
    print(md)


if __name__ == "__main__":
    main()
