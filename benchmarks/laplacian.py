"""PINN training-step time of the ways to get the diffusion term.

For the stochastic LQR in d ∈ {2, 5, 10, 20, 50, 100} and N ∈ {1000, 10000} samples, one
full θ step of Algorithm 1 (residual, loss, backward, Adam) with

* ``fused``: the exact pass (first and second derivatives carried forward along the n
  coordinate directions) through the hand-written kernel of ``codesign.hjb.fused``, the
  default on the CPU up to n = 20;
* ``exact``: the same pass as tensor operations, eager (the implementation used on a
  GPU or with per-point directions);
* ``hutchinson``: ∂V̂ by reverse mode and the trace by 2 × 8 Rademacher probes, the
  product of two independent estimates being unbiased for the squared residual;
* ``sampled``: ∂V̂ by reverse mode and the trace from 2 × 8 coordinate axes sampled without
  replacement (SDGD's sampled dimensions), shared by the batch, through the fused kernel;
  ``laplacian=auto`` above n = 100 (``--estimates`` times it against the other two at
  d = 100, 300 and 1000, N = 1000: ``benchmarks/results/laplacian_estimates.md``);
* ``naive``: the baseline, ∂V̂ by reverse mode and then one backward pass per coordinate
  for the Hessian diagonal (create_graph, so the loss can be differentiated);
* ``exact+compile``: the tensor pass through ``torch.compile`` (``compile=on``; with
  ``compile=auto`` it is what long runs use where the fused kernel does not apply or
  cannot be built); its compile time (the first step less a plain step) is reported
  separately, with the number of steps after which it has paid for itself.

Each (d, N) cell builds the trainers of all its methods in one process and interleaves
them: rounds in an order that rotates from round to round, each timing a block of
consecutive steps of every method after one untimed step, the block's median; the time
is the median over rounds and the ratio to the naive loop is taken within each round, so
that the machine's drifting load falls on every method alike (cells run one process
after another moved by up to 2× with it). Peak resident memory is read in a separate
process per method and cell. A second table gives the thread count's effect (1 and 2
threads, as training sets them: the fused kernel's pool, torch's own operations on one
thread) on the exact and Hutchinson steps. A third is the issue's acceptance cell
(d = 10, N = 1000) with more rounds: 15 rounds of 5 steps of the naive loop, the eager
tensor pass, the compiled one and the fused kernel.

    python benchmarks/laplacian.py [--dims 2,5,10,20,50,100] [--samples 1000,10000]
    python benchmarks/laplacian.py --estimates [100,300,1000]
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

    from codesign.hjb.pinn import PINNSolver
    from codesign.hjb.pinn.residual import residual_from
    from codesign.hjb.pinn.trainer import Trainer as _Trainer
    from codesign.loading import load_problem

    pb = load_problem("stochastic_lqr", {"d": str(d), "R": "2"})[0]
    lap = "exact" if method in ("naive", "exact+compile", "fused") else method
    runtime = {"compile": method == "exact+compile", "fused": method in ("fused", "sampled")}
    tr = _Trainer(PINNSolver(seed=0, loss={"laplacian": lap}, collocation={"n_interior": N}, runtime=runtime), pb,
                  np.array([1.0]))
    if method == "naive":
        def naive(b):
            X, rho_i = b["X"], b["rho"]
            Xg = X.detach().requires_grad_(True)
            V = tr.net(rho_i, Xg)
            D = torch.autograd.grad(V.sum(), Xg, create_graph=True)[0]
            diag = [torch.autograd.grad(D[:, i].sum(), Xg, create_graph=True)[0][:, i] for i in range(pb.n)]
            lap_ = tr.iso * torch.stack(diag, 1).sum(1)
            return residual_from(tr, b, V, D, lap_)
        tr._hjb_residual = naive
    tr.bench_threads = threads
    return tr


def timed_step(tr) -> float:
    """One θ step with the threads of a training run (``training_threads``: the fused
    kernel's pool on ``tr.bench_threads`` threads, torch's own operations on one)."""
    from codesign.hjb.pinn.loop import training_threads

    with training_threads(tr.bench_threads):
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


def _quartiles(v):
    q = statistics.quantiles(v, n=4) if len(v) > 1 else [v[0]] * 3
    return {"median": statistics.median(v), "q1": q[0], "q3": q[2], "min": min(v), "max": max(v)}


def interleaved(d: int, N: int, methods, rounds: int | None = None, block: int | None = None,
                threads: int = 2, budget_s: float = 40.0) -> dict:
    """The methods' steps interleaved in one process (``methods[0]`` the baseline).

    Each round times a block of ``block`` consecutive steps of each method (as training
    runs them, so each keeps its own memory and cache state), after one untimed step, and
    takes the block's median. The order rotates from round to round: a block that follows
    the naive loop's runs slower (measured: about 5% for whichever method takes that place).
    The ratio to the baseline is taken within the round (median and quartiles over rounds).
    Without ``rounds`` and ``block``, they are chosen from the warm-up steps' times to fill
    about ``budget_s`` seconds (5 to 15 rounds of 1 to 3 steps).
    """
    methods = list(methods)
    trs = {m: trainer(m, d, N, threads) for m in methods}
    warm = {}
    for m in methods:  # warm-up, the compile included
        for _ in range(2):
            timed_step(trs[m])
        warm[m] = timed_step(trs[m])
    if block is None:
        block = 3 if sum(warm.values()) * 4 * 5 <= budget_s else 1
    if rounds is None:
        rounds = int(min(15, max(5, budget_s / (sum(warm.values()) * (block + 1)))))
    t = {m: [] for m in methods}
    for r in range(rounds):
        k = r % len(methods)
        for m in methods[k:] + methods[:k]:
            timed_step(trs[m])
            t[m].append(statistics.median(timed_step(trs[m]) for _ in range(block)))
    base = methods[0]
    return {"d": d, "N": N, "threads": threads, "rounds": rounds, "block": block,
            "median_s": {m: statistics.median(t[m]) for m in methods},
            "ratio": {m: _quartiles([a / b for a, b in zip(t[base], t[m])]) for m in methods[1:]}}


def paired(d: int = 10, N: int = 1000) -> dict:
    """The acceptance cell: naive loop, eager and compiled tensor pass, fused kernel, 15 rounds of 5 steps."""
    return interleaved(d, N, ("naive", "exact", "exact+compile", "fused"), rounds=15, block=5)


METHODS = ("naive", "exact", "hutchinson", "fused", "exact+compile")


def estimates(dims, N: int = 1000) -> None:
    """The exact fused step against the two estimates (sampled axes, Hutchinson probes) at
    large d, interleaved as above, the ratio to the exact step taken within each round."""
    cells = [_run("--interleaved", d, N, "fused,sampled,hutchinson") for d in dims]
    md = ["| d | N | exact, fused kernel [s] | sampled axes (2 × 8) [s] | × faster (quartiles) | "
          "Hutchinson (2 × 8) [s] | × faster (quartiles) |", "|---|---|---|---|---|---|---|"]
    for c in cells:
        if "error" in c:
            continue
        med, rat = c["median_s"], c["ratio"]
        q = (lambda m: f"{rat[m]['median']:.1f} ({rat[m]['q1']:.1f}–{rat[m]['q3']:.1f})")
        md.append(f"| {c['d']} | {c['N']} | {med['fused']:.4f} | {med['sampled']:.4f} | {q('sampled')} | "
                  f"{med['hutchinson']:.4f} | {q('hutchinson')} |")
    md.append("\nOne θ step of Algorithm 1 on the stochastic LQR (R = 2, network 3 × 64 tanh, bubble head), "
              "2 threads for the fused kernel, the three methods interleaved in one process as in "
              "`laplacian.md`. Command: `python benchmarks/laplacian.py --estimates`.")
    write("laplacian_estimates", {"machine": machine(), "cells": cells}, "\n".join(md) + "\n")


def thread_pair(method: str, d: int, N: int = 1000, rounds: int = 10, block: int = 3) -> dict:
    """One trainer, blocks of steps alternating between 1 and 2 threads (the kernel's pool;
    torch's own operations run on one thread in training either way)."""
    tr = trainer(method, d, N, 2)
    for _ in range(3):
        timed_step(tr)
    t = {1: [], 2: []}
    for r in range(rounds):
        for n in ((1, 2) if r % 2 == 0 else (2, 1)):
            tr.bench_threads = n
            timed_step(tr)
            t[n].append(statistics.median(timed_step(tr) for _ in range(block)))
    return {"method": method, "d": d, "N": N, "median_s": {n: statistics.median(v) for n, v in t.items()},
            "speedup": _quartiles([a / b for a, b in zip(t[1], t[2])])}


def _run(*args, timeout=3600):
    """This script in a fresh process with ``args``; its last output line as JSON (None on failure)."""
    cmd = [sys.executable, __file__, *map(str, args)]
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=True).stdout
        row = json.loads(out.strip().splitlines()[-1])
    except (subprocess.SubprocessError, ValueError) as e:
        row = {"args": list(map(str, args)), "error": str(e)[:300]}
    print(row, flush=True)
    return row


