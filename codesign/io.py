"""Result files: JSON written atomically, so a file is never left half-written."""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["write_json_atomic", "read_json", "to_jsonable", "result_record"]


def to_jsonable(obj):
    """Convert numpy scalars and arrays (and NaN/Inf, to null) to plain JSON values."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    return obj


def write_json_atomic(path, data) -> Path:
    """Write JSON to ``path`` through a temporary file in the same folder and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(to_jsonable(data), fh, indent=2, allow_nan=False)
            fh.write("\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def read_json(path):
    with open(path) as fh:
        return json.load(fh)


def result_record(result, *, problem_name: str, params: dict, options: dict, seed) -> dict:
    """The ``result.json`` record of a :class:`~codesign.outer.result.CoDesignResult`."""
    sol = result.solution
    pb = sol.problem if sol is not None else None
    rec = {
        "problem": problem_name,
        "params": params,
        "solver": result.solver,
        "strategy": result.strategy,
        "options": options,
        "seed": seed,
        "rho": [float(v) for v in np.atleast_1d(result.rho)],
        "rho_names": list(pb.rho_names) if pb is not None else None,
        "J": result.fun,
        "integral_V": result.integral_V,
        "design_cost": result.design_cost,
        "grad_J": result.jac,
        "success": result.success,
        "status": result.status,
        "message": result.message,
        "nit": result.nit,
        "nfev": result.nfev,
        "wall_time_s": result.wall_time,
        "history": list(result.history),
    }
    if sol is not None:
        rec["inner"] = {
            "exact": sol.exact,
            "status": sol.status,
            "message": sol.message,
            "residual_rms": sol.residual,
            "info": sol.info,
        }
    rec.update(result.extra)
    return rec
