"""The exported artefacts and their loaders: a ``.casadi`` file (``Function.save``) and C code
from CasADi's code generator (compiled here, where a C compiler is found, and called through
ctypes).

Each loader returns ``evaluate(X) -> (U (N, m), V (N,))`` for :class:`~.check.ExportedController`.
"""

from __future__ import annotations

import ctypes
import shutil
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np

__all__ = ["write_casadi", "load_casadi", "write_c", "compile_c", "load_c", "load_c_batched", "C_COMPILERS"]

#: C compilers tried, in order, to build the shared library of the generated code.
C_COMPILERS = ("cc", "gcc", "clang")


def write_casadi(f: ca.Function, folder: Path) -> Path:
    path = folder / f"{f.name()}.casadi"
    f.save(str(path))
    return path


def load_casadi(path: Path):
    f = ca.Function.load(str(path))
    return _batched(f)


def _batched(f: ca.Function):
    maps = {}  # f.map(N) by N: building one costs more than many calls

    def evaluate(X):
        fm = maps.get(len(X)) or maps.setdefault(len(X), f.map(len(X)))
        U, V = fm(np.asarray(X, float).T)
        return np.asarray(U).T.reshape(len(X), -1), np.asarray(V).reshape(len(X))
    return evaluate


def write_c(f: ca.Function, folder: Path) -> list[Path]:
    """``NAME.c`` and ``NAME.h`` (self-contained: CasADi's runtime is written into them)."""
    gen = ca.CodeGenerator(f"{f.name()}.c", {"with_header": True, "casadi_real": "double", "casadi_int": "long long"})
    gen.add(f)
    gen.generate(str(folder) + "/")
    return [folder / f"{f.name()}.c", folder / f"{f.name()}.h"]


def compile_c(source: Path, out: Path):
    """Compile ``source`` into the shared library ``out`` with the first C compiler found; None
    (and the reason) where there is none or it fails."""
    cc = next((shutil.which(c) for c in C_COMPILERS if shutil.which(c)), None)
    if cc is None:
        return None, f"no C compiler found ({', '.join(C_COMPILERS)})"
    run = subprocess.run([cc, "-O2", "-shared", "-fPIC", "-o", str(out), str(source), "-lm"],
                         capture_output=True, text=True)
    if run.returncode != 0:
        return None, f"{cc} failed: {run.stderr.strip()[-400:]}"
    return out, f"compiled with {cc}"


def load_c_batched(library: Path, name: str):
    """``evaluate`` through the same compiled library, loaded by CasADi (``casadi.external``)
    and mapped over a batch: the closed loop's many calls, where one ctypes call per state
    would cost more than the simulation."""
    return _batched(ca.external(name, str(library)))


def load_c(library: Path, name: str, n: int, m: int):
    """``evaluate`` through the generated entry point ``name(arg, res, iw, w, mem)`` of a
    compiled library, one state at a time, as a C caller would."""
    lib = ctypes.CDLL(str(library))
    fn = getattr(lib, name)
    work = getattr(lib, f"{name}_work")
    sizes = [ctypes.c_longlong() for _ in range(4)]
    work(*(ctypes.byref(s) for s in sizes))
    n_iw, n_w = max(sizes[2].value, 1), max(sizes[3].value, 1)
    iw, w = (ctypes.c_longlong * n_iw)(), (ctypes.c_double * n_w)()
    x, u, v = (ctypes.c_double * n)(), (ctypes.c_double * m)(), (ctypes.c_double * 1)()
    arg = (ctypes.POINTER(ctypes.c_double) * max(sizes[0].value, 1))(ctypes.cast(x, ctypes.POINTER(ctypes.c_double)))
    res = (ctypes.POINTER(ctypes.c_double) * max(sizes[1].value, 2))(
        ctypes.cast(u, ctypes.POINTER(ctypes.c_double)), ctypes.cast(v, ctypes.POINTER(ctypes.c_double)))

    def evaluate(X):
        X = np.asarray(X, float)
        U, V = np.empty((len(X), m)), np.empty(len(X))
        for i, row in enumerate(X):
            x[:] = row.tolist()
            if fn(arg, res, iw, w, 0) != 0:
                raise RuntimeError(f"{name} returned an error at x = {row.tolist()}")
            U[i], V[i] = u[:], v[0]
        return U, V
    evaluate.library = lib  # keeps the library loaded while the function lives
    return evaluate
