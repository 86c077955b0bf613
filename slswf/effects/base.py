"""What an effect is. An effect is one module in `slswf/effects/` and one LAMMPS fragment in
`fixes/`; its module declares everything slswf needs to know about it:

- scene: the fields it adds (with units, defaults and preset values), whole tables it owns, and the
  fields it requires when on;
- deck: its fragment, what it adds to the contact pair style or the plate wall, the atom style and
  per-atom properties it needs;
- numerics: its time-step limits, and its linearised conductance for the combined thermal limit,
  and the smallest heat capacity it can give a particle;
- heat: its heat-rate law (one function of the per-step state, used by every engine that applies
  the effect through Python) and its term in the energy ledger;
- optional hooks: an enthalpy model (storage), work between run segments, the temperature at
  which a particle counts as fused, and its own columns in the outputs.

Effects import nothing of slswf outside `slswf.core` and this package: they receive the scene and
the model (derived per-particle physics of the scene and its bed) as arguments.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, Mapping, Protocol

import numpy as np

from ..core.fields import Spec

if TYPE_CHECKING:  # types only: the model and the case sit in layers above the effects
    import pandas as pd

    from ..analysis import Case, Frame
    from ..model import Model


@dataclass(frozen=True)
class Limit:
    effect: str
    dt_max: float  # s
    reason: str


@dataclass
class StepState:
    """What a law sees during one step on one rank: this rank's particles (`rows` index the bed),
    their temperatures at the start of the step, the heat flow (W) the engine will integrate, the
    per-atom properties the enabled effects declared, and side records a law may report."""

    rows: np.ndarray
    temperature: np.ndarray
    heatflow: np.ndarray
    t: float  # start of the step, s
    t_mid: float  # its midpoint, where explicit rates of time are taken (the beam's position)
    dt: float
    mass: np.ndarray | None = None  # the engine's own particle masses (kg), where it has them
    xyz: np.ndarray | None = None  # positions (m), where the engine moves the particles
    props: Mapping[str, np.ndarray] = field(default_factory=dict)
    # side rates (W) reported for the record, not the balance: this rank's share, summed over ranks
    extra: dict[str, float] = field(default_factory=dict)
    # the particles a contact of this rank's can reach: its own first, then its copies of other
    # ranks' neighbours (ghost atoms), with their temperatures; None: `rows` and `temperature` alone
    reach_rows: np.ndarray | None = None
    reach_temperature: np.ndarray | None = None


@dataclass(frozen=True)
class Sparse:
    """Heat rates (W) into some of a state's particles, zero into the others: `at` their positions
    in the state's `rows` (int64, each once), `values` the rates. A surface law (convection,
    radiation, the plate on a frozen bed) heats a fraction of the bed; the engine adds it there
    only, instead of adding a whole array of zeros into the heat flow and the ledger."""

    at: np.ndarray
    values: np.ndarray

    def dense(self, n: int) -> np.ndarray:
        q = np.zeros(n)
        q[self.at] = self.values
        return q


Law = Callable[[StepState], "np.ndarray | Sparse"]  # heat rate (W) into each of the state's particles, or Sparse


def dense(q: "np.ndarray | Sparse", n: int) -> np.ndarray:
    """A law's rates as one value per particle of a state of n particles."""
    return q.dense(n) if isinstance(q, Sparse) else q


