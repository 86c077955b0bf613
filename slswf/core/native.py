"""slswf's kernels in C, built at first use with the machine's C compiler into one library and
loaded with ctypes: the per-step kernels (`fixes/step_kernels.c`) and the geometric deposition of
deposited beds (`fixes/deposition.c`). None where they cannot be built, and the callers then run
the same operations in numpy or Python, with the same numbers (tests/test_native.py).

The library is built once per source and compiler into the cache (`$SLSWF_CACHE`, else
~/.cache/slswf, under `native/`), written to a private name and renamed into place, so that the
MPI ranks or Slurm tasks that build it at once do not read a half-written file; its digest lies
beside it (`.sha256`). A build that fails for good (the compiler refuses the source, or its
code rounds otherwise) leaves its reason beside the library (`.failed`), and a compiler that hangs
is not asked again for an hour (`cc-*.hung`), so that later processes do not wait again. A new library is first loaded in a trial process, which checks the
compiled arithmetic (no fused multiply-add, no reassociation, NaN, numbers below 2^-1022 kept:
loading a library built with fast math can set the whole process to flush them): one that fails
is not used, so a compiler that rounds otherwise cannot change this process's numbers.
`SLSWF_NATIVE=0` (or false, off, no) turns the kernels off (the numpy path); `CC` names the
compiler (else `cc`), split as a shell would."""
from __future__ import annotations

import ctypes
import hashlib
import inspect
import os
import platform
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from .datafiles import folder

SOURCES = ("step_kernels.c", "deposition.c")  # in fixes/, compiled together
# no -ffast-math, no fused multiply-add: numpy's operations and roundings, to the bit; libm: the
# deposition's sin, cos, atan2 and acos are the C library's, as Python's math module's are
FLAGS = ("-O2", "-std=c99", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math", "-fno-builtin-sin",
         "-fno-builtin-cos")  # (else GCC may call sincos for a pair: the same bits on glibc, but not what is written)
LIBS = ("-lm",)

_SIGNATURES = {
    "slswf_observe": (None, [ctypes.c_void_p, ctypes.c_int64, ctypes.c_double, ctypes.c_double, ctypes.c_void_p,
                             ctypes.c_void_p, ctypes.c_void_p]),
    "slswf_arithmetic": (None, [ctypes.c_double, ctypes.c_double, ctypes.c_double, ctypes.c_double, ctypes.c_void_p]),
    "slswf_add_heat_at": (None, [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int64, ctypes.c_double]),
    "slswf_laser_runs_at": (ctypes.c_int64, [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int64,
                                             ctypes.c_int64, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_double, ctypes.c_void_p,
                                             ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]),
    "slswf_deposit_new": (ctypes.c_void_p, [ctypes.c_double, ctypes.c_double, ctypes.c_double, ctypes.c_int64, ctypes.c_int64,
                                            ctypes.c_int64]),
    "slswf_deposit_free": (None, [ctypes.c_void_p]),
    "slswf_deposit_base": (ctypes.c_int64, [ctypes.c_void_p, ctypes.c_int64, ctypes.c_void_p, ctypes.c_void_p]),
    "slswf_deposit_drop": (ctypes.c_int64, [ctypes.c_void_p, ctypes.c_int64, ctypes.c_int64, ctypes.c_void_p, ctypes.c_void_p,
                                            ctypes.c_void_p]),
    "slswf_deposit_remove": (None, [ctypes.c_void_p, ctypes.c_int64]),
    "slswf_deposit_centres": (None, [ctypes.c_void_p, ctypes.c_void_p]),
    "slswf_ray_cast": (None, [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int64, ctypes.c_double, ctypes.c_int64, ctypes.c_int64,
                               ctypes.c_void_p, ctypes.c_void_p]),
    "slswf_laser_runs": (None, [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int64, ctypes.c_int64,
                                 ctypes.c_void_p, ctypes.c_void_p, ctypes.c_double, ctypes.c_void_p, ctypes.c_int64, ctypes.c_void_p]),
}

