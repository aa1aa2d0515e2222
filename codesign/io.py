"""Result files: JSON written atomically, so a file is never left half-written."""

from __future__ import annotations

import enum
import json
import math
import os
import tempfile
from collections.abc import Mapping
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from . import signals

__all__ = ["atomic_file", "write_json_atomic", "write_text_atomic", "read_json", "to_jsonable", "cache_dir"]


def to_jsonable(obj):
    """Convert numpy scalars and arrays (and NaN/Inf, to null) to plain JSON values."""
    if isinstance(obj, enum.Enum):
        return to_jsonable(obj.value)
    if isinstance(obj, Mapping):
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


def cache_dir() -> Path:
    """Where compiled code is cached: ``$CODESIGN_CACHE``, else ``$XDG_CACHE_HOME/codesign``
    (default ``~/.cache/codesign``)."""
    root = os.environ.get("CODESIGN_CACHE")
    if root:
        return Path(root)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "codesign"


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextmanager
def atomic_file(path):
    """Yield a temporary path beside ``path``; when the block ends without an error the file
    written there is flushed to disk and renamed onto ``path`` (``os.replace``), so ``path``
    is never seen half-written. On an error the temporary file is removed.

    The temporary name keeps ``path``'s suffix, so writers that choose a format by it
    (matplotlib) still do. The one atomic-write helper: JSON, text, figures, checkpoints.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(fd)
    signals.temporary_files.add(tmp)  # an interrupt that ends the process at once removes it
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp's 0600 would make result files private, unlike the rest
    try:
        yield Path(tmp)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    finally:
        signals.temporary_files.discard(tmp)


def write_text_atomic(path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (:func:`atomic_file`)."""
    with atomic_file(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def write_json_atomic(path, data) -> Path:
    """Write JSON to ``path`` atomically (:func:`atomic_file`); NaN and inf become null."""
    text = json.dumps(to_jsonable(data), indent=2, allow_nan=False) + "\n"
    return write_text_atomic(path, text)


def read_json(path):
    with open(path) as fh:
        return json.load(fh)
