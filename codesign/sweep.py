"""Repeated experiments over seeds: ``codesign sweep``.

Each seed runs as ``codesign solve`` would, in its own folder ``OUT/seed-K/`` (result,
solution, model, checkpoint), its control law then simulated (``simulation.json``). The
sweep writes ``summary.{md,csv,json}`` (mean and standard deviation of the final ρ, J and
simulated J) and two figures with ±1 std bands, ``rho_band.png`` and ``loss_band.png``.

Executors:

* ``process`` (default): a local process pool of ``workers`` processes, each given
  ``usable CPUs // workers`` kernel threads so that parallel runs do not fight over cores.
* ``dask``: a Dask distributed cluster (``pip install -e ".[dask]"``): a
  ``LocalCluster`` by default, or an existing scheduler given by its address.

Sweeps are resumable: a seed whose folder holds a finished result (and simulation) is
skipped; an interrupted seed continues from its checkpoint (PINN runs). Ctrl-C or SIGTERM
asks every running seed to checkpoint and stop, then writes the finished seeds' summary.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from .cpus import usable_cpus
from .errors import UsageError
from .heartbeat import stage
from .io import read_json, write_json_atomic
from .loading import load_problem
from .outer import Polish
from .registry import solver_from_options, solver_options
from .runs import check_run_files, prepare_folder, resumable, run, save_run, simulation_record
from .selfcheck import SelfCheck
from .simulation import simulate
from .sweep_summary import FINISHED, summarize
from .vocabulary import RunStatus

__all__ = ["SweepJob", "run_seed", "sweep", "summarize"]



@dataclass(frozen=True)
class SweepJob:
    """One seed of a sweep; plain data so that it travels to any worker."""

    spec: str
    params: dict
    solver: str
    strategy: str
    options: dict
    seed: int
    out: str
    threads: int = 1
    simulate: bool = True
    samples: int = 2000
    check: dict = field(default_factory=dict)  #: the self-check's settings (SelfCheck fields)
    polish: dict = field(default_factory=dict)  #: the polish's settings (Polish fields)
    extra: dict = field(default_factory=dict)


_running = False  #: a seed is running here (an idle worker lets an interrupt pass, not to break the pool)
_stopping = False  #: this worker was asked to stop (a second request changes nothing)


def _interrupt(signum, frame):
    global _stopping
    if _stopping:
        return
    _stopping = True
    if _running:
        raise KeyboardInterrupt


_stop_event = None  #: set by the parent when the sweep is interrupted (a worker's copy)


def _worker_init(stop_event=None):
    # Own process group: a terminal's Ctrl-C reaches only the parent, which forwards one
    # SIGTERM to each worker. A worker turns SIGTERM into KeyboardInterrupt, which a PINN
    # run answers by finishing its epoch, checkpointing and returning a partial result. A
    # worker that was still starting (signals ignored) when the SIGTERM came learns of the
    # stop from ``stop_event`` before its next seed.
    global _stop_event
    _stop_event = stop_event
    os.setpgrp()
    signal.signal(signal.SIGTERM, _interrupt)


@contextlib.contextmanager
def _children_ignore_signals():
    """SIGINT and SIGTERM ignored while workers start (it survives their exec): one still starting
    when an interrupt is forwarded lives on (not a broken pool) until :func:`_worker_init`."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {sig: signal.signal(sig, signal.SIG_IGN) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


def _done(folder: Path, want_sim: bool) -> dict | None:
    try:
        rec = read_json(folder / "result.json")
    except (OSError, ValueError):
        return None
    if rec.get("status") not in FINISHED + (RunStatus.UNVERIFIED,):  # a finished run, checked or not
        return None
    try:
        check_run_files(folder, rec)
    except UsageError:  # its files are not all this run's: run it again
        return None
    sim = None
    if want_sim:
        try:
            sim = read_json(folder / "simulation.json")
        except (OSError, ValueError):
            return None
        if sim.get("run_id") != rec.get("run_id"):  # another run's simulation: simulate again
            return None
    return _row(rec, sim, skipped=True)