def main(dims, samples, compile_dims):
    cells = []
    for N in samples:
        for d in dims:
            methods = [m for m in METHODS if m != "exact+compile" or d in compile_dims]
            timing = _run("--interleaved", d, N, ",".join(methods))
            memory = {m: _run("--worker", m, d, N, 2) for m in methods}
            cells.append({"d": d, "N": N, "timing": timing, "memory": memory})
    pair = _run("--paired")
    threads = [_run("--threads", m, d) for m, d in (("fused", 10), ("exact", 10), ("hutchinson", 100))]

    num = (lambda v: "–" if v is None else f"{v:.4f}")
    md = ["| N | d | naive loop [s] | exact, fused kernel (default) [s] | × faster | exact, tensor pass [s] | "
          "× faster | exact, tensor pass + torch.compile [s] | × faster | compile time [s] (pays off after) | "
          "Hutchinson [s] | × faster | peak RSS naive / fused / tensor / Hutchinson [MB] |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in cells:
        tm, mem = c["timing"], c["memory"]
        med, rat = tm.get("median_s", {}), tm.get("ratio", {})
        ex, co = med.get("exact"), med.get("exact+compile")
        comp = mem.get("exact+compile", {}).get("compile_s")
        pays = ("–" if comp is None else f"{comp:.0f} ({comp / (ex - co):.0f} steps)" if ex and co and ex > co
                else f"{comp:.0f} (never)")
        ratio = (lambda m: f"{rat[m]['median']:.1f}" if m in rat else "–")
        rss = " / ".join(f"{mem[m].get('peak_rss_mb', float('nan')):.0f}" if m in mem else "–"
                         for m in ("naive", "fused", "exact", "hutchinson"))
        md.append(f"| {c['N']} | {c['d']} | {num(med.get('naive'))} | {num(med.get('fused'))} | {ratio('fused')} | "
                  f"{num(ex)} | {ratio('exact')} | {num(co)} | {ratio('exact+compile')} | {pays} | "
                  f"{num(med.get('hutchinson'))} | {ratio('hutchinson')} | {rss} |")
    md.append("\nOne θ step of Algorithm 1 on the stochastic LQR (network 3 × 64 tanh, bubble head), 2 torch "
              "threads. Each row's methods interleaved in one process (5–15 rounds in a rotating order, each "
              "a block of 1–3 steps of every method after one untimed step); time: the median over rounds of "
              "the block's median; × faster: the median over rounds of the within-round ratio to the naive "
              "loop. Peak RSS and compile time from a separate process per method.\n")
    md += ["| method | d | N | 1 thread [s] | 2 threads [s] | speed-up (quartiles) |", "|---|---|---|---|---|---|"]
    for th in threads:
        if "error" in th:
            continue
        q = th["speedup"]
        md.append(f"| {th['method']} | {th['d']} | {th['N']} | {th['median_s']['1']:.4f} | "
                  f"{th['median_s']['2']:.4f} | {q['median']:.2f} ({q['q1']:.2f}–{q['q3']:.2f}) |")
    md.append("\nThe same trainer, blocks of 3 steps alternating between 1 and 2 threads, 10 rounds.")
    if "error" not in pair:
        ms = pair["median_s"]
        md += ["", f"The acceptance cell, d = {pair['d']}, N = {pair['N']}, measured longer: {pair['rounds']} "
               f"rounds of {pair['block']} consecutive steps of each method (after one untimed step, in an order "
               "that rotates from round to round), the block's median; the ratio is taken within the round:", "",
               "| method | median step [s] | × faster than the naive loop: median (quartiles; min–max) |",
               "|---|---|---|", f"| naive loop | {ms['naive']:.4f} | 1 |"]
        for m, label in (("exact", "exact, tensor pass, eager"), ("exact+compile", "exact, tensor pass, compiled"),
                         ("fused", "exact, fused kernel (the default)")):
            q = pair["ratio"][m]
            md.append(f"| {label} | {ms[m]:.4f} | {q['median']:.1f} ({q['q1']:.1f}–{q['q3']:.1f}; "
                      f"{q['min']:.1f}–{q['max']:.1f}) |")
    md.append("\nCommand: `python benchmarks/laplacian.py`.")
    write("laplacian", {"machine": machine(), "cells": cells, "threads": threads, "paired": pair},
          "\n".join(md) + "\n")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--paired":
        print(json.dumps(paired()))
    elif len(sys.argv) > 1 and sys.argv[1] == "--interleaved":
        print(json.dumps(interleaved(int(sys.argv[2]), int(sys.argv[3]), sys.argv[4].split(","))))
    elif len(sys.argv) > 1 and sys.argv[1] == "--estimates":
        estimates([int(v) for v in (sys.argv[2] if len(sys.argv) > 2 else "100,300,1000").split(",")])
    elif len(sys.argv) > 1 and sys.argv[1] == "--threads":
        print(json.dumps(thread_pair(sys.argv[2], int(sys.argv[3]))))
    elif len(sys.argv) > 1 and sys.argv[1] == "--worker":
        print(json.dumps(measure(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), steps=2,
                                 threads=int(sys.argv[5]))))
    else:
        ap = argparse.ArgumentParser()
        ap.add_argument("--dims", default="2,5,10,20,50,100")
        ap.add_argument("--samples", default="1000,10000")
        ap.add_argument("--compile-dims", default="2,5,10,20")
        a = ap.parse_args()
        main([int(v) for v in a.dims.split(",")], [int(v) for v in a.samples.split(",")],
             [int(v) for v in a.compile_dims.split(",")])
