"""Deck generation: a pure function of (scene, bed) to text. No I/O beyond reading the templates
shipped in the package, no LAMMPS instance. The deck is lammps_inputs/run.lmp plus the fragments
of the enabled effects (registry order) and nothing else. Only validated numbers and our own
identifiers reach a deck (a LAMMPS deck can run shell commands)."""
from __future__ import annotations

from .core.text import fmt, fragment, template
from .effects import record_cut, record_threshold
from .effects.mechanics import contact_law
from .model import Model
from .stability import Timestep

# atom style -> (atom_style command, read_data arguments); bonds need room in the data structures
ATOM_STYLES = {
    "sphere": ("sphere 1", "bed.data"),
    "bpm/sphere": ("bpm/sphere", "bed.bpm.data extra/bond/per/atom 16 extra/special/per/atom 64"),
}
DATA_FILES = {"sphere": "bed.data", "bpm/sphere": "bed.bpm.data"}


def processor_grid(scene) -> str:
    """LAMMPS' `processors` for the run: one layer of ranks in z, and, where every track of the scan
    runs along x (or every one along y), no cut across that direction: the ranks then lie side by
    side along the track, so that each holds a part of the beam's window at every step (the beam's
    share of a step is the part that is not spread evenly over the bed), instead of the beam
    working on one rank while the others wait. Otherwise LAMMPS' own choice."""
    segments = [(b[0] - a[0], b[1] - a[1]) for t in scene.laser.tracks for a, b in zip(t, t[1:])]
    if segments and all(dy == 0.0 for _, dy in segments):
        return "processors      1 * 1  # every track along x: ranks side by side in y (the beam's work shared)"
    if segments and all(dx == 0.0 for dx, _ in segments):
        return "processors      * 1 1  # every track along y: ranks side by side in x (the beam's work shared)"
    return "processors      * * 1"


def ghost_velocities(model: Model) -> bool:
    """Whether the run's LAMMPS styles read the ghost atoms' velocities: the contact law (a moving
    bed, or numerics.frozen_contacts = "lammps") and any effect that says so (sintering's bonds)."""
    return not model.contacts_in_callback or any(e.ghost_velocities for e in model.effects)


def effects_block(model: Model) -> str:
    effs = model.effects
    law = contact_law(model)
    parts: list[str] = []
    if model.contacts_in_callback:  # a frozen bed: the callback conducts; LAMMPS keeps the ghosts
        if any(e.uses_contacts for e in effs):
            parts.append(fragment("contact_frozen", cutoff=fmt(2.0 * float(model.bed.radius.max()))))
    elif any(e.uses_contacts for e in effs):
        heat = "".join(e.pair_heat(model) for e in effs)
        parts.append(fragment("contact", heat=heat, **law))
    if any(e.uses_plate_wall for e in effs) and not model.contacts_in_callback:
        heat = "".join(e.wall_heat(model) for e in effs)
        temp = f" temperature {fmt(model.scene.environment.plate_temperature)}" if heat else ""
        parts.append(fragment("wall", heat=heat, temperature=temp, **law))
    for e in effs:
        frag = e.fragment(model)
        if frag:
            parts.append(frag)
    return "\n".join(parts) + ("\n" if parts else "")


def ledger_terms(model: Model) -> list[str]:
    """Energy-ledger terms of the enabled effects, in registry order (per-atom property d_<term>)."""
    return [e.ledger_term for e in model.effects if e.ledger_term]


def effect_properties(model: Model) -> list[str]:
    """Per-atom properties the enabled effects keep."""
    return [p for e in model.effects for p in e.properties]


MELT_RECORD = "id x y z c_T[1]"  # melt.lammpstrj's columns (T renamed temperature)
FULL_DUMP = "id type radius x y z c_T[1]"  # dump.lammpstrj's: what OVITO reads
FULL_DUMP_MODIFY = "colname c_T[1] temperature sort id format float %.10g"


def melt_record_modify(model: Model) -> str:
    """The dump_modify keywords of the melt record: only the particles at or above the threshold."""
    return f"{FULL_DUMP_MODIFY} thresh c_T[1] >= {fmt(record_cut(model.scene))}"