def _row(rec: dict, sim: dict | None, skipped: bool = False) -> dict:
    sim = sim or {}
    return {"seed": rec.get("seed"), "status": rec.get("status"), "rho": rec.get("rho"), "J": rec.get("J"),
            "J_sim": sim.get("J_sim"), "J_sim_ci95": sim.get("J_sim_ci95"),
            "fraction_diverged": sim.get("fraction_diverged"), "wall_time_s": rec.get("wall_time_s"),
            "skipped": skipped, "message": rec.get("message"), "history": rec.get("history", [])}


def run_seed(job: SweepJob) -> dict:
    """Run (or resume, or skip) one seed; returns its summary row."""
    global _running
    _running = True
    try:
        return _run_seed(job)
    finally:
        _running = False


def _interrupted_row(job: SweepJob) -> dict:
    return {"seed": job.seed, "status": RunStatus.INTERRUPTED, "rho": None, "J": None, "J_sim": None,
            "J_sim_ci95": None, "wall_time_s": None, "skipped": False, "history": []}


def _run_seed(job: SweepJob) -> dict:
    if _stopping or (_stop_event is not None and _stop_event.is_set()):  # asked to stop before this seed began
        return _interrupted_row(job)
    folder = Path(job.out)
    done = _done(folder, job.simulate)
    if done is not None:
        return done
    import torch

    # torch's own operations on one thread (PINN training does the same); the worker's share
    # of the cores goes to the fused kernel through the runtime.threads option
    torch.set_num_threads(1)
    problem, params = load_problem(job.spec, {k: str(v) for k, v in job.params.items()})
    threads = {} if "runtime.threads" in job.options else {"runtime.threads": job.threads}
    solver = solver_from_options(job.solver, job.options, where_known={"seed": job.seed, **threads})
    solver.check_applicable(problem)
    prepare_folder(folder, resume=resumable(solver, job.strategy))
    try:
        result = run(problem, solver, job.strategy, folder, resume=resumable(solver, job.strategy),
                     check=SelfCheck(**job.check), polish=Polish(**job.polish))
    except KeyboardInterrupt:
        return _interrupted_row(job)
    save_run(folder, result, problem, params, solver_options(solver), job.seed, job.spec, job.solver)
    rec = read_json(folder / "result.json")
    sim = None
    if job.simulate and result.status in FINISHED and result.solution is not None \
            and result.solution.value_function is not None:
        res = simulate(problem, result.rho, result.solution.value_function, J_predicted=result.fun,
                       samples=job.samples, seed=job.seed)
        sim = simulation_record(folder, res.to_dict())
        write_json_atomic(folder / "simulation.json", sim)
    return _row(rec, sim)


