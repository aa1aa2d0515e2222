"""The exact forward-Laplacian pass of the value network as one fused CPU kernel.

:meth:`ValueNetwork.derivatives <codesign.hjb.network.ValueNetwork.derivatives>` with
shared directions (the coordinate axes, or the columns of a constant σ) runs, on the CPU,
through ``forward_laplacian.cpp``: the batch is cut into blocks whose (block, k, H)
derivative tensors stay in one core's cache, the threads of ``block_pool.h`` take the
blocks one at a time (single-threaded GEMMs, one set of gradient accumulators per block,
summed in block order), and the backward in θ is written out by hand (the recursion and
its adjoint are in the C++ file's comments). It returns the same numbers as the tensor
implementation to rounding, and the same numbers with any thread count
(``tests/test_fused.py``). The pool's caller never waits for a thread that has not started
a block, so a run whose cores are shared with other processes slows in proportion to its
share, not by the factor of 9 that an OpenMP barrier cost (``benchmarks/under_load.py``).

The file is compiled on first use with the system's C++ compiler (``$CXX`` or ``g++``,
``-O3 -march=native -fopenmp-simd -pthread``, about two seconds), linked against the MKL inside
``libtorch_cpu`` for BLAS and tanh, and cached in ``$CODESIGN_CACHE`` (default
``~/.cache/codesign``) under a name that hashes the source, the torch version, the
compiler command and the CPU's feature flags. Where that fails (no compiler, a torch
without MKL), :func:`library` returns None with the reason in :data:`build_error` and
the caller uses the tensor implementation.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import threading
from pathlib import Path
from typing import Optional

import torch

from ...cpus import usable_cpus
from ...io import atomic_file, cache_dir

__all__ = ["library", "build_error", "applies", "trunk", "threads", "set_threads"]

_SOURCE = Path(__file__).with_name("forward_laplacian.cpp")
_HEADERS = [Path(__file__).with_name("block_pool.h")]
_lock = threading.Lock()
_lib: Optional[ctypes.CDLL] = None
_tried = False
#: why the kernel could not be built or loaded (None if it was, or was not tried yet)
build_error: Optional[str] = None
#: points per block; 0 lets the kernel choose (about 256 KiB per (block, k, H) array)
BLOCK = 0
_threads = 0  # the pool's size for the next calls; 0: the CPUs this process may use


def threads() -> int:
    """Threads the kernel's calls run on: :func:`set_threads`'s count, else the usable CPUs."""
    return _threads or usable_cpus()


def set_threads(count: int) -> int:
    """Run the kernel's calls on ``count`` threads (0: the usable CPUs); returns the previous setting."""
    global _threads
    before, _threads = _threads, max(0, int(count))
    return before


def _cpu_flags() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return line
    except OSError:
        pass
    return platform.processor()


def _command(cxx: str, src: Path, out: Path) -> list[str]:
    lib = Path(torch.__file__).resolve().parent / "lib"
    return [cxx, "-O3", "-march=native", "-fopenmp-simd", "-pthread", "-std=c++17", "-shared", "-fPIC",
            f"-I{_SOURCE.parent}", str(src), "-o", str(out),
            f"-L{lib}", "-ltorch_cpu", "-lc10", f"-Wl,-rpath,{lib}", f"-Wl,-rpath-link,{lib}"]


def library() -> Optional[ctypes.CDLL]:
    """The compiled kernel (built and cached on first call), or None if it cannot be built."""
    global _lib, _tried, build_error
    with _lock:
        if _tried:
            return _lib
        _tried = True
        try:
            _lib = _load()
        except Exception as e:  # no compiler, a failed link, an unloadable library
            build_error = f"{type(e).__name__}: {str(e).strip()[-400:]}"
            _lib = None
        return _lib