def melt_record(model: Model, ts: Timestep) -> str:
    """The melt record: at every output, the particles at or above record_threshold (the melt
    pool: a few hundred lines on the Table 1 case where a full frame has 1662; every particle when
    the threshold is near the preheat), which is all timeseries.csv needs."""
    return (f"# melt record: the particles at or above {fmt(record_threshold(model.scene))} K at every output (cut 1e-9 below it:\n"
            "# a full frame's 10 digits may round a particle up to the threshold)\n"
            f"dump            melt all custom {ts.steps_per_output} melt.lammpstrj {MELT_RECORD}\n"
            f"dump_modify     melt {melt_record_modify(model)}\n")


def run_deck(model: Model, ts: Timestep, version: str = "") -> str:
    """The heating run's deck for (scene, bed) with the chosen time step."""
    s = model.scene
    terms = ledger_terms(model)
    props = "".join(f" d_{t}" for t in terms + effect_properties(model))
    columns = " ".join(f"c_track[{i + 2}]" for i in range(1 + len(terms)))  # stored, then each term
    frozen = model.frozen
    dump = melt_record(model, ts)
    if s.output.dumps:
        dump += (
            f"dump            field all custom {ts.steps_per_dump} dump.lammpstrj {FULL_DUMP}\n"
            f"dump_modify     field {FULL_DUMP_MODIFY}\n"
        )
    atom_style, read_data = ATOM_STYLES[model.atom_style]
    return template("run.lmp").format(
        name=s.name, version=version, effects=", ".join(s.effects.enabled) or "none",
        dt=fmt(ts.dt), binding=f"limited by {ts.binding.effect}" if ts.binding else "no limit",
        steps=ts.steps, steps_per_output=ts.steps_per_output,
        t_initial=fmt(s.bed.temperature), cp=fmt(s.material.specific_heat),
        skin=fmt(0.2 * float(model.bed.radius.min())),
        neigh_modify="once yes" if frozen else "delay 0 every 1 check yes",
        # ghost velocities are read by the contact law and by bond styles only; with the callback
        # conducting on a frozen bed and no bonds, nothing reads them, and they were a third of what
        # each step sent between ranks (about 50 of 170-190 us of communication a step at 1e5
        # particles on two ranks)
        comm_modify="comm_modify     vel yes\n" if ghost_velocities(model) else "",
        effects_block=effects_block(model), dump=dump, ledger_properties=props, ledger_columns=columns,
        atom_style=atom_style, read_data=read_data, processors=processor_grid(s),
        newton=newton_line(model),
    )



def newton_line(model) -> str:
    """LAMMPS' `newton` for the run. Pairs off where a rank must hold each of its atoms' whole heat
    flow when the callback reads it (a storage model), and where the callback conducts the
    contacts (pair zero computes nothing in pairs). Bonds off too, unless the atom style has bonds
    (sintering's): with both off LAMMPS no longer sends every ghost atom's force and torque back
    to its owner at every step (all zero here), one of the step's exchanges between ranks, and a
    wait for the other rank, fewer."""
    storage = any(e.storage(model) is not None for e in model.effects)
    if not (storage or model.contacts_in_callback):
        return ""
    why = ("each rank has its atoms' whole heat flow when the callback reads it" if storage
           else "no pair force or heat is computed (the callback conducts)")
    if model.atom_style != "sphere":  # bpm/sphere: bonds
        return f"newton          off on  # pairs: {why}; bonds on\n"
    return f"newton          off  # pairs: {why}; both off: no ghost's force goes back to its owner at each step\n"


def resume_deck(deck: str, restart: str) -> str:
    """The same run continued from a LAMMPS restart file: the box, atoms, their per-atom properties
    (temperatures, slswf's bookkeeping), bonds and contact history come from `restart`; every
    fix, compute and setting is defined again as in `deck` (a restart keeps no fixes). The
    commands that may only precede a box go, the initial temperature is not set again, and the
    dump appends to the frames already written."""
    out: list[str] = []
    replaced = {"read_data": 0, "set": 0}
    for line in deck.splitlines():
        word = line.split(" ", 1)[0]
        if word in ("units", "atom_style", "boundary"):
            continue  # kept in the restart file; an error after a box exists
        if word == "read_data":
            line = f"read_restart    {restart}"
            replaced["read_data"] += 1
        elif word == "set" and " temperature " in line:
            replaced["set"] += 1
            continue
        elif word == "dump_modify":
            line += " append yes"
        out.append(line)
    if replaced != {"read_data": 1, "set": 1}:  # the template changed: say so rather than resume wrongly
        raise ValueError(f"resume_deck does not recognise the deck (replaced {replaced})")
    return "\n".join(out) + "\n"
