"""Starting LAMMPS: make the mpich wheel's libmpi visible before liblammps is loaded, and know this
process's MPI rank before LAMMPS starts.

The `lammps[mpi]` wheel links against libmpi.so.12, which the `mpich` wheel installs in
`<prefix>/lib`, a folder the dynamic loader does not search. Loading it once with RTLD_GLOBAL
lets `lammps.lammps()` resolve it, so users never need LD_LIBRARY_PATH.
"""
from __future__ import annotations

import ctypes
import os
import site
import sys
from contextlib import contextmanager
from pathlib import Path

_loaded = False


def candidate_dirs() -> list[Path]:
    dirs = [Path(sys.prefix) / "lib", Path(sys.base_prefix) / "lib"]
    try:
        dirs.append(Path(site.getuserbase()) / "lib")
    except Exception:  # pragma: no cover - exotic site configurations
        pass
    exe_prefix = Path(sys.executable).resolve().parent.parent
    dirs.append(exe_prefix / "lib")
    return dirs


def ensure_mpi_loaded() -> None:
    global _loaded
    if _loaded:
        return
    for d in candidate_dirs():
        lib = d / "libmpi.so.12"
        if lib.exists():
            ctypes.CDLL(str(lib), mode=ctypes.RTLD_GLOBAL)
            break
    _loaded = True  # if absent, let liblammps find a system MPI or fail with its own message


def new_lammps(extra_args: list[str] | None = None, log: str = "none"):
    """A LAMMPS instance that prints nothing to the screen."""
    ensure_mpi_loaded()
    import lammps  # deferred on purpose: liblammps needs libmpi loaded first

    args = ["-log", log, "-screen", "none", "-nocite"] + (extra_args or [])
    return lammps.lammps(cmdargs=args)


def preload() -> None:
    """Load libmpi and the `lammps` module now, in a process that will run cases later (a sweep's
    worker, while the sweep pours its bed)."""
    ensure_mpi_loaded()
    import lammps  # noqa: F401  (after libmpi, as in new_lammps)


def mpiexec_path() -> Path | None:
    for d in candidate_dirs():
        p = d.parent / "bin" / "mpiexec"
        if p.exists():
            return p
    return None


_MPICH_COMM_WORLD = 0x44000000  # MPI_COMM_WORLD in the MPICH ABI (the mpich wheel)
_MPICH_INT = 0x4C000405  # MPI_INT
_MPICH_MIN = 0x58000002  # MPI_MIN
_MPICH_SUM = 0x58000003  # MPI_SUM
_MPICH_DOUBLE = 0x4C00080B  # MPI_DOUBLE


def _launcher_int(names: tuple[str, ...], default: int) -> int:
    """An integer the MPI launcher (hydra, Open MPI, srun) put in the environment."""
    for var in names:
        try:
            return int(os.environ[var])
        except (KeyError, ValueError):
            continue
    return default


def world_size() -> int:
    """Processes of this MPI job, known before LAMMPS starts. SLURM_STEP_NUM_TASKS, not
    SLURM_NTASKS: a shell inside an allocation of N tasks is one process, not N."""
    return _launcher_int(("PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "SLURM_STEP_NUM_TASKS"), 1)


def mpi_rank() -> int:
    """This process's rank, known before LAMMPS starts (0 when not under MPI)."""
    return _launcher_int(("PMI_RANK", "OMPI_COMM_WORLD_RANK", "SLURM_PROCID", "PMIX_RANK"), 0)


_lib: ctypes.CDLL | None = None  # libmpi, once MPI is initialised: opened once, not at every collective


def _mpi() -> ctypes.CDLL:
    """libmpi with MPI initialised (LAMMPS then finds it initialised and uses it as it is). Kept:
    opening the library and looking up a function at each call took 30-45 us of a step's
    one-integer allreduce, which itself takes about 1 us on two ranks of this machine."""
    global _lib
    if _lib is not None:
        return _lib
    ensure_mpi_loaded()
    lib = ctypes.CDLL("libmpi.so.12", mode=ctypes.RTLD_GLOBAL)
    initialized = ctypes.c_int(0)
    lib.MPI_Initialized(ctypes.byref(initialized))
    if not initialized.value:
        lib.MPI_Init(None, None)
    lib.MPI_Allreduce.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_int]
    _lib = lib
    return lib


def all_agree(ok: bool) -> bool:
    """True on every rank when every rank says ok (MPI_Allreduce of MIN): a decision one rank
    takes before LAMMPS starts (e.g. refusing the output folder) must stop every rank, or the
    others wait for it for ever. On one process: `ok` itself."""
    return all_min(1 if ok else 0) == 1


def all_min(value: int) -> int:
    """The smallest of every rank's `value` (MPI_Allreduce of MIN; collective). On one process:
    `value` itself."""
    if world_size() <= 1:
        return value
    mine, everyone = ctypes.c_int(value), ctypes.c_int(0)
    _mpi().MPI_Allreduce(ctypes.byref(mine), ctypes.byref(everyone), 1, _MPICH_INT, _MPICH_MIN, _MPICH_COMM_WORLD)
    return int(everyone.value)


def all_sum(values: list[float]) -> list[float]:
    """The sums over every rank of each of `values` (MPI_Allreduce of SUM; collective: every rank
    passes as many values, in the same order). On one process: `values` themselves."""
    if world_size() <= 1 or not values:
        return list(values)
    n = len(values)
    mine, everyone = (ctypes.c_double * n)(*values), (ctypes.c_double * n)()
    _mpi().MPI_Allreduce(mine, everyone, n, _MPICH_DOUBLE, _MPICH_SUM, _MPICH_COMM_WORLD)
    return list(everyone)


def barrier() -> None:
    """MPI_Barrier on MPI_COMM_WORLD when running on several ranks: the other ranks must not exit
    (the launcher would then kill rank 0) while rank 0 still analyses and writes the case."""
    if world_size() <= 1:
        return
    ensure_mpi_loaded()
    lib = ctypes.CDLL("libmpi.so.12", mode=ctypes.RTLD_GLOBAL)
    initialized = ctypes.c_int(0)
    lib.MPI_Initialized(ctypes.byref(initialized))
    if initialized.value:
        lib.MPI_Barrier(ctypes.c_int(_MPICH_COMM_WORLD))


@contextmanager
def working_directory(path: Path):
    """LAMMPS writes its log and dumps in the current directory."""
    old = os.getcwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(old)