class OnRank:
    """`values` (by bed particle) for a rank's particles, `values[rows]`, gathered again only when
    the engine hands a new `rows` array (on a frozen bed: once per case, not every step or output)."""

    def __init__(self, values: np.ndarray):
        self.values = np.asarray(values)
        self._rows: np.ndarray | None = None
        self._local: np.ndarray | None = None
        self._nonzero: np.ndarray | None = None
        self._nonzero_values: np.ndarray | None = None
        self._identity_of: np.ndarray | None = None
        self._identity = False

    def __call__(self, rows: np.ndarray) -> np.ndarray:
        if rows is not self._rows:  # the cache holds `rows`, so its id cannot be reused by another array
            self._rows, self._local = rows, self.values[rows]
            self._nonzero = np.flatnonzero(self._local)
            self._nonzero_values = self._local[self._nonzero]
        return self._local

    def is_identity(self, rows: np.ndarray) -> bool:
        """`rows` is 0, 1, ..., n - 1 with `values` = arange(n): values[rows] is values itself."""
        self(rows)
        if self._identity_of is not rows:
            self._identity_of = rows
            self._identity = len(rows) == len(self.values) and bool(np.array_equal(self._local, self.values))
        return self._identity

    def nonzero(self, rows: np.ndarray) -> np.ndarray:
        """The positions in `rows` of the particles whose value is not zero."""
        self(rows)
        return self._nonzero

    def where_nonzero(self, rows: np.ndarray, temperature: np.ndarray,
                      law: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> Sparse:
        """law(values, temperatures) over the particles of `rows` whose value is not zero, 0 for the
        others (a surface law: only particles seen from above, or touching the plate, have one)."""
        at = self.nonzero(rows)
        return Sparse(at, np.asarray(law(self._nonzero_values, temperature[at]), dtype=np.float64))


@dataclass(frozen=True)
class LimitContext:
    t_high: float  # the hottest temperature the run can reach (K): radiation is linearised there
    capacity: np.ndarray  # the smallest heat capacity of each particle (J/K) over the enabled effects


def thermal_limit(effect: str, capacity: np.ndarray, conductance: np.ndarray, reason: str) -> list[Limit]:
    """Explicit Euler without overshoot: dt <= min_i C_i / G_i over the particles with G_i > 0."""
    on = conductance > 0
    if not on.any():
        return []
    with np.errstate(over="ignore"):  # a conductance of 1e-300 W/K limits nothing: inf, not a warning
        return [Limit(effect, float(np.min(capacity[on] / conductance[on])), reason)]


class Storage(Protocol):
    """How heat is stored when it is not m c_p dT (an enthalpy model). The engine calls `step` once
    per integration step after every law has added its heat: it may rewrite the heat flow so that
    the engine's T += dt q/(m c_p) lands on the model's temperature. The heat flow it reads must be
    each particle's whole heat flow: the LAMMPS deck then computes contacts with `newton off` for
    pairs (no contribution waits in a ghost atom for the reverse communication)."""

    def initial(self, rows: np.ndarray, temperature: np.ndarray) -> dict[str, np.ndarray]: ...

    def step(self, s: StepState) -> None: ...

    def stored(self, s: StepState) -> np.ndarray:
        """Heat stored in each particle since the start (J)."""
        ...


class EngineAccess(Protocol):
    """What work between segments may ask of an engine (LAMMPS): per-atom data of all ranks,
    ordered by atom id, and a command."""

    def gather(self, name: str, width: int = 1) -> np.ndarray: ...

    def command(self, text: str) -> None: ...


class SegmentWork(Protocol):
    """Work an effect does between run segments (every output interval), and the files it leaves."""

    def __call__(self, engine: EngineAccess, t: float) -> None: ...

    def write(self, folder) -> None: ...

    def state(self) -> Any:
        """What a checkpoint must keep of this work (JSON values)."""

    def restore(self, engine: EngineAccess, state: Any) -> None:
        """Continue from `state` on a resumed engine."""


def fusion_temperature_of(effects: list["Effect"], scene: Any) -> float:
    """The first of the effects' fusion temperatures, else the material's sintering temperature."""
    for e in effects:
        t = e.fusion_temperature(scene)
        if t is not None:
            return t
    return scene.material.sintering_temperature


class Effect:
    name: str = ""
    order: int = 0  # position in the scene's [effects] table, the deck and the ledger
    default: bool = False  # on when a scene does not say
    doc: str = ""  # one line: what it models (docs, `slswf check`)

    # scene
    fields: Mapping[str, Spec] = {}  # "table.field" -> declaration, added to that scene table
    tables: Mapping[str, Mapping[str, Spec]] = {}  # whole tables this effect owns: name -> fields
    requires: tuple[str, ...] = ()  # fields that must have a value when the effect is on

    def check(self, scene: Any) -> None:
        """Refuse (SceneError naming the field) what the field declarations cannot express alone,
        e.g. one field that must exceed another. Called when the effect is on."""

    # deck
    atom_style: str | None = None  # e.g. "bpm/sphere"; None: the default "sphere"
    uses_contacts: bool = False  # needs the granular pair style
    uses_plate_wall: bool = False  # needs the floor wall
    ghost_velocities: bool = False  # its LAMMPS styles read the ghost atoms' velocities (a bond style)
    properties: tuple[str, ...] = ()  # per-atom properties it keeps (d_<name>), carried across ranks
    moves_atoms: bool = False  # particles move (neighbour lists rebuilt, atoms change ranks)
    outputs: tuple[str, ...] = ()  # files it writes into the case folder (removed before a rerun)
    figure_names: tuple[str, ...] = ()  # the figures draw_figures may draw (files in figures/)
    # its case figures a sweep's own figure shows for every case (case figure -> sweep figure, drawn
    # by draw_sweep_figures): a sweep's cases then leave them out, as they do the core's
    sweep_figures: dict[str, str] = {}

    def fragment(self, model: "Model") -> str:
        return ""

    def pair_heat(self, model: "Model") -> str:
        """Keywords appended to the contact pair style (e.g. ' heat radius k')."""
        return ""

    def wall_heat(self, model: "Model") -> str:
        return ""

    # numerics
    def limits(self, model: "Model", ctx: LimitContext) -> list[Limit]:
        """Its stable time steps."""
        return []

    def scene_limits(self, scene: Any) -> list[Limit]:
        """Limits known from the scene alone (checked before a bed is made)."""
        return []

    def conductance(self, model: "Model", ctx: LimitContext) -> np.ndarray | None:
        """Linearised conductance (W/K) per particle, summed into the combined thermal limit."""
        return None

    def capacity(self, model: "Model") -> np.ndarray | None:
        """The smallest heat capacity (J/K) it can give each particle, if below m c_p."""
        return None

    # heat: the law (W per particle) and its ledger column (J, cumulative). `ledger_loss`: the
    # ledger reports heat leaving the particles (positive when they lose heat). `native_heat`: the
    # effect's LAMMPS fragment applies the heat itself and the law only feeds the ledger.
    ledger_term: str | None = None
    ledger_loss: bool = False
    native_heat: bool = False
    side_terms: tuple[str, ...] = ()  # ledger columns recorded beside the balance (J, cumulative)

    def law(self, model: "Model") -> Law | None:
        return None

    def native(self, model: "Model") -> bool:
        """The deck applies this effect's heat itself (the law only feeds the ledger)."""
        return self.native_heat

    def storage(self, model: "Model") -> Storage | None:
        return None

    def between_segments(self, model: "Model") -> SegmentWork | None:
        return None

    def boundary_temperatures(self, scene: Any) -> list[float]:
        """Temperatures it holds particles against (chamber gas, plate): they bound the run's
        temperatures below and above with the initial ones (maximum principle)."""
        return []

    def fusion_temperature(self, scene: Any) -> float | None:
        """The temperature at which a particle counts as fused, if this effect defines it."""
        return None

    def max_energy(self, scene: Any) -> float:
        """The most heat (J) it can put into the particles over the run (the guards' bound)."""
        return 0.0

    def max_rise(self, model: "Model") -> float:
        """The largest temperature rise (K) it can cause in one particle without losses (where the
        radiation limit is linearised)."""
        return 0.0

    def active_time(self, scene: Any) -> float:
        """How long it drives the run (s); the run lasts the longest of these plus the cool-down."""
        return 0.0

    def draw_fused_region(self, case: "Case", ax: Any) -> str:
        """Draw its own overlay on the fused-region figure; returns a note for the title."""
        return ""

    # outputs
    def particle_columns(self, case: "Case") -> dict[str, np.ndarray]:
        return {}

    def frame_fields(self, case: "Case", frame: "Frame") -> dict[str, np.ndarray]:
        """Per-particle fields of one dump frame it adds (the API's frames, the VTK series)."""
        return {}

    def frame_columns(self, case: "Case", frame: "Frame | None") -> dict[str, float]:
        """Its timeseries columns at one output. `frame` holds the temperatures of the particles at
        or above record_threshold (the melt record; -inf for the others), or every particle's (a
        full dump frame, where the melt record is missing), or is None (neither): a column must
        count only particles at or above that threshold."""
        return {}

    def summary(self, case: "Case") -> dict[str, Any]:
        """Fields it adds to summary.json (nested dicts are merged into the existing ones)."""
        return {}

    def timeseries_columns(self) -> tuple[str, ...]:
        return ()

    def table_columns(self) -> dict[str, tuple[str, ...]]:
        """sweep.csv columns it adds (when enabled in any case of the sweep): column -> path into
        summary.json."""
        return {}

    def draw_figures(self, case: "Case", series: "pd.DataFrame") -> dict[str, Any]:
        """Its own figures of a case, by file name in figures/ (matplotlib Figures, not saved)."""
        return {}

    def draw_sweep_figures(self, cases: "list[tuple[str, Case]]") -> dict[str, Any]:
        """Its figures of a sweep, by file name in the sweep's figures/ (matplotlib Figures, not
        saved), from (label, case) of each finished case it is enabled in."""
        return {}
