"""Engine `lammps`: runs a case in-process through the `lammps` Python module, on one MPI rank or
on several (launched with mpiexec/srun; every rank runs this same code).

The deck is run in segments of the output interval. One `fix external` callback per step (fix
slswf, defined after every fix that adds heat) extracts the state once and runs the enabled
effects' laws on this rank's atoms: the heat LAMMPS cannot express per particle (laser exposure,
convection and radiation over each particle's visible area; on a frozen bed also the conduction
over the bed's fixed contacts, read from this rank's atoms and its ghost copies of its neighbours,
and to the plate, so that LAMMPS computes no contact forces) enters LAMMPS' heat-flow array before
`fix heat/flow` integrates it; an effect's storage model (melting) may then rewrite it; the
tracker records peaks and fused times, the guard flags impossible temperatures, and each ledger
term accumulates. Bookkeeping lives in per-atom properties, so LAMMPS reduces it over ranks and
carries it with atoms that move."""
from __future__ import annotations

import ctypes
import signal
import sys
import threading
import traceback
from contextlib import ExitStack, contextmanager
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Iterator

import numpy as np

from ... import __version__
from ...bed import data_box, write_data
from ...casefolder import atomic_write
from ...core.errors import RunError
from ...core.native import fits, kernels
from ...deck import DATA_FILES, FULL_DUMP, FULL_DUMP_MODIFY, MELT_RECORD, effect_properties, ledger_terms, melt_record_modify, resume_deck, run_deck
from ...effects import REGISTRY, OnRank, Sparse, StepState
from ...model import Model
from ...stability import Timestep
from ..base import Final, Segment
from ..records import Guard, Tracker, fused_times, initial_segment
from .mpi import all_agree, all_min, all_sum, barrier, mpi_rank, new_lammps, working_directory, world_size

_ADDRESS_OF = ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.c_void_p, ctypes.c_char_p)
TRACKED = ("tpeak", "tpeak_time", "tfused", "bad", "stored")  # slswf's own per-atom properties (run.lmp)
# a step's outcome on a rank; the ranks take the smallest (a Ctrl-C on any rank stops all as one)
STOP_INTERRUPTED, STOP_ERROR, STOP_FLAGGED, GO = 0, 1, 2, 3