COMPILE_TIMEOUT = 60  # s; gcc takes 0.1 s
IDENTITY_TIMEOUT = 10  # s, for `cc --version`
RETRY_AFTER = 3600  # s: a compiler that hung is tried again after this long
OFF = ("0", "false", "off", "no")  # values of SLSWF_NATIVE that turn the kernels off
TRIAL_MARK = "slswf-trial:"  # the trial process's one line of result

_state: dict[str, object] = {}  # "lib": the loaded kernels or None, once tried in this process


class Failure(Exception):
    """Why the kernels cannot be used. `lasting`: it will happen again with the same source,
    compiler and CPU (the compiler refused the source, or its code rounds otherwise), so it is
    remembered beside the library; a timeout or a file-system error is not."""

    def __init__(self, why: str, lasting: bool = False):
        super().__init__(why)
        self.lasting = lasting


def compiler() -> list[str]:
    """The C compiler's command: $CC split as a shell would (e.g. "ccache gcc"), else cc."""
    text = os.environ.get("CC", "cc")
    try:
        return shlex.split(text) or ["cc"]
    except ValueError as e:
        raise Failure(f"CC={text!r} cannot be split into words as a shell would ({e}); fix CC") from None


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


def _hung_marker(cc: list[str]) -> Path:
    return cache_folder() / f"cc-{hashlib.sha256(shlex.join(cc).encode()).hexdigest()[:16]}.hung"


def compiler_identity(cc: list[str]) -> str:
    """The compiler as a build depends on it: its command, the file it runs (path, size, time), what
    it says of its version and target (whole), and the CPU's instruction sets, so that a home
    folder shared by nodes with different compilers or CPUs keeps one library for each. A compiler
    that does not answer raises Failure (and is not asked again for RETRY_AFTER s)."""
    exe = shutil.which(cc[0])
    if exe is None:
        raise Failure(f"no C compiler {cc[0]!r} on PATH; install one (e.g. apt-get install gcc) or name it in CC")
    hung = _hung_marker(cc)
    try:
        if time.time() - hung.stat().st_mtime < RETRY_AFTER:
            raise Failure(f"{hung.read_text().strip()} (an earlier try; tried again {RETRY_AFTER // 60} minutes after it, "
                          f"or delete {hung})")
    except OSError:
        pass
    st = os.stat(exe)
    out = [shlex.join(cc), exe, str(st.st_size), str(st.st_mtime_ns), _cpu_flags()]
    for flag in ("--version", "-dumpmachine"):
        code, said, _ = _run([*cc, flag], IDENTITY_TIMEOUT)
        if code is None:
            why = f"{shlex.join(cc)} gave no answer to {flag} after {IDENTITY_TIMEOUT:g} s; check CC"
            _write_marker(hung, why)
            raise Failure(why)
        out.append(said)
    return "\0".join(out)


def sources() -> dict[str, str]:
    """The C sources by file name (SOURCES, read from fixes/)."""
    return {name: (folder("fixes") / name).read_text() for name in SOURCES}


