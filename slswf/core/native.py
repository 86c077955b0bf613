"""slswf's per-step kernels in C (`fixes/step_kernels.c`), built at first use with the machine's C
compiler and loaded with ctypes; None where they cannot be, and the callers then run the same
operations in numpy, with the same numbers (tests/test_native.py).

The library is built once per source and compiler into the cache (`$SLSWF_CACHE`, else
~/.cache/slswf, under `native/`), written to a private name and renamed into place, so that the
MPI ranks or Slurm tasks that build it at once do not read a half-written file; its digest lies
beside it (`.sha256`), and a build that failed leaves its reason (`.failed`) so that later
processes do not try again. A new library is first loaded in a trial process, which checks the
compiled arithmetic (no fused multiply-add, no reassociation, NaN, numbers below 2^-1022 kept:
loading a library built with fast math can set the whole process to flush them): one that fails
is not used, so a compiler that rounds otherwise cannot change this process's numbers.
`SLSWF_NATIVE=0` (or false, off, no) turns the kernels off (the numpy path); `CC` names the
compiler (else `cc`), split as a shell would."""
from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shlex
import shutil
import signal
import subprocess
import sys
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
    "slswf_arithmetic": (None, [ctypes.c_double, ctypes.c_double, ctypes.c_double, ctypes.c_double, ctypes.c_void_p]),
    "slswf_add_heat_at": (None, [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int64, ctypes.c_double]),
    "slswf_laser_runs_at": (ctypes.c_int64, [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int64,
                                             ctypes.c_int64, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_double, ctypes.c_void_p,
                                             ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]),
    "slswf_laser_runs": (None, [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int64, ctypes.c_int64,
                                 ctypes.c_void_p, ctypes.c_void_p, ctypes.c_double, ctypes.c_void_p, ctypes.c_int64, ctypes.c_void_p]),
}

COMPILE_TIMEOUT = 60  # s; gcc takes 0.1 s
IDENTITY_TIMEOUT = 10  # s, for `cc --version`
TIMED_OUT = 124
OFF = ("0", "false", "off", "no")  # values of SLSWF_NATIVE that turn the kernels off

_state: dict[str, object] = {}  # "lib": the loaded kernels or None, once tried in this process


def compiler() -> list[str]:
    """The C compiler's command: $CC split as a shell would (e.g. "ccache gcc"), else cc."""
    return shlex.split(os.environ.get("CC", "cc")) or ["cc"]


def cache_folder() -> Path:
    return Path(os.environ.get("SLSWF_CACHE", Path.home() / ".cache" / "slswf")) / "native"


def _cpu_flags() -> str:
    """The CPU's instruction-set flags (Linux): a compiler wrapper that builds for the CPU it runs on
    (-march) would put a library that kills other nodes (SIGILL) into a home folder they share."""
    try:
        with open("/proc/cpuinfo") as f:
            return next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith(("flags", "Features"))), "")
    except OSError:
        return ""


def compiler_identity(cc: list[str]) -> str | None:
    """What the compiler says it is and builds for (its version line and target), and the CPU's
    instruction sets, so that a home folder shared by cluster nodes with different compilers or
    CPUs keeps one library for each; None if the compiler does not answer."""
    out = [_cpu_flags()]
    for flag in ("--version", "-dumpmachine"):
        code, said = _run([*cc, flag], IDENTITY_TIMEOUT)
        if code == TIMED_OUT:
            return None
        out.append(said.splitlines()[0] if said else "")
    return "|".join(out)


def library_path(source: str, identity: str) -> Path:
    """Where the library built from `source` by the compiler `identity` is kept: one file per
    source text, compiler, flags and machine type."""
    key = hashlib.sha256("\0".join([source, identity, *FLAGS, platform.system(), platform.machine()]).encode()).hexdigest()[:16]
    return cache_folder() / f"step_kernels-{key}.so"


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def build(source: str, target: Path, cc: list[str]) -> str | None:
    """Compile `source` into `target` (with its digest beside it, `.sha256`); None on success, else
    why it failed and what to do."""
    if shutil.which(cc[0]) is None:
        return f"no C compiler {cc[0]!r} on PATH; install one (e.g. apt-get install gcc) or name it in CC"
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=target.parent) as work:
            src = Path(work) / SOURCE
            src.write_text(source)
            out = Path(work) / target.name
            code, said = _run([*cc, *FLAGS, "-o", str(out), str(src)], COMPILE_TIMEOUT)
            if code != 0 or not out.exists():
                return f"{' '.join(cc)} failed: {said or f'exit status {code}, no library written'}; check CC"
            why = _trial(out)
            if why is not None:
                return why
            digest = Path(work) / "digest"
            digest.write_text(_digest(out))
            for f in (out, digest):  # on disk before it is renamed into place: a node that crashes leaves no half file
                with open(f, "rb") as fh:
                    os.fsync(fh.fileno())
            os.replace(out, target)  # atomic: another process sees no file or the whole file
            os.replace(digest, target.with_suffix(".sha256"))
    except OSError as e:  # a cache folder that cannot be written (a read-only home)
        return f"cannot write {target.parent}: {e.strerror or e}; set SLSWF_CACHE to a writable folder"
    return None


