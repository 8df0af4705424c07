"""C kernels of the designer, compiled on first use with the system's C compiler.

Why compiled lazily rather than at install: the project is installed editable and its C is
built with gcc elsewhere too (firmware, SIL); a shared object keyed by the hash of its source
in the user's cache needs no build step and survives ``git pull``.  Loaded through ctypes:
the kernels take raw pointers and allocate nothing.

When no compiler is found the callers use their numpy formulation, which computes the same
numbers more slowly; :func:`kron_library` returns None then, and the reason is kept in
:data:`UNAVAILABLE`.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from functools import cache
from pathlib import Path

__all__ = ["UNAVAILABLE", "ExoVar", "cache_dir", "kron_library"]

SOURCE = Path(__file__).with_name("kron_schur.c")
CFLAGS = ("-std=c99", "-O3", "-fPIC", "-shared", "-Wall", "-Wextra", "-Werror")
UNAVAILABLE: list[str] = []

_int_p = ctypes.POINTER(ctypes.c_int)
_dbl_p = ctypes.POINTER(ctypes.c_double)


class ExoVar(ctypes.Structure):
    """``exo_var`` of kron_schur.c: one variable's entries and their orientations."""

    _fields_ = [("count", ctypes.c_long), ("i1", _int_p), ("j1", _int_p), ("i2", _int_p),
                ("j2", _int_p), ("w2", _dbl_p)]


def cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "exomuscle"


def _compile(src: Path, out: Path) -> None:
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise OSError("no C compiler (cc or gcc) on PATH; scripts/setup.sh installs gcc")
    out.parent.mkdir(parents=True, exist_ok=True)
    # compile to a private name, then rename: parallel workers may build at the same time
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=out.parent)
    os.close(fd)
    try:
        subprocess.run([cc, *CFLAGS, "-o", tmp, str(src)], check=True, capture_output=True,
                       text=True)
        os.replace(tmp, out)
    except subprocess.CalledProcessError as exc:
        raise OSError(f"{cc} failed on {src.name}: {exc.stderr.strip()}") from exc
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


@cache
def kron_library() -> ctypes.CDLL | None:
    """The compiled Schur-block kernel, or None (reason in UNAVAILABLE) without a compiler."""
    digest = hashlib.sha256(SOURCE.read_bytes() + " ".join(CFLAGS).encode()).hexdigest()[:16]
    target = cache_dir() / f"kron_schur-{digest}.so"
    try:
        if not target.exists():
            _compile(SOURCE, target)
        lib = ctypes.CDLL(str(target))
    except OSError as exc:
        UNAVAILABLE.append(str(exc))
        return None
    fn = lib.exo_kron_pair
    fn.restype = None
    fn.argtypes = [ctypes.POINTER(ExoVar), ctypes.POINTER(ExoVar),
                   _dbl_p, ctypes.c_long, _dbl_p, ctypes.c_long,
                   _dbl_p, ctypes.c_long, _dbl_p, ctypes.c_long,
                   ctypes.c_int, _dbl_p, ctypes.c_long]
    return lib
