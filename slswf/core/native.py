"""slswf's per-step kernels in C (`fixes/step_kernels.c`), built at first use with the machine's C
compiler and loaded with ctypes; None where they cannot be, and the callers then run the same
operations in numpy, with the same numbers (tests/test_native.py).

The library is built once per source and compiler into the cache (`$SLSWF_CACHE`, else
~/.cache/slswf, under `native/`), written to a private name and renamed into place, so that the
MPI ranks or Slurm tasks that build it at once do not read a half-written file. `SLSWF_NATIVE=0`
turns the kernels off (the numpy path); `CC` names the compiler (else `cc`)."""
from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import numpy as np

from .datafiles import folder

SOURCE = "step_kernels.c"
# no -ffast-math, no fused multiply-add: numpy's operations and roundings, to the bit
FLAGS = ("-O2", "-std=c99", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math")

_SIGNATURES = {
    "slswf_observe": (None, [ctypes.c_void_p, ctypes.c_int64, ctypes.c_double, ctypes.c_double, ctypes.c_void_p,
                             ctypes.c_void_p, ctypes.c_void_p]),
    "slswf_add_heat_at": (None, [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int64, ctypes.c_double]),
    "slswf_laser_runs_at": (ctypes.c_int64, [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int64,
                                             ctypes.c_int64, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_double, ctypes.c_void_p,
                                             ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]),
    "slswf_laser_runs": (None, [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int64, ctypes.c_int64,
                                 ctypes.c_void_p, ctypes.c_void_p, ctypes.c_double, ctypes.c_void_p, ctypes.c_int64, ctypes.c_void_p]),
}

_state: dict[str, object] = {}  # "lib": the loaded kernels or None, once tried in this process


def compiler() -> str:
    return os.environ.get("CC", "cc")


def cache_folder() -> Path:
    return Path(os.environ.get("SLSWF_CACHE", Path.home() / ".cache" / "slswf")) / "native"


def library_path(source: str, cc: str) -> Path:
    """Where the library built from `source` by `cc` is kept: one file per source text, compiler and
    machine type (a home folder shared by the nodes of a cluster may hold several)."""
    key = hashlib.sha256("\0".join([source, cc, *FLAGS, platform.system(), platform.machine()]).encode()).hexdigest()[:16]
    return cache_folder() / f"step_kernels-{key}.so"


def build(source: str, target: Path, cc: str) -> str | None:
    """Compile `source` into `target`; None on success, else why it failed."""
    if shutil.which(cc) is None:
        return f"no C compiler {cc!r} on PATH"
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=target.parent) as work:
            src = Path(work) / SOURCE
            src.write_text(source)
            out = Path(work) / target.name
            try:
                res = subprocess.run([cc, *FLAGS, "-o", str(out), str(src)], capture_output=True, text=True, timeout=120)
            except (OSError, subprocess.TimeoutExpired) as e:
                return f"{cc} failed: {e}"
            if res.returncode != 0:
                return f"{cc} failed: {(res.stderr or res.stdout).strip()[-500:]}"
            os.replace(out, target)  # atomic: another process sees no file or the whole file
    except OSError as e:  # a cache folder that cannot be written (a read-only home)
        return f"cannot write {target.parent}: {e.strerror or e}; set SLSWF_CACHE to a writable folder"
    return None


def _load(path: Path) -> ctypes.CDLL:
    lib = ctypes.CDLL(str(path))
    for name, (res, args) in _SIGNATURES.items():
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args
    return lib


def kernels() -> ctypes.CDLL | None:
    """The loaded kernels, built first where needed; None with SLSWF_NATIVE=0 or where they cannot
    be built (one warning saying why: slswf runs on, in numpy)."""
    if "lib" in _state:
        return _state["lib"]  # type: ignore[return-value]
    lib = None
    if os.environ.get("SLSWF_NATIVE", "1") != "0":
        source = (folder("fixes") / SOURCE).read_text()
        cc = compiler()
        path = library_path(source, cc)
        why = None if path.exists() else build(source, path, cc)
        if why is None:
            try:
                lib = _load(path)
            except OSError:  # a damaged file (a disk that filled up): built again, once
                why = build(source, path, cc)
                try:
                    lib = _load(path) if why is None else None
                except OSError as e:
                    why = f"cannot load {path}: {e}"
        if why is not None:
            warnings.warn(f"slswf's native step kernels are not available ({why}): the per-step loops run in numpy, "
                          f"with the same results, slower at large beds; install a C compiler (e.g. apt-get install gcc) "
                          f"to build them", RuntimeWarning, stacklevel=2)
    _state["lib"] = lib
    return lib


def reset() -> None:
    """Forget the kernels loaded in this process (tests switch them on and off)."""
    _state.clear()


def address(a: np.ndarray, dtype: type = np.float64) -> int:
    """The data address of a contiguous array of `dtype` that a kernel may read and write."""
    if a.dtype != dtype or not a.flags.c_contiguous:
        raise ValueError(f"the native kernels need contiguous {np.dtype(dtype).name} arrays, not {a.dtype.name} "
                         f"{'contiguous' if a.flags.c_contiguous else 'strided'}")
    return a.ctypes.data