def library_path(source: dict[str, str], identity: str) -> Path:
    """Where the library built from the sources `source` (by name) by the compiler `identity` is
    kept: one file per source text, compiler, flags and machine type."""
    texts = [part for name, text in source.items() for part in (name, text)]
    key = hashlib.sha256("\0".join([*texts, identity, *FLAGS, *LIBS, platform.system(), platform.machine()]).encode()).hexdigest()[:16]
    return cache_folder() / f"step_kernels-{key}.so"


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _write_marker(path: Path, why: str) -> None:
    """Write a failure's reason beside the libraries, whole or not at all (best effort)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}")
        tmp.write_text(why)
        os.replace(tmp, path)
    except OSError:
        pass


def build(source: dict[str, str], target: Path, cc: list[str]) -> None:
    """Compile the sources `source` (by name) into `target`, try it in a new process, and put it in
    place with its digest beside it (`.sha256`); raises Failure."""
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=target.parent) as work:
            files = []
            for name, text in source.items():
                files.append(str(Path(work) / name))
                Path(files[-1]).write_text(text)
            out = Path(work) / target.name
            code, said, err = _run([*cc, *FLAGS, "-o", str(out), *files, *LIBS], COMPILE_TIMEOUT)
            if code is None:
                _write_marker(_hung_marker(cc), f"{shlex.join(cc)} did not finish a build in {COMPILE_TIMEOUT:g} s")
                raise Failure(f"{shlex.join(cc)} did not finish a build in {COMPILE_TIMEOUT:g} s; check CC")
            if code != 0 or not out.exists():
                told = (err or said)[-500:] or f"exit status {code}, no library written"
                raise Failure(f"{shlex.join(cc)} failed: {told}; check CC", lasting=code != 0)
            _trial(out)
            digest = Path(work) / "digest"
            digest.write_text(_digest(out))
            for f in (out, digest):  # on disk before it is renamed into place: a node that crashes leaves no half file
                with open(f, "rb") as fh:
                    os.fsync(fh.fileno())
            os.replace(out, target)  # atomic: another process sees no file or the whole file
            os.replace(digest, target.with_suffix(".sha256"))
    except OSError as e:  # a cache folder that cannot be written (a read-only home)
        raise Failure(f"cannot write {target.parent}: {e.strerror or e}; set SLSWF_CACHE to a writable folder") from None


def _run(command: list[str], timeout: float, env: dict | None = None) -> tuple[int | None, str, str]:
    """(exit status, stdout, stderr) of a command; status None if it did not finish within `timeout`
    s (a compiler wrapper waiting for a licence server or a stuck file system): it is stopped with
    everything it started."""
    try:
        proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                                env=env)
    except OSError as e:
        return 127, "", str(e)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        try:
            proc.communicate(timeout=5)
        except subprocess.TimeoutExpired:  # a grandchild of its own session holds the pipes
            proc.kill()
        return None, "", ""
    return proc.returncode, (out or "").strip(), (err or "").strip()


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


def _arithmetic_faults(lib) -> list:
    """What the compiled code does not keep of numpy's arithmetic: a product rounded before a
    subtraction (no fused multiply-add), a sum in its written order (no reassociation), NaN unequal
    to itself, numbers below 2^-1022 (loading a library built with fast math can make the whole
    process flush them to zero); empty if all. It uses ctypes only: the trial process runs this
    function's own source (_TRIAL)."""
    x = 1.0 + 2.0 ** -30
    got = (ctypes.c_double * 3)()
    lib.slswf_arithmetic(x, 1.0 + 2.0 ** -29, 1e16, float("nan"), got)
    want = (x * x - (1.0 + 2.0 ** -29), (1e16 + 1.0) + -1e16, 1.0)
    names = ("a product rounded before the subtraction", "a sum in its written order", "NaN unequal to itself")
    bad = [n for n, g, w in zip(names, got, want) if g != w]
    if (2.0 ** -1000) * (2.0 ** -60) == 0.0:
        bad.append("numbers below 2^-1022 (loading it flushes them to zero in the whole process)")
    return bad


# run in a new process on a library just built, before it is put in place: loading a library built
# with fast math can set the processor to flush tiny numbers to zero for the whole process (GCC's
# crtfastmath), and one built for another CPU can kill it; only a library that passes is loaded here
_TRIAL = "import ctypes, sys\n" + inspect.getsource(_arithmetic_faults) + f"""
try:
    lib = ctypes.CDLL(sys.argv[1])
except OSError as e:
    print("{TRIAL_MARK}load:" + str(e))
    sys.exit(0)
lib.slswf_arithmetic.restype, lib.slswf_arithmetic.argtypes = None, [ctypes.c_double] * 4 + [ctypes.c_void_p]
print("{TRIAL_MARK}bad:" + "; ".join(_arithmetic_faults(lib)))
"""


