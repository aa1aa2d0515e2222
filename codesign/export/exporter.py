"""``codesign export``: write a result's controller in one format, check it, record the check.

The formats are a CasADi function (``Function.save``), C code from CasADi's generator, and,
for a network, an ONNX graph (:mod:`.onnx_graph`, the optional extra ``[onnx]``).

The folder written holds the artefact, ``export.json`` (the format, the design, the state
order, and the check: u and V against the library's at 1000 states of ω, and the realised
cost of the exported feedback in the library's closed loop against the in-library feedback's)
and, for C, a README with the signature.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import UsageError
from ..heartbeat import stage
from ..io import write_json_atomic, write_text_atomic
from ..runs import load_run
from .check import CHECK_RTOL, CLOSED_LOOP_STATES, ExportedController, agreement, closed_loop_agreement
from .controller import CONTROLLER_NAME, controller_function
from .formats import compile_c, load_c, load_c_batched, load_casadi, write_c, write_casadi

__all__ = ["export_run", "export_controller", "FORMATS"]

FORMATS = ("casadi", "c", "onnx")


def export_run(result_dir, fmt: str, out=None, closed_loop_samples: int = 128) -> dict:
    """Export the controller of the ``codesign solve`` folder ``result_dir`` in ``fmt`` into
    ``out`` (default ``result_dir/export-FMT``); returns the record written to export.json.
    Raises UsageError for an unknown format or a result without a feedback law."""
    _check_format(fmt)
    problem, record, vf = load_run(result_dir)
    folder = Path(out) if out is not None else Path(result_dir) / f"export-{fmt}"
    source = {"problem": record["problem"], "params": record.get("params"), "solver": record.get("solver"),
              "run_id": record.get("run_id")}
    return export_controller(problem, record["rho"], vf, fmt, folder, source=source,
                             closed_loop_samples=closed_loop_samples)


def export_controller(problem, rho, value_function, fmt: str, out, *, source: dict | None = None,
                      closed_loop_samples: int = 128) -> dict:
    """Write the feedback x ↦ (u, V) of ``value_function`` at the design ``rho`` in ``fmt``
    (one of :data:`FORMATS`) into the folder ``out``, load the artefact back, check it against
    the library (u and V at 1000 states of ω; the realised cost in closed loop) and write
    ``export.json``. Returns that record; its ``check`` holds the differences.

    ``source`` (problem name, params, solver, run id) is recorded as given. Raises UsageError
    for an unknown format or a value function without a symbolic form (the open-loop baseline).

    Examples
    --------
    >>> sol = GalerkinSolver(degree=6).solve(problem, rho)            # doctest: +SKIP
    >>> rec = export_controller(problem, rho, sol.value_function, "casadi", "ctrl")  # doctest: +SKIP
    >>> rec["check"]["agreement"]["u_max_relative"] < 1e-12         # doctest: +SKIP
    True
    """
    _check_format(fmt)
    rho, source = np.asarray(rho, float).reshape(-1), dict(source or {})
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    stage(f"export: writing the {fmt} controller")
    files, evaluate, loop, note = _write_and_load(problem, rho, value_function, fmt, folder, source)
    check = {"loaded_by": note}
    if evaluate is not None:
        stage(f"export: checking the {fmt} controller against the library's")
        check["agreement"] = agreement(problem, rho, value_function, ExportedController(evaluate, problem.n_aug))
        stage(f"export: the {fmt} controller in closed loop")
        few = 4 if fmt == "onnx" else 1  # ONNX answers one state per call: fewer paths and states
        rtol = CHECK_RTOL["float32" if fmt == "onnx" else "float64"]
        check["closed_loop"] = closed_loop_agreement(problem, rho, value_function,
                                                     ExportedController(loop, problem.n_aug),
                                                     closed_loop_samples // few, states=CLOSED_LOOP_STATES // few,
                                                     rtol=rtol)
    result = {"format": fmt, "files": [p.name for p in files], "problem": source.get("problem", problem.name),
              "params": source.get("params"), "solver": source.get("solver"), "run_id": source.get("run_id"),
              "rho": rho.tolist(), "rho_names": list(problem.rho_names), "input": _state_order(problem),
              "outputs": {"u": problem.m, "V": 1}, "bounded": bool(problem.is_bounded), "check": check}
    write_json_atomic(folder / "export.json", result)
    return result


def _check_format(fmt):
    if fmt not in FORMATS:
        raise UsageError(f"unknown export format {fmt!r}: choose one of {', '.join(FORMATS)}")


def _write_and_load(problem, rho, vf, fmt, folder, source):
    """The artefact's files, and two loaders of it: one for the agreement (for C, ctypes one
    state at a time, as a C caller would) and one for the closed loop (batched); None where
    it could not be loaded (no C compiler), with the reason in the note."""
    if fmt == "onnx":
        from .onnx_graph import load_onnx, write_onnx

        files = [write_onnx(problem, vf, rho, folder, CONTROLLER_NAME)]
        evaluate = load_onnx(files[0])
        return files, evaluate, evaluate, "onnxruntime (float32)"
    f = controller_function(problem, rho, vf)
    if fmt == "casadi":
        files = [write_casadi(f, folder)]
        evaluate = load_casadi(files[0])
        return files, evaluate, evaluate, "casadi.Function.load"
    files = write_c(f, folder)
    files.append(_c_readme(problem, rho, source, folder))
    lib, note = compile_c(files[0], folder / f"lib{CONTROLLER_NAME}.so")
    if lib is None:
        return files, None, None, note
    note += "; called through ctypes (agreement) and casadi.external (closed loop)"
    return files, load_c(lib, CONTROLLER_NAME, problem.n_aug, problem.m), load_c_batched(lib, CONTROLLER_NAME), note


def _state_order(problem) -> list[str]:
    return [f"x[{i}]" for i in range(problem.n)] + [f"phi[{i}]" for i in range(problem.p)]


def _c_readme(problem, rho, source: dict, folder: Path) -> Path:
    names = ", ".join(f"{k} = {v:.10g}" for k, v in zip(problem.rho_names, rho))
    n, m = problem.n_aug, problem.m
    bound = (f" The input is bounded ({problem.saturation} saturation) as the problem states; u never "
             "leaves its bounds." if problem.is_bounded else "")
    title = f"{source.get('problem') or problem.name} ({source.get('solver') or 'solver not recorded'})"
    text = f"""# {CONTROLLER_NAME}: the co-designed feedback of {title}

Generated by codesign's export from run {source.get('run_id') or '(not recorded)'}, at the design {names}.

    int {CONTROLLER_NAME}(const double** arg, double** res, long long* iw, double* w, int mem);
    int {CONTROLLER_NAME}_work(long long* sz_arg, long long* sz_res, long long* sz_iw, long long* sz_w);

arg[0] points to the state x ({n} doubles: {', '.join(_state_order(problem))}, in the units and order
of the problem's own definition); res[0] receives u ({m} doubles), res[1] the value V(x) (1 double).
Size iw and w by {CONTROLLER_NAME}_work; the call returns 0 on success. The code is plain C99 with
no dependency but libm: `cc -O2 -c {CONTROLLER_NAME}.c`.{bound}

`export.json` beside this file records the check: u and V against the library's at 1000 states
of the problem's ω, and the cost this feedback realises in the library's closed loop.
"""
    return write_text_atomic(folder / "README.md", text)