def _load() -> ctypes.CDLL:
    if platform.system() != "Linux":
        raise RuntimeError(f"the fused kernel is built on Linux only (this is {platform.system()})")
    cxx = os.environ.get("CXX", "g++")
    if shutil.which(cxx) is None:
        raise RuntimeError(f"no C++ compiler {cxx!r} on PATH (set CXX)")
    source = "\0".join(p.read_text() for p in [_SOURCE, *_HEADERS])
    key = hashlib.sha256("\0".join([source, torch.__version__, " ".join(_command(cxx, Path("s"), Path("o"))),
                                    _cpu_flags()]).encode()).hexdigest()[:20]
    cache = cache_dir()
    path = cache / f"forward_laplacian-{key}.so"
    if not path.exists():
        with atomic_file(path) as tmp:  # a concurrent build writes its own temporary file
            proc = subprocess.run(_command(cxx, _SOURCE, tmp), capture_output=True, text=True, timeout=300)
            if proc.returncode != 0:
                raise RuntimeError(f"{cxx} failed: {proc.stderr.strip()[-400:]}")
        _prune(cache, keep=4)
    lib = ctypes.CDLL(str(path))
    i, p = ctypes.c_int, ctypes.c_void_p
    head = [i, i, i, i, i, i] + [p] * 13  # sizes (N, D0, l, k, m, nout); H, z0, dx, w, W, b, Hs, LA, DA, QS, A, M, q
    for sfx in ("f32", "f64"):
        fwd, bwd = getattr(lib, f"codesign_fl_forward_{sfx}"), getattr(lib, f"codesign_fl_backward_{sfx}")
        fwd.restype = bwd.restype = ctypes.c_int
        fwd.argtypes = head + [p, p, p, i, i]  # o, Do, Lo, threads, block
        bwd.argtypes = head + [p, p, p, p, p, i, i]  # go, gDo, gLo, gW, gb, threads, block
    return lib


def _prune(cache: Path, keep: int) -> None:
    """Remove all but the ``keep`` newest builds (older sources or torch versions)."""
    try:
        builds = sorted(cache.glob("forward_laplacian-*.so"), key=lambda p: p.stat().st_mtime, reverse=True)
        for old in builds[keep:]:
            old.unlink()  # a process that has it loaded keeps its mapping
    except OSError:
        pass


def applies(net, z0, dx, weights) -> bool:
    """Whether the fused pass can stand in for the tensor one on these inputs."""
    return (z0.device.type == "cpu" and z0.dtype in (torch.float32, torch.float64) and dx.ndim == 2
            and len(net.layers) >= 3
            and not (z0.requires_grad or dx.requires_grad or (torch.is_tensor(weights) and weights.requires_grad))
            and (weights is None or not torch.is_tensor(weights) or weights.ndim == 1)
            and all(p.device.type == "cpu" and p.dtype == z0.dtype for p in net.parameters())
            and library() is not None)


def _ptrs(ts) -> ctypes.Array:
    return (ctypes.c_void_p * len(ts))(*[t.data_ptr() for t in ts])


class _Buffers:
    """One set of saved activations, with the pointer arrays the kernel takes."""

    def __init__(self, z0, N, k, widths):
        new = (lambda *shape: z0.new_empty(shape))
        self.Hs = [new(N, h) for h in widths]
        self.LA = [new(1)] + [new(N, h) for h in widths[1:]]
        self.DA = [new(1)] + [new(N, k, h) for h in widths[1:]]
        self.QS = [new(1)] + [new(N, h) for h in widths[1:]]
        self.A, self.M, self.q = new(k, widths[0]), new(widths[0], k, widths[1]), new(widths[0])
        self.H = (ctypes.c_int * len(widths))(*widths)
        self.ptrs = (self.H, _ptrs(self.Hs), _ptrs(self.LA), _ptrs(self.DA), _ptrs(self.QS),
                     self.A.data_ptr(), self.M.data_ptr(), self.q.data_ptr())


# Saved-activation buffers, reused once a backward has read them: a fresh set per step
# would be fresh pages from the OS every time (several MB, a page fault per 4 KiB).
_pool: dict = {}


_pool_lock = threading.Lock()  # calls from several Python threads run at once (ctypes drops the GIL)


def _buffers(key, z0, N, k, widths):
    with _pool_lock:
        free = _pool.get(key)
        if free:
            return free.pop()
    return _Buffers(z0, N, k, widths)


def _release(key, bufs):
    with _pool_lock:
        free = _pool.pop(key, [])
        if len(free) < 2:
            free.append(bufs)
        _pool[key] = free  # the most recently used shape last
        while len(_pool) > 4:  # batch shapes come and go (evaluation): keep the recent ones only
            del _pool[next(iter(_pool))]