def sweep(spec: str, seeds, out, *, solver: str = "pinn", strategy: str = "simultaneous", options=None,
          params=None, workers: int = 2, executor: str = "process", scheduler: str | None = None,
          simulate: bool = True, samples: int = 2000, check: dict | None = None, polish: dict | None = None,
          log=print) -> list[dict]:
    """Run ``seeds`` in parallel, resumably; write the summary and the band figures into ``out``.

    ``options`` are the solver's typed settings (parsed once, by the caller), which travel
    to the workers as they are; ``check`` the self-check's (:class:`~codesign.selfcheck.SelfCheck`)
    and ``polish`` the polish's (:class:`~codesign.outer.polish.Polish`).
    """
    SelfCheck(**(check or {}))  # refuse bad settings before any worker starts
    Polish(**(polish or {}))
    out = Path(out)
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise UsageError("sweep: no seeds given (seeds=N runs seeds 0 … N−1)")
    if workers < 1:
        raise UsageError(f"sweep: workers must be ≥ 1, got {workers}")
    problem, params = load_problem(spec, {k: str(v) for k, v in (params or {}).items()})
    threads = max(1, usable_cpus() // workers)
    jobs = [SweepJob(spec, params, solver, strategy, dict(options or {}), s, str(out / f"seed-{s}"), threads,
                     simulate, samples, dict(check or {}), dict(polish or {})) for s in seeds]
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if executor == "process":
        rows, interrupted = _run_processes(jobs, workers, log)
    elif executor == "dask":
        rows, interrupted = _run_dask(jobs, workers, scheduler, log)
    else:
        raise UsageError(f"sweep: executor must be process or dask, got {executor!r}")
    rows.sort(key=lambda r: r["seed"])
    summarize(rows, out, problem, {"solver": solver, "strategy": strategy, "options": options or {},
                                   "params": params, "workers": workers, "executor": executor,
                                   "wall_time_s": time.perf_counter() - t0, "interrupted": interrupted})
    if interrupted:
        raise KeyboardInterrupt
    return rows


def _run_processes(jobs, workers, log):
    import concurrent.futures as cf
    import multiprocessing as mp

    rows, interrupted = [], False
    ctx = mp.get_context("spawn")  # a fresh interpreter per worker: no forked torch or CasADi state
    stop = ctx.Event()
    ex = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init, initargs=(stop,))
    with _children_ignore_signals():  # the workers are started here, in submit
        futures = {ex.submit(run_seed, j): j for j in jobs}
    try:
        stage(f"sweep: 0 of {len(jobs)} seeds finished, {workers} running")
        for fut in cf.as_completed(futures):
            rows.append(_collect(fut, futures[fut], log))
            stage(f"sweep: {len(rows)} of {len(jobs)} seeds finished")
    except KeyboardInterrupt:
        interrupted = True
        log("sweep: interrupted; asking the running seeds to checkpoint and stop", flush=True)
        stop.set()
        for f in futures:
            f.cancel()
        for p in list(getattr(ex, "_processes", {}).values()):
            try:
                os.kill(p.pid, signal.SIGTERM)
            except (ProcessLookupError, OSError):
                pass
        done, _ = cf.wait([f for f in futures if not f.cancelled()], timeout=600)
        seen = {r["seed"] for r in rows}
        for f in done:
            if futures[f].seed not in seen:
                rows.append(_collect(f, futures[f], log))
    finally:
        ex.shutdown(wait=True, cancel_futures=True)
    return rows, interrupted


def _run_dask(jobs, workers, scheduler, log):
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise UsageError("sweep: the dask executor needs Dask: pip install -e \".[dask]\"") from None
    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
    rows, interrupted = [], False
    try:
        futures = {client.submit(run_seed, j, pure=False): j for j in jobs}
        by_key = {f.key: j for f, j in futures.items()}
        try:
            for fut in as_completed(list(futures)):
                rows.append(_collect(fut, by_key[fut.key], log))
        except KeyboardInterrupt:
            interrupted = True
            client.cancel(list(futures))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return rows, interrupted


def _collect(fut, job, log) -> dict:
    try:
        row = fut.result()
    except Exception as e:  # a failed seed is reported, not fatal to the sweep
        row = {"seed": job.seed, "status": RunStatus.FAILED, "rho": None, "J": None, "J_sim": None, "J_sim_ci95": None,
               "wall_time_s": None, "skipped": False, "history": [], "error": f"{type(e).__name__}: {e}"}
    what = "skipped (finished earlier)" if row.get("skipped") else row["status"]
    line = f"seed {row['seed']}: {what}, ρ = {row['rho']}, J = {row['J']}, J_sim = {row['J_sim']}"
    if row["status"] not in FINISHED:  # why, in the user's words: the error or the run's own message
        reason = row.get("error") or row.get("message") or "no message"
        line += f"\n  why: {reason if len(reason) <= 400 else reason[:400] + ' …'}"
    log(line, flush=True)
    return row
