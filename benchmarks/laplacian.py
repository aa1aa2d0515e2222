"""PINN training-step time of the three ways to get the diffusion term (issue #7).

For the stochastic LQR in d ∈ {2, 5, 10, 20, 50, 100} and N ∈ {1000, 10000} samples, one
full θ step of Algorithm 1 (residual, loss, backward, Adam) with

* ``exact``: the forward pass carrying first and second derivatives along the n
  coordinate directions (the default up to n = 20);
* ``hutchinson``: ∂V̂ by reverse mode and the trace by 2 × 8 Rademacher probes, the
  product of two independent estimates being unbiased for the squared residual;
* ``naive``: the baseline, ∂V̂ by reverse mode and then one backward pass per coordinate
  for the Hessian diagonal (create_graph, so the loss can be differentiated);
* ``exact+compile``: the exact forward pass through ``torch.compile``, which
  ``compile=auto`` (the default) uses in Algorithm 1 runs of at least 8000 epochs with the
  exact pass (so the default 10000-epoch run up to d = 20); its compile time (the first step
  less a plain step) is reported separately, with the number of steps after which it has
  paid for itself.

A second table gives the thread count's effect (1 and 2 torch threads) on the exact and
Hutchinson steps.

Each (method, d, N) runs in its own process (so that its peak resident memory can be
read), 2 warm-up steps and the median of 5; the naive loop is the baseline in the same
run, and every time is also given as a ratio to it. A third table is the issue's acceptance
cell (d = 10, N = 1000) measured robustly: the naive, eager exact and compiled steps
interleaved in one process, 15 rounds of 5 consecutive steps of each, the ratio taken
within each round.

    python benchmarks/laplacian.py [--dims 2,5,10,20,50,100] [--samples 1000,10000]
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import machine, write  # noqa: E402


def trainer(method: str, d: int, N: int, threads: int = 2):
    """A trainer on the stochastic LQR whose θ step uses ``method`` for the diffusion term."""
    import numpy as np
    import torch

    from codesign.hjb.pinn import PINNSolver, _Trainer
    from codesign.loading import load_problem

    torch.set_num_threads(threads)
    pb = load_problem("stochastic_lqr", {"d": str(d), "R": "2"})[0]
    lap = "exact" if method in ("naive", "exact+compile") else method
    tr = _Trainer(PINNSolver(laplacian=lap, n_interior=N, seed=0, compile=method == "exact+compile"), pb,
                  np.array([1.0]))
    if method == "naive":
        def naive(b):
            X, rho_i = b["X"], b["rho"]
            Xg = X.detach().requires_grad_(True)
            V = tr.net(rho_i, Xg)
            D = torch.autograd.grad(V.sum(), Xg, create_graph=True)[0]
            diag = [torch.autograd.grad(D[:, i].sum(), Xg, create_graph=True)[0][:, i] for i in range(pb.n)]
            lap_ = tr.iso * torch.stack(diag, 1).sum(1)
            return tr._residual_from(b, V, D, lap_)
        tr._hjb_residual = naive
    return tr


def timed_step(tr) -> float:
    tr._cache = None  # a fresh batch each step: sampling is part of neither method's cost
    tr._batch()
    t0 = time.perf_counter()
    tr.theta_step(10)
    return time.perf_counter() - t0


def measure(method: str, d: int, N: int, steps: int = 5, threads: int = 2) -> dict:
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    tr = trainer(method, d, N, threads)
    times = [timed_step(tr) for _ in range(2 + steps)]
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    med = statistics.median(times[2:])
    return {"method": method, "d": d, "N": N, "threads": threads, "median_s": med, "first_step_s": times[0],
            "compile_s": times[0] - med if method == "exact+compile" else None,
            "peak_rss_mb": peak / 1024, "rss_growth_mb": (peak - base) / 1024}


def paired(d: int = 10, N: int = 1000, rounds: int = 15, block: int = 5, threads: int = 2) -> dict:
    """The naive loop, the eager exact pass and the compiled one interleaved in one process:
    each round times a block of ``block`` consecutive steps of each method (as training runs
    them, so each keeps its own memory and cache state) and takes the block's median, so that
    the machine's drifting load falls on all three alike; the ratio is taken within the round
    (median and quartiles over rounds).
    """
    methods = ("naive", "exact", "exact+compile")
    trs = {m: trainer(m, d, N, threads) for m in methods}
    for m in methods:  # warm-up, the compile included
        for _ in range(3):
            timed_step(trs[m])
    t = {m: [] for m in methods}
    for _ in range(rounds):
        for m in methods:
            t[m].append(statistics.median(timed_step(trs[m]) for _ in range(block)))

    def quartiles(v):
        q = statistics.quantiles(v, n=4)
        return {"median": statistics.median(v), "q1": q[0], "q3": q[2], "min": min(v), "max": max(v)}

    out = {"d": d, "N": N, "threads": threads, "rounds": rounds, "block": block,
           "median_s": {m: statistics.median(t[m]) for m in methods}}
    for m in ("exact", "exact+compile"):
        out[f"ratio_{m}"] = quartiles([a / b for a, b in zip(t["naive"], t[m])])
    return out


METHODS = ("naive", "exact", "hutchinson", "exact+compile")


def cell(method, d, N, threads=2):
    cmd = [sys.executable, __file__, "--worker", method, str(d), str(N), str(threads)]
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=1800, check=True).stdout
        row = json.loads(out.strip().splitlines()[-1])
    except (subprocess.SubprocessError, ValueError) as e:
        row = {"method": method, "d": d, "N": N, "threads": threads, "median_s": None, "error": str(e)[:200]}
    print(row, flush=True)
    return row


def main(dims, samples, compile_dims):
    rows = [cell(m, d, N) for N in samples for d in dims for m in METHODS
            if m != "exact+compile" or d in compile_dims]
    out = subprocess.run([sys.executable, __file__, "--paired"], capture_output=True, text=True, timeout=1800,
                         check=True).stdout
    pair = json.loads(out.strip().splitlines()[-1])
    print(pair, flush=True)
    threads = [cell(m, d, 1000, t) for m, d in (("exact", 10), ("hutchinson", 100)) for t in (1, 2)]
    ratio = (lambda a, b: f"{a / b:.1f}" if a and b else "–")
    num = (lambda v: "–" if v is None else f"{v:.4f}")
    md = ["| N | d | naive loop [s] | exact forward [s] | × faster | Hutchinson [s] | × faster | "
          "exact + torch.compile (default for long runs) [s] | × faster | compile time [s] (pays off after) | "
          "peak RSS naive / exact / Hutchinson [MB] |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for N in samples:
        for d in dims:
            r = {x["method"]: x for x in rows if x["d"] == d and x["N"] == N}
            nv, ex, hu, co = (r.get(m, {}).get("median_s") for m in METHODS)
            c = r.get("exact+compile", {}).get("compile_s")
            pays = f"{c:.0f} ({c / (ex - co):.0f} steps)" if c and ex and co and ex > co else ("–" if c is None else f"{c:.0f} (never)")
            mem = " / ".join(f"{r.get(m, {}).get('peak_rss_mb', float('nan')):.0f}" for m in METHODS[:3])
            md.append(f"| {N} | {d} | {num(nv)} | {num(ex)} | {ratio(nv, ex)} | {num(hu)} | {ratio(nv, hu)} | "
                      f"{num(co)} | {ratio(nv, co)} | {pays} | {mem} |")
    md.append("\nOne θ step of Algorithm 1 on the stochastic LQR (network 3 × 64 tanh, bubble head), median of 5 "
              "after 2 warm-ups, 2 torch threads, each cell in its own process.\n")
    md += ["| method | d | N | 1 thread [s] | 2 threads [s] | speed-up |", "|---|---|---|---|---|---|"]
    for m, d in (("exact", 10), ("hutchinson", 100)):
        t1, t2 = (next(x["median_s"] for x in threads if x["method"] == m and x["threads"] == t) for t in (1, 2))
        md.append(f"| {m} | {d} | 1000 | {num(t1)} | {num(t2)} | {ratio(t1, t2)} |")
    ms = pair["median_s"]
    md += ["", f"Interleaved in one process at d = {pair['d']}, N = {pair['N']} ({pair['rounds']} rounds, each "
           f"timing a block of {pair['block']} consecutive steps of each method, the block's median; the ratio "
           "is taken within the round):", "",
           "| method | median step [s] | × faster than the naive loop: median (quartiles; min–max) |",
           "|---|---|---|", f"| naive loop | {ms['naive']:.4f} | 1 |"]
    for m, label in (("exact", "exact forward, eager"), ("exact+compile", "exact forward, compiled")):
        q = pair[f"ratio_{m}"]
        md.append(f"| {label} | {ms[m]:.4f} | {q['median']:.1f} ({q['q1']:.1f}–{q['q3']:.1f}; "
                  f"{q['min']:.1f}–{q['max']:.1f}) |")
    md.append("\nCommand: `python benchmarks/laplacian.py`.")
    write("laplacian", {"machine": machine(), "rows": rows, "threads": threads, "paired": pair},
          "\n".join(md) + "\n")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--paired":
        print(json.dumps(paired()))
    elif len(sys.argv) > 1 and sys.argv[1] == "--worker":
        print(json.dumps(measure(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), threads=int(sys.argv[5]))))
    else:
        ap = argparse.ArgumentParser()
        ap.add_argument("--dims", default="2,5,10,20,50,100")
        ap.add_argument("--samples", default="1000,10000")
        ap.add_argument("--compile-dims", default="2,5,10,20")
        a = ap.parse_args()
        main([int(v) for v in a.dims.split(",")], [int(v) for v in a.samples.split(",")],
             [int(v) for v in a.compile_dims.split(",")])
