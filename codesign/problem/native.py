"""Native code for a problem's large CasADi functions.

CasADi runs an ``SX`` function in its virtual machine at a few nanoseconds an instruction. A
problem written per point in many states builds large ones: at d = 50, mixed_quartic's drift,
state cost and ∂_ρH have some 10 000 instructions each, and the closed-loop simulations of the
polish spent two thirds of their time in them. A function of at least :data:`COMPILE_FROM`
instructions (at most :data:`COMPILE_UP_TO`), with dense outputs, is written out as C by
CasADi's code generator, compiled once with the system's C compiler (``$CC``, else ``gcc``;
:func:`_command`) and cached in :func:`codesign.io.cache_dir` under a name that hashes the
source, the command and CasADi's version; the shared library is loaded as a CasADi
``external``, which takes and returns the same arguments and evaluates the same operations in
the same order. Where that fails (no compiler, a failed
build), the function is evaluated as before and :data:`build_errors` says why.
``CODESIGN_NATIVE=0`` turns the compilation off.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import tempfile
import threading
from pathlib import Path

import casadi as ca

from ..io import atomic_file, cache_dir

__all__ = ["native", "COMPILE_FROM", "COMPILE_UP_TO", "build_errors"]

#: Functions with at least this many instructions are compiled (below, CasADi's virtual
#: machine costs microseconds a point, and a compile a second or more).
COMPILE_FROM = 1000
#: ... and at most this many: the compile grows faster than the code (-O1: 4 s for 30 000
#: instructions of a dense cubic, 30 s for 120 000, 2026-12-24), and beyond it a run's first
#: minute could go to the compiler; such a function stays in CasADi's virtual machine.
COMPILE_UP_TO = 50_000
#: Seconds a compile may take before the interpreted function is kept (the compiler's whole
#: process group is ended then).
COMPILE_TIMEOUT = 60
#: function name → why it could not be compiled
build_errors: dict[str, str] = {}

_lock = threading.Lock()
_done: dict[int, tuple[ca.Function, ca.Function]] = {}  # id(F) → (F, its native form or F)


def native(F: ca.Function) -> ca.Function:
    """F compiled to native code where it is large and a C compiler is at hand, else F itself."""
    with _lock:
        hit = _done.get(id(F))
        if hit is not None and hit[0] is F:
            return hit[1]
        out = F
        if _wanted(F):
            try:
                out = _compiled(F)
            except Exception as e:  # no compiler, a failed build, an unloadable library
                build_errors[F.name()] = f"{type(e).__name__}: {str(e).strip()[-400:]}"
        _done[id(F)] = (F, out)
        return out


def _wanted(F: ca.Function) -> bool:
    """Large, and with dense outputs: a structurally sparse output (the stochastic LQR's g and
    σ at d = 300, 300 nonzeros of 90 000) densified is mostly stores of zeros, which make the
    source large and the compile slow (minutes) for no gain."""
    if os.environ.get("CODESIGN_NATIVE", "1").strip().lower() in ("0", "false", "no", "off"):
        return False
    dense = all(F.nnz_out(j) == F.numel_out(j) for j in range(F.n_out()))
    return F.is_a("SXFunction") and dense and COMPILE_FROM <= F.n_instructions() <= COMPILE_UP_TO


def _command(cc: str, src: Path, out: Path) -> list[str]:
    # -O1: most of -O2's speed on straight-line code, in a fraction of its compile time; no
    # -march or -ffast-math, so that the operations and their rounding stay CasADi's
    return [cc, "-O1", "-shared", "-fPIC", str(src), "-o", str(out), "-lm"]


def _compiled(F: ca.Function) -> ca.Function:
    cc = os.environ.get("CC", "gcc")
    if shutil.which(cc) is None:
        raise RuntimeError(f"no C compiler {cc!r} on PATH (set CC)")
    name = F.name()
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": False, "casadi_real": "double", "casadi_int": "long long int"})
    gen.add(F)
    source = gen.dump()
    command = " ".join(_command(cc, Path("s"), Path("o")))
    key = hashlib.sha256("\0".join([source, command, ca.__version__]).encode()).hexdigest()[:20]
    folder = cache_dir() / "casadi"
    path = folder / f"{name}-{key}.so"
    if not path.exists():
        folder.mkdir(parents=True, exist_ok=True)
        # the source in a folder of this build's own: concurrent builds (a sweep's workers) never
        # share or remove each other's files, and the library appears whole (atomic_file)
        with tempfile.TemporaryDirectory(dir=folder) as work, atomic_file(path) as tmp:
            src = Path(work) / f"{name}.c"
            src.write_text(source)
            _run(_command(cc, src, Path(tmp)))
    return ca.external(name, str(path))


def _run(command: list[str]) -> None:
    """The compiler, in its own process group, all of which is ended if it runs past
    :data:`COMPILE_TIMEOUT` (ending the driver alone leaves its ``cc1`` running)."""
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        _, err = proc.communicate(timeout=COMPILE_TIMEOUT)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        raise RuntimeError(f"{command[0]} ran past {COMPILE_TIMEOUT} s") from None
    if proc.returncode != 0:
        raise RuntimeError(f"{command[0]} failed: {err.strip()[-400:]}")