def _run(command: list[str], timeout: float) -> tuple[int, str]:
    """(exit status, what it said) of a command, stopped with everything it started after `timeout`
    s (TIMED_OUT: a compiler wrapper waiting for a licence server or a stuck file system)."""
    try:
        proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    except OSError as e:
        return 127, str(e)
    try:
        said, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        return TIMED_OUT, f"no answer after {timeout:g} s"
    return proc.returncode, (said or "").strip()[-500:]


def _intact(path: Path) -> bool:
    """The file is the one that was built: loading a truncated library can kill the process (SIGBUS)."""
    try:
        return path.with_suffix(".sha256").read_text().strip() == _digest(path)
    except OSError:
        return False


def _load(path: Path) -> ctypes.CDLL:
    lib = ctypes.CDLL(str(path))
    for name, (res, args) in _SIGNATURES.items():
        fn = getattr(lib, name)  # AttributeError: a library of another source
        fn.restype, fn.argtypes = res, args
    return lib


_NAMES = ("a product rounded before the subtraction", "a sum in its written order", "NaN unequal to itself")

# run in a new process on a library just built, before it is put in place: loading a library built
# with fast math can set the processor to flush tiny numbers to zero for the whole process (GCC's
# crtfastmath), and one built for another CPU can kill it; only a library that passes is loaded here
_TRIAL = r"""
import ctypes, sys
lib = ctypes.CDLL(sys.argv[1])
f = lib.slswf_arithmetic
f.restype, f.argtypes = None, [ctypes.c_double] * 4 + [ctypes.c_void_p]
x = 1.0 + 2.0 ** -30
got = (ctypes.c_double * 3)()
f(x, 1.0 + 2.0 ** -29, 1e16, float("nan"), got)
want = (x * x - (1.0 + 2.0 ** -29), (1e16 + 1.0) + -1e16, 1.0)
bad = [n for n, g, w in zip(sys.argv[2].split("|"), got, want) if g != w]
if (2.0 ** -1000) * (2.0 ** -60) == 0.0:
    bad.append("numbers below 2^-1022 (loading it flushes them to zero in the whole process)")
print("; ".join(bad))
"""


def _arithmetic_is_numpys(lib: ctypes.CDLL) -> str | None:
    """None if the compiled code rounds as numpy does (no fused multiply-add, no reassociation, NaN
    unequal to itself, numbers below 2^-1022 kept), else what differs: a compiler that ignores
    -ffp-contract=off or does fast math by default (some do) would give other last bits."""
    x = 1.0 + 2.0 ** -30
    got = (ctypes.c_double * 3)()
    lib.slswf_arithmetic(x, 1.0 + 2.0 ** -29, 1e16, float("nan"), got)
    want = (x * x - (1.0 + 2.0 ** -29), (1e16 + 1.0) + -1e16, 1.0)
    bad = [name for name, g, w in zip(_NAMES, got, want) if g != w]
    if (2.0 ** -1000) * (2.0 ** -60) == 0.0:
        bad.append("numbers below 2^-1022")
    return None if not bad else "the compiled code does not keep " + ", ".join(bad) + "; use another CC"


def _trial(path: Path) -> str | None:
    """None if the library loads and computes as numpy does in a new process (_TRIAL), else why not."""
    code, said = _run([sys.executable, "-c", _TRIAL, str(path), "|".join(_NAMES)], COMPILE_TIMEOUT)
    if code != 0:
        return f"loading the library killed a trial process ({said[-200:] or f'exit status {code}'}); use another CC"
    return None if not said else f"the compiled code does not keep {said}; use another CC"


def kernels() -> ctypes.CDLL | None:
    """The loaded kernels, built first where needed; None with SLSWF_NATIVE=0 or where they cannot
    be built (one warning saying why: slswf runs on, in numpy)."""
    if "lib" in _state:
        return _state["lib"]  # type: ignore[return-value]
    lib = None
    if os.environ.get("SLSWF_NATIVE", "1").strip().lower() not in OFF:
        source = (folder("fixes") / SOURCE).read_text()
        cc = compiler()
        # a build that failed (a compiler that hangs or fails) is not tried again by every process
        failed = cache_folder() / f"step_kernels-{hashlib.sha256((source + shlex.join(cc)).encode()).hexdigest()[:16]}.failed"
        path = None
        if failed.exists():
            why = f"{failed.read_text().strip()} (an earlier try; delete {failed} to try again)"
        else:
            identity = compiler_identity(cc) if shutil.which(cc[0]) else ""
            if identity is None:
                why = f"{shlex.join(cc)} gave no answer after {IDENTITY_TIMEOUT:g} s; check CC"
            else:
                path = library_path(source, identity)
                why = None if path.exists() and _intact(path) else build(source, path, cc)
            if why is not None and shutil.which(cc[0]):  # (no compiler: found at once, and may be installed later)
                try:
                    failed.parent.mkdir(parents=True, exist_ok=True)
                    failed.write_text(why)
                except OSError:
                    pass
        if why is None and path is not None:
            try:
                lib = _load(path)
            except (OSError, AttributeError) as e:
                lib, why = None, (f"cannot load {path}: {e}; on a folder mounted noexec set SLSWF_CACHE to another, "
                                  f"else delete the file to build it again")
        if lib is not None:
            why = _arithmetic_is_numpys(lib)
            if why is not None:
                lib = None
        if why is not None:
            warnings.warn(f"slswf's native step kernels are not used ({why}): the per-step loops run in numpy, with the "
                          f"same results, slower at large beds", RuntimeWarning, stacklevel=2)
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