def _trial(path: Path) -> None:
    """Load the library in a new, isolated Python (no site, no user environment, no MPI launcher's
    variables) and check its arithmetic there (_TRIAL); raises Failure."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PMI", "PMIX", "OMPI_", "MPI", "HYDRA", "SLURM"))}
    code, out, err = _run([sys.executable, "-I", "-S", "-c", _TRIAL, str(path)], COMPILE_TIMEOUT, env)
    line = next((ln for ln in reversed(out.splitlines()) if ln.startswith(TRIAL_MARK)), None)
    if code is None:
        raise Failure(f"a trial load of the library gave no answer in {COMPILE_TIMEOUT:g} s")
    if code < 0:
        raise Failure(f"loading the library killed a trial process (signal {-code}): it does not run on this CPU; "
                      f"use another CC", lasting=True)
    if line is None or code != 0:
        raise Failure(f"a trial load of the library failed ({(err or out)[-300:] or f'exit status {code}'})")
    kind, _, said = line[len(TRIAL_MARK):].partition(":")
    if kind == "load":
        raise Failure(f"cannot load a library from {path.parent.parent} ({said}); on a folder mounted noexec set "
                      f"SLSWF_CACHE to another")
    if said:
        raise Failure(f"the compiled code does not keep {said}; use another CC", lasting=True)


def _find_or_build() -> ctypes.CDLL:
    """The kernels of this source, compiler and CPU: loaded from the cache where an intact library
    is, else built (unless that build failed before, lastingly); raises Failure."""
    source = sources()
    cc = compiler()
    path = library_path(source, compiler_identity(cc))
    failed = path.with_suffix(".failed")
    if not (path.exists() and _intact(path)):
        if failed.exists():
            raise Failure(f"{failed.read_text().strip()} (an earlier build; delete {failed} to try again)")
        try:
            build(source, path, cc)
        except Failure as e:
            if e.lasting:
                _write_marker(failed, str(e))
            raise
    try:
        lib = _load(path)
    except (OSError, AttributeError) as e:
        raise Failure(f"cannot load {path}: {e}; on a folder mounted noexec set SLSWF_CACHE to another, else delete "
                      f"the file to build it again") from None
    bad = _arithmetic_faults(lib)
    if bad:  # a library the trial did not see (put there by hand): this process may compute otherwise now
        raise Failure(f"{path} does not keep {'; '.join(bad)}, and loading it may have changed this process's arithmetic: "
                      f"delete it and start again")
    return lib


def kernels() -> ctypes.CDLL | None:
    """The loaded kernels, built first where needed; None with SLSWF_NATIVE=0 or where they cannot
    be built (one warning saying why: slswf runs on, in numpy)."""
    if "lib" in _state:
        return _state["lib"]  # type: ignore[return-value]
    lib = None
    if os.environ.get("SLSWF_NATIVE", "1").strip().lower() not in OFF:
        try:
            lib = _find_or_build()
        except Failure as e:
            warnings.warn(f"slswf's native step kernels are not used ({e}): the per-step loops run in numpy and the "
                          f"deposition in Python, with the same results, slower at large beds", RuntimeWarning, stacklevel=2)
    _state["lib"] = lib
    return lib


def reset() -> None:
    """Forget the kernels loaded in this process (tests switch them on and off)."""
    _state.clear()


def fits(a: np.ndarray, dtype: type = np.float64) -> bool:
    """A kernel can take `a`: contiguous, of `dtype`."""
    return a.dtype == dtype and a.flags.c_contiguous


def address(a: np.ndarray, dtype: type = np.float64) -> int:
    """The data address of a contiguous array of `dtype` that a kernel may read and write."""
    if not fits(a, dtype):
        raise ValueError(f"the native kernels need contiguous {np.dtype(dtype).name} arrays, not {a.dtype.name} "
                         f"{'contiguous' if a.flags.c_contiguous else 'strided'}")
    return a.ctypes.data