class LammpsEngine:
    name = "lammps"
    supports = frozenset(REGISTRY)  # every effect is defined by its LAMMPS fragment
    balance_tolerance = 1e-6  # its ledger sums the laws it applies: it closes to round-off
    checkpoints = True  # write_restart between segments (slswf/engines/checkpoint.py)

    def __init__(self, model: Model, ts: Timestep):
        self.model, self.ts = model, ts
        self.rank = mpi_rank()
        self.ranks = world_size()  # the launcher's; checked against LAMMPS' own at start
        self.tracker = Tracker(model)
        self.guard = Guard(model, ts.dt)
        self.terms = ledger_terms(model)
        self.props = list(TRACKED) + self.terms + effect_properties(model)
        laws = [(e, e.law(model)) for e in model.effects]
        self.laws = [(law, e.ledger_term, e.native(model)) for e, law in laws if law is not None]
        self.reach = model.contacts_in_callback  # the conduction law reads the ghost copies' temperatures
        self._lib = kernels()  # C loops (slswf/core/native.py), or None: numpy
        storages = [s for s in (e.storage(model) for e in model.effects) if s is not None]
        if len(storages) > 1:
            raise ValueError("more than one enabled effect defines how heat is stored")
        self.storage = storages[0] if storages else None
        self.moving = not model.frozen
        # side records (J), this rank's shares: the laws report each rank's part, summed over the
        # ranks once per segment (a rank that holds none of a record's particles adds 0)
        self.side: dict[str, float] = {t: 0.0 for e in model.effects for t in e.side_terms}
        self.step = 0
        self._runs = 0  # runs of this instance: the first does a full setup
        self.lmp = None
        self._stack = ExitStack()
        self._last_step = 0
        self._views: tuple | None = None
        self._rows_kept: dict[str, np.ndarray] = {}  # the rows last handed to the laws (see _kept)
        self._set_up_again = False  # a command between segments: the next run does LAMMPS' setup
        self._ids = self._ids_seen = np.zeros(0, dtype=np.int32)  # this rank's atom ids: a view, and as the views were taken
        # this rank's C_i and T0_i for the stored heat, taken again only for a new rows array
        self._capacity, self._t_initial = OnRank(model.capacity), OnRank(model.t_initial)
        self._flagged = False  # the guard flagged a particle (on some rank: its codes are in d_bad)
        self._error: BaseException | None = None  # the first exception raised in this rank's callback
        self._agreed = 0  # the last step whose outcome this rank has agreed with the others
        self._cfunc = None  # the ctypes function LAMMPS calls every step
        self._lammps_version: str | None = None
        self._address_of = None  # set by _open

    @classmethod
    def refuse_scene(cls, scene) -> None:
        pass

    @classmethod
    def refuse(cls, model: Model) -> None:
        pass

    def version(self) -> str:
        """LAMMPS' own version once it has started (e.g. 20250722), else the package's."""
        if self._lammps_version is not None:
            return self._lammps_version
        try:
            return f"lammps {version('lammps')}"
        except PackageNotFoundError:
            return "lammps"

    # -- EngineAccess: what work between segments may use ------------------------------------------

    def gather(self, name: str, width: int = 1) -> np.ndarray:
        """A per-atom quantity over all ranks, ordered by atom id (collective)."""
        if name.startswith("d_"):
            return np.ctypeslib.as_array(self.lmp.gather(name, 1, width)).copy()
        data = np.ctypeslib.as_array(self.lmp.gather_atoms(name, 1, width)).copy()
        return data.reshape(-1, width) if width > 1 else data

    def command(self, text: str) -> None:
        self.lmp.command(text)
        # e.g. sintering's create_bonds, which rebuilds the special lists and with them drops every
        # ghost atom (LAMMPS' Special): the next run sets up again, which makes them anew
        self._set_up_again = True

    def barrier(self) -> None:
        barrier()

    def agree(self, ok: bool) -> bool:
        return all_agree(ok)

    # -- the per-step callback ---------------------------------------------------------------------

    def _state(self, nlocal: int) -> StepState:
        """This rank's state: views into LAMMPS' per-atom arrays, kept while they are valid. Within
        a run LAMMPS reallocates the per-atom arrays only when it grows their capacity (nmax; a
        setup, e.g. read_data's, may reallocate at the same capacity: a run with setup takes the
        views anew, see advance), and moves atoms between ranks and reorders them only when it
        builds its neighbour lists again, which a frozen bed does at a setup only. So the views are
        checked every step against the atom, ghost and capacity counts and the heat flow's
        address, and on a moving bed against the atoms' ids as well (taken anew when LAMMPS has
        moved or reordered them)."""
        # the check through the library's own calls (about 1 us each), not the module's numpy
        # wrappers (about 8 us each, every step)
        handle, lib = self.lmp.lmp, self.lmp.lib
        nall = nlocal + (lib.lammps_extract_setting(handle, b"nghost") if self.reach else 0)
        key = (nlocal, nall, lib.lammps_extract_setting(handle, b"nmax"), self._address_of(handle, b"heatflow"))
        if self._views is None or self._views[0] != key or (self.moving and not np.array_equal(self._ids, self._ids_seen)):
            ex = self.lmp.numpy.extract_atom
            hf = ex("heatflow")
            tag = ex("id")
            self._ids = tag[:nlocal]  # a view: valid while the capacity is the same
            self._ids_seen = self._ids.copy()
            rows = self._kept("rows", np.asarray(tag[:nlocal], dtype=np.int64) - 1)
            props = {p: ex(f"d_{p}")[:nlocal] for p in self.props}
            xyz = ex("x")[:nlocal] if self.moving else None
            temp_all = ex("temperature", nelem=nall)
            reach = (self._kept("reach", np.asarray(ex("id", nelem=nall), dtype=np.int64) - 1), temp_all) if self.reach else (None, None)
            self._views = (key, rows, temp_all[:nlocal], hf[:nlocal], ex("rmass")[:nlocal], xyz, props, reach)
        _, rows, temp, hf_local, mass, xyz, props, (reach_rows, reach_temp) = self._views
        return StepState(rows=rows, temperature=temp, heatflow=hf_local, t=0.0, t_mid=0.0, dt=self.ts.dt, mass=mass, xyz=xyz,
                         props=props, reach_rows=reach_rows, reach_temperature=reach_temp)

    def _kept(self, name: str, rows: np.ndarray) -> np.ndarray:
        """`rows` as the array handed out before when it holds the same particles in the same order
        (on a frozen bed: every segment's views after the first): the laws' caches of a rank's
        particles are kept by that array's identity (the beam's runs of this rank and the surface
        laws' values, built again, and the contact operator, compared again, when a new array with
        the same contents came: once per output on every rank, a few ms at 1e5 particles)."""
        old = self._rows_kept.get(name)
        if old is not None and np.array_equal(old, rows):
            return old
        self._rows_kept[name] = rows
        return rows

    def _register_callback(self) -> None:
        """fix slswf's per-step call, registered with LAMMPS' library directly: the lammps module's
        own wrapper makes numpy arrays of the ids, positions and forces every step (which the
        callback does not use) before any code of ours could catch an exception raised there."""
        self._cfunc = self.lmp.FIX_EXTERNAL_CALLBACK_FUNC(self._callback)  # kept: LAMMPS holds only its pointer
        self.lmp.lib.lammps_set_fix_external_callback(self.lmp.lmp, b"slswf", self._cfunc, None)

    def _callback(self, caller, step, nlocal, tag_ptr, x_ptr, f_ptr):
        """fix external's call, every step. ctypes prints an exception raised in a callback and lets
        LAMMPS go on, so a law's error would be skipped at every step and the run marked ok, and a
        Ctrl-C lost: the first one is kept, the run stopped, and `advance` raises it."""
        try:
            if step == 0 and nlocal and f_ptr:  # the force array LAMMPS adds at step 0 (napply): never set, so zero it
                np.ctypeslib.as_array(f_ptr[0], shape=(nlocal * 3,))[:] = 0.0
            self._step(step, nlocal)
        except BaseException as e:
            if self._error is None:
                self._error = e
            if self.ranks > 1:  # every rank must stop at the same step, or one waits for the others for ever
                if step <= self._agreed:
                    return  # this step's outcome is agreed: the next step's agreement stops every rank
                self._agreed = step  # a real step whose agreement is still to come: take part, and stop
                all_min(self._stop_code())
            self.lmp.force_timeout()

    def _step(self, step: int, nlocal: int) -> None:
        # the callback also fires during a run's setup (the first segment's; on a moving bed every
        # segment's, each a full setup), at a step already integrated, where no integration follows
        # and fix heat/flow zeroes the heat flow again before the next step: nothing to do there
        # (the laws were computed anyway, a step's work thrown away: 60 of 2640 calls with mechanics)
        if step <= self._last_step:
            return
        self._last_step = step
        s = self._state(nlocal)
        s.t = (step - 1) * self.ts.dt  # T now: the start of the step being integrated
        s.t_mid = (step - 0.5) * self.ts.dt
        p = s.props
        mine = self._stop_code() if self._error is not None else STOP_FLAGGED if self.guard.flag(s.temperature, p["bad"]) else GO
        if self.ranks > 1:  # every rank stops at the same step, or the others wait for it
            self._agreed = step
            mine = all_min(mine)
        if mine != GO:
            self._flagged |= mine == STOP_FLAGGED
            self.lmp.force_timeout()  # the run loop stops after this step (a soft stop)
            if mine <= STOP_ERROR:
                return
        self.tracker.observe(s.temperature, s.t, p["tpeak"], p["tpeak_time"], p["tfused"])
        for law, term, native in self.laws:
            q = law(s)
            if isinstance(q, Sparse):  # a surface law: its heat added where it is not zero only
                self._add_at(s.heatflow if not native else None, s.props[term] if term is not None else None, q)
                continue
            if not native:
                s.heatflow += q
            if term is not None:
                s.props[term][:] += q * self.ts.dt
        for k, w in s.extra.items():
            self.side[k] = self.side.get(k, 0.0) + w * self.ts.dt
        if self.storage is not None:
            self.storage.step(s)

    def _add_at(self, heatflow: np.ndarray | None, ledger: np.ndarray | None, q: Sparse) -> None:
        """heatflow[q.at] += q.values; ledger[q.at] += q.values dt (either may be None): in C where
        built, a third of numpy's fancy indexing and a tenth of adding a whole array of zeros."""
        at, v = q.at, q.values
        if self._lib is not None and fits(at, np.int64) and fits(v) and len(at) == len(v):
            self._lib.slswf_add_heat_at(None if heatflow is None else heatflow.ctypes.data,
                                        None if ledger is None else ledger.ctypes.data, at.ctypes.data, v.ctypes.data,
                                        len(at), self.ts.dt)
            return
        if heatflow is not None:
            heatflow[at] += v
        if ledger is not None:
            ledger[at] += v * self.ts.dt

    # -- the run -----------------------------------------------------------------------------------

    def start(self, folder: Path) -> Segment:
        model = self.model
        folder = Path(folder).resolve()
        deck = run_deck(model, self.ts, __version__)
        self._open(folder, log="log.lammps")
        if self.rank == 0:
            atomic_write(folder / "in.lammps", deck)
            if model.atom_style != "sphere":
                b = model.bed
                write_data(folder / DATA_FILES[model.atom_style], b.xyz, b.radius, b.density,
                           data_box(model.scene.bed.length, model.scene.bed.width, b.xyz, b.radius), style=model.atom_style)
        self.lmp.commands_string(deck)
        self._initialise()
        self._register_callback()
        self.n_total = self.lmp.get_natoms()
        return initial_segment(model)

    def resume(self, folder: Path, name: str, state: dict) -> None:
        """Continue from the checkpoint in `folder/name` (its restart file and `state`, which
        `checkpoint` returned): the per-atom state comes from the restart, the deck defines the
        rest again; the dump keeps its frames before the checkpoint and appends."""
        self.step = self._last_step = self._agreed = int(state["step"])
        # the checkpoint holds the totals: rank 0 carries them on, the other ranks' shares start at 0
        self.side = {k: float(v) if self.rank == 0 else 0.0 for k, v in state["side"].items()}
        self._open(folder, log="none")
        if self.rank == 0:
            truncate_dump(Path(folder) / "melt.lammpstrj", self.step)
            if self.model.scene.output.dumps:
                truncate_dump(Path(folder) / "dump.lammpstrj", self.step)
        self.lmp.command("log log.lammps append")
        self.lmp.commands_string(resume_deck(run_deck(self.model, self.ts, __version__), f"{name}/restart.lammps"))
        if int(self.lmp.extract_global("ntimestep")) != self.step:
            raise RunError(f"the checkpoint's restart file is at step {self.lmp.extract_global('ntimestep')}, its state at "
                           f"step {self.step}: remove {name}/ and run the case again")
        self._register_callback()
        self.n_total = self.lmp.get_natoms()
        if self.n_total != state["atoms"]:
            raise RunError(f"the checkpoint's restart file holds {self.n_total} atoms, its state {state['atoms']}")

    def checkpoint(self, into: Path) -> dict:
        """Write the LAMMPS restart into `into` (collective); the engine's part of state.json."""
        self.lmp.command(f"write_restart {Path(into).name}/restart.lammps")
        # write_restart exchanges atoms and makes the ghosts again: on a bed that has not moved in
        # the same order, but the views (the ghosts' ids among them) are taken anew rather than
        # trusted to that (the rows keep their identity if they are the same, see _kept)
        self._views = None
        return {"step": self.step, "side": self._side_totals(), "atoms": self.n_total}

    def _side_totals(self) -> dict[str, float]:
        """The side records summed over the ranks (collective)."""
        names = sorted(self.side)  # the same names in the same order on every rank
        totals = all_sum([self.side[k] for k in names])
        if self.ranks > 1:  # energy that went somewhere: shares that cancel may round below 0
            totals = [max(v, 0.0) for v in totals]
        return dict(zip(names, totals))

    def _open(self, folder: Path, log: str) -> None:
        """Enter the case folder and start LAMMPS there (every rank)."""
        self._stack.enter_context(working_directory(Path(folder).resolve()))
        self.lmp = new_lammps(log=log)
        self._views, self._rows_kept = None, {}  # of no earlier instance
        self.ranks = self.lmp.extract_setting("world_size")
        rank = self.lmp.extract_setting("world_rank")
        if (rank, self.ranks) != (self.rank, world_size()):
            raise RunError(f"the launcher says this is MPI rank {self.rank} of {world_size()}, LAMMPS runs as rank {rank} of "
                           f"{self.ranks}: the launcher's MPI is not the one LAMMPS was built with (the mpich wheel's); "
                           f"launch with its mpiexec, or srun --mpi=pmi2")
        self._lammps_version = str(self.lmp.version())
        # lammps_extract_atom as an address: a prototype of our own, since the module sets that
        # function's result type anew at each of its calls
        self._address_of = _ADDRESS_OF(("lammps_extract_atom", self.lmp.lib))

    def _initialise(self) -> None:
        """Per-particle start values on this rank's atoms (the deck set the uniform preheat)."""
        lmp, model = self.lmp, self.model
        nlocal = lmp.extract_setting("nlocal")
        rows = np.asarray(lmp.numpy.extract_atom("id")[:nlocal]) - 1
        if model.initial_velocity is not None:
            lmp.numpy.extract_atom("v")[:nlocal] = np.asarray(model.initial_velocity, float)[rows]
        t0 = model.t_initial[rows]
        lmp.numpy.extract_atom("temperature")[:nlocal] = t0
        for name, values in self.tracker.initial(t0).items():
            lmp.numpy.extract_atom(f"d_{name}")[:nlocal] = values
        if self.storage is not None:
            for name, values in self.storage.initial(rows, t0).items():
                lmp.numpy.extract_atom(f"d_{name}")[:nlocal] = values

    def advance(self, steps: int) -> Segment:
        lmp = self.lmp
        # a run with LAMMPS' setup (the first; every run of a moving bed; the first after an
        # effect's command between segments) may move atoms between ranks and reallocate their
        # arrays: the views are taken anew. A frozen bed's other runs ('pre no': no exchange, no
        # borders, no sort) keep them (still checked every step: the atom and ghost counts and
        # the heat flow's address); a checkpoint between runs drops them (see checkpoint).
        setup = not self._runs or self.moving or self._set_up_again
        if setup:
            self._views = None
        self._set_up_again = False
        try:
            with self._ctrl_c_recorded():
                lmp.command(f"run {steps}" + (" post no" if setup else " pre no post no"))
            self._runs += 1
        except Exception as e:  # LAMMPS errors: lost atoms, bad input it found itself
            if isinstance(self._error, KeyboardInterrupt):  # a Ctrl-C in the same run comes first
                raise self._error from None
            raise RunError(f"LAMMPS stopped: {str(e).splitlines()[0]}") from None
        self.step += steps
        self._raise_what_stopped_the_run()
        if lmp.get_natoms() != self.n_total:
            raise RunError(f"lost atoms: {self.n_total - lmp.get_natoms()} of {self.n_total} left the box")
        return self._segment()

    @contextmanager
    def _ctrl_c_recorded(self) -> Iterator[None]:
        """While LAMMPS runs, a Ctrl-C is recorded as the callback's error instead of raised where it
        lands: one that arrives while LAMMPS' C code runs is raised as the callback is entered,
        before its `try` can catch it, and ctypes prints it and lets LAMMPS go on (a traceback on
        the terminal, the interrupt lost). The next step's check stops the run on every rank, and
        `advance` raises it. Only where Ctrl-C would raise (the main thread, Python's handler)."""
        if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
            yield
            return

        def record(signum, frame):
            self._error = KeyboardInterrupt()  # before any law's error: the user asked to stop

        signal.signal(signal.SIGINT, record)
        try:
            yield
        finally:
            signal.signal(signal.SIGINT, signal.default_int_handler)

    def _raise_what_stopped_the_run(self) -> None:
        """Raise, on every rank, what stopped the run (one collective: every rank takes part): an
        error in the per-step callback on any rank first, else the guard's flag on any particle."""
        outcome = all_min(self._stop_code() if self._error is not None else STOP_FLAGGED if self._flagged else GO)
        if outcome == STOP_INTERRUPTED:  # on this rank or another: every rank raises it
            raise self._error if isinstance(self._error, KeyboardInterrupt) else KeyboardInterrupt()
        if outcome == STOP_ERROR:
            self._raise_callback_error()
        if outcome == STOP_FLAGGED:
            self.guard.raise_first(self.gather("d_bad"), self.gather("temperature"), self.step * self.ts.dt)

    def _stop_code(self) -> int:
        """The outcome code of the error the callback holds (a Ctrl-C, or any other)."""
        return STOP_INTERRUPTED if isinstance(self._error, KeyboardInterrupt) else STOP_ERROR

    def _raise_callback_error(self) -> None:
        """Raise what the per-step callback raised on this rank or another (but a Ctrl-C) as a
        RunError naming it and where it came from."""
        e = self._error
        if e is None:
            raise RunError("slswf's per-step callback failed on another MPI rank (its error is in that rank's output)")
        where = traceback.extract_tb(e.__traceback__)[-1] if e.__traceback__ is not None else None
        at = f" ({Path(where.filename).name}:{where.lineno}, in {where.name})" if where else ""
        message = f"slswf's per-step callback failed near t = {self._last_step * self.ts.dt:.6g} s: {type(e).__name__}: {e}{at}"
        if self.ranks > 1:  # rank 0 writes the summary, which names only its own error: this rank's in the log
            print(f"MPI rank {self.rank}: {message}", file=sys.stderr, flush=True)
        raise RunError(message) from e

    def _segment(self) -> Segment:
        """Cumulative energies now, summed over all ranks by LAMMPS (collective)."""
        lmp, model = self.lmp, self.model
        nlocal = lmp.extract_setting("nlocal")
        s = self._state(nlocal)
        s.t = self.step * self.ts.dt
        if self.storage is not None:
            s.props["stored"][:] = self.storage.stored(s)
        else:
            s.props["stored"][:] = self._capacity(s.rows) * (s.temperature - self._t_initial(s.rows))
        n = 1 + len(self.terms)  # compute reduce gives a scalar for one input, a vector for more
        sums = [lmp.extract_compute("ledger", 0, 0)] if n == 1 else [lmp.extract_compute("ledger", 0, 1)[i] for i in range(n)]
        return Segment(time=s.t, energies=dict(zip(self.terms, sums[1:])), stored=sums[0],
                       t_max=lmp.extract_compute("Tmax", 0, 0), t_mean=lmp.extract_compute("Tmean", 0, 0), side=self._side_totals())

    def finish(self) -> Final:
        lmp = self.lmp
        if self.step % self.ts.steps_per_output:  # the shorter last segment's output
            lmp.command(f"write_dump all custom melt.lammpstrj {MELT_RECORD} modify {melt_record_modify(self.model)} append yes")
        if self.model.scene.output.dumps and self.step % self.ts.steps_per_dump:  # the last state, between full frames
            lmp.command(f"write_dump all custom dump.lammpstrj {FULL_DUMP} modify {FULL_DUMP_MODIFY} append yes")
        # the last temperatures are seen by no further callback
        nlocal = lmp.extract_setting("nlocal")
        s = self._state(nlocal)
        p = s.props
        self._flagged |= self.guard.flag(s.temperature, p["bad"])
        self.tracker.observe(s.temperature, self.step * self.ts.dt, p["tpeak"], p["tpeak_time"], p["tfused"])
        self._raise_what_stopped_the_run()
        own = effect_properties(self.model)
        return Final(xyz=self.gather("x", 3), temperature=self.gather("temperature"), peak=self.gather("d_tpeak"),
                     time_of_peak=self.gather("d_tpeak_time"), time_fused=fused_times(self.gather("d_tfused")),
                     props={name: self.gather(f"d_{name}") for name in own},
                     energies={term: self.gather(f"d_{term}") for term in self.terms})

    def close(self) -> None:
        if self.lmp is not None:
            self.lmp.close()
            self.lmp = None
        self._stack.close()



def truncate_dump(path: Path, step: int) -> None:
    """Keep the frames of a LAMMPS text dump before `step` (a resumed run writes the rest)."""
    if not path.is_file():
        return
    keep = 0
    with open(path, "rb") as fh:
        while True:
            at = fh.tell()
            line = fh.readline()
            if not line:
                keep = at
                break
            if line.startswith(b"ITEM: TIMESTEP") and int(fh.readline()) >= step:
                keep = at
                break
    with open(path, "rb+") as fh:
        fh.truncate(keep)