def _call(lib, which, sfx, *args):
    """The kernel's forward or backward entry, with the thread count and block size appended."""
    rc = getattr(lib, f"codesign_fl_{which}_{sfx}")(*args, threads(), BLOCK)
    if rc != 0:
        raise RuntimeError(f"fused forward-Laplacian kernel refused its inputs (code {rc})")


class _Pass(torch.autograd.Function):
    @staticmethod
    def forward(ctx, keep, z0, dx, w, *params):
        lib = library()
        N, D0 = z0.shape
        k = dx.shape[0]
        Ws, bs = params[0::2], params[1::2]
        widths = tuple(W.shape[0] for W in Ws[:-1])
        Q = Ws[-1].shape[0]
        key = (N, D0, k, widths, z0.dtype)
        bufs = _buffers(key, z0, N, k, widths)
        o, Do, Lo = z0.new_empty(N, Q), z0.new_empty(N, k, Q), z0.new_empty(N, Q)
        sfx = "f32" if z0.dtype == torch.float32 else "f64"
        wp, bp = _ptrs(Ws), _ptrs(bs)
        _call(lib, "forward", sfx, N, D0, D0 - dx.shape[1], k, len(widths), Q, bufs.ptrs[0], z0.data_ptr(),
              dx.data_ptr(), w.data_ptr(), wp, bp, *bufs.ptrs[1:], o.data_ptr(), Do.data_ptr(), Lo.data_ptr())
        if keep:  # a backward will follow
            ctx.save_for_backward(z0, dx, w, *Ws, *bs)
            ctx.buffers = (key, bufs, wp, bp, sfx)
        else:
            _release(key, bufs)
            ctx.buffers = None
        return o, Do, Lo

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, go, gDo, gLo):
        if ctx.buffers is None:
            raise RuntimeError("the fused forward-Laplacian pass supports one backward per forward "
                               "(no retain_graph=True); set the network's fused = False for more")
        lib = library()
        z0, dx, w, *rest = ctx.saved_tensors
        n_layers = len(rest) // 2
        key, bufs, wp, bp, sfx = ctx.buffers
        ctx.buffers = None
        N, D0 = z0.shape
        k = dx.shape[0]
        Q = rest[n_layers - 1].shape[0]
        go = z0.new_zeros(N, Q) if go is None else go.contiguous()
        gDo = z0.new_zeros(N, k, Q) if gDo is None else gDo.contiguous()
        gLo = z0.new_zeros(N, Q) if gLo is None else gLo.contiguous()
        grads = [torch.empty_like(t) for t in rest]
        gW, gb = grads[:n_layers], grads[n_layers:]
        _call(lib, "backward", sfx, N, D0, D0 - dx.shape[1], k, n_layers - 1, Q, bufs.ptrs[0], z0.data_ptr(),
              dx.data_ptr(), w.data_ptr(), wp, bp, *bufs.ptrs[1:], go.data_ptr(), gDo.data_ptr(), gLo.data_ptr(),
              _ptrs(gW), _ptrs(gb))
        _release(key, bufs)
        out = [None] * (2 * n_layers)
        out[0::2], out[1::2] = gW, gb
        return (None, None, None, None, *out)


def trunk(net, z0, dx, weights):
    """(o, D, Lap) of the network's last layer at z0 along the shared directions dx (k, n_in)
    in normalised coordinates, with Σ_j w_j second derivatives (weights None, a float or (k,)):
    (N,), (N, k), (N,) for one output, (N, Q), (N, k, Q), (N, Q) for Q (the quadratic heads)."""
    k = dx.shape[0]
    if weights is None:
        w = z0.new_zeros(k)
    elif torch.is_tensor(weights):
        w = weights.to(z0).expand(k).contiguous()
    else:
        w = z0.new_full((k,), float(weights))
    params = [t for layer in net.layers for t in (layer.weight, layer.bias)]
    if not all(p.is_contiguous() for p in params):
        raise ValueError("fused: the network's parameters must be contiguous")
    keep = torch.is_grad_enabled() and any(p.requires_grad for p in params)
    o, Do, Lo = _Pass.apply(keep, z0.detach().contiguous(), dx.detach().contiguous(), w, *params)
    if net.layers[-1].out_features == 1:  # one output: (N,), (N, k), (N,)
        return o.squeeze(1), Do.squeeze(2), Lo.squeeze(1)
    return o, Do, Lo
