"""Deck generation: golden decks of the example scenes, effect selection, validated values only."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from slswf import bed as bed_mod
from slswf import scene as scene_mod
from slswf.core.text import fmt
from slswf.deck import run_deck
from slswf.effects import REGISTRY
from slswf.model import Model
from slswf.stability import choose

from .conftest import effects, make_scene

GOLDEN = Path(__file__).parent / "golden"
EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def lattice_bed(s: scene_mod.Scene) -> bed_mod.BedData:
    """A deterministic bed (simple cubic, 1 % overlaps, bottom layer on the plate): decks then
    depend on the scene alone, so the golden files pin generated input, not a pour."""
    r = s.bed.particle_radius
    d = 2 * r * 0.99
    nx, ny, nz = int(s.bed.length / d), int(s.bed.width / d), max(1, int(s.bed.thickness / d))
    ix, iy, iz = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    xyz = np.stack([(ix.ravel() + 0.5) * d, (iy.ravel() + 0.5) * d, r * 0.99 + iz.ravel() * d], axis=1)
    b = bed_mod.from_arrays(xyz, np.full(len(xyz), r), s.material.density)
    b.info = {"pour": {"kn": 0.3, "kt": 0.3 * 2 / 7, "restitution": 0.3, "friction": 0.5, "kr": 0.3 * 2 / 7, "rolling_friction": 0.1},
              "stats": {"particles": b.n, "packing_fraction": 0.52}}
    return b


def deck_for(s):
    m = Model(s, lattice_bed(s))
    return run_deck(m, choose(m), version="GOLDEN")


@pytest.mark.parametrize("example", sorted(p.name for p in EXAMPLES.glob("*.toml")))
def test_golden_deck(example):
    scan: tuple[str, ...] = ("laser.path=[[0.5e-3, 0.2e-3], [0.1e-3, 0.2e-3]]",)
    if 'pattern = "hatch"' in (EXAMPLES / example).read_text():
        scan = "laser.hatch_region=[[0.1e-3, 0.1e-3], [0.5e-3, 0.3e-3]]", "laser.hatch_spacing=0.1e-3"
    s = scene_mod.load(EXAMPLES / example, ["bed.length=0.6e-3", "bed.width=0.4e-3", "bed.thickness=0.2e-3", *scan])
    text = deck_for(s)
    golden = GOLDEN / (example.replace(".toml", ".lmp"))
    if os.environ.get("SLSWF_UPDATE_GOLDEN"):
        golden.parent.mkdir(exist_ok=True)
        golden.write_text(text)
    assert golden.exists(), "run with SLSWF_UPDATE_GOLDEN=1 once to create the golden deck"
    assert text == golden.read_text()


def small(**kw):
    return make_scene(bed={"length": 0.6e-3, "width": 0.4e-3, "thickness": 0.2e-3},
                      laser={"path": [[0.5e-3, 0.2e-3], [0.1e-3, 0.2e-3]]}, **kw)


def test_thermal_only_deck_has_no_integrator_no_gravity():
    text = deck_for(small())
    assert "nve/sphere" not in text and "integrate" not in text and "gravity" not in text
    assert "neigh_modify    once yes" in text
    assert "xplane" not in text and "yplane" not in text


DEFAULT_ON = [n for n, e in REGISTRY.items() if e.default]


@pytest.mark.parametrize("name", list(REGISTRY))
def test_an_effect_is_in_the_deck_exactly_when_on(name):
    """Every effect has a fragment; its lines (and what it adds to the contact pair style or the
    plate wall) are in the deck when it is on and nowhere when it is off."""
    effect = REGISTRY[name]
    on = small(effects=effects(*set(DEFAULT_ON) | {name}))
    off = small(effects=effects(*(set(DEFAULT_ON) - {name})))
    m_on = Model(on, lattice_bed(on))
    text_on, text_off = deck_for(on).splitlines(), deck_for(off).splitlines()
    frag = [ln for ln in effect.fragment(m_on).splitlines() if ln.strip()]
    assert frag, f"effect {name!r} has no fragment in fixes/"
    for ln in frag:
        assert ln in text_on, (name, ln)
        assert ln not in text_off, (name, ln)
    for added, style in ((effect.pair_heat(m_on), "pair_coeff"), (effect.wall_heat(m_on), "fix             plate")):
        if added:
            assert any(ln.startswith(style) and added in ln for ln in text_on)
            assert not any(ln.startswith(style) and added in ln for ln in text_off)


def test_only_the_fragments_of_enabled_effects():
    text = deck_for(small(effects=effects("laser")))
    assert "pair_style" not in text and "wall/gran" not in text and "convection" not in text


def test_frozen_bed_deck_computes_no_contact_forces():
    """A frozen bed: pair zero (ghost atoms within the largest diameter) and no plate wall, slswf's
    callback conducts; numerics.frozen_contacts = "lammps" gives pair granular with heat and the wall."""
    m = Model(small(), lattice_bed(small()))
    text = deck_for(small())
    assert f"pair_style      zero {fmt(2 * float(m.bed.radius.max()))}" in text and "pair_coeff      * *" in text
    commands = [ln for ln in text.splitlines() if not ln.startswith("#")]
    assert not any("granular" in ln or "wall/gran" in ln or "heat radius" in ln for ln in commands)
    assert not any(ln.startswith("comm_modify") for ln in commands)  # no contact law reads the ghosts' velocities
    text = deck_for(small(numerics={"frozen_contacts": "lammps"}))
    assert "pair_style      granular" in text and "pair_style      zero" not in text
    assert "comm_modify     vel yes" in text.splitlines()  # pair granular's damping reads them
    assert any(ln.startswith("pair_coeff") and "heat radius" in ln for ln in text.splitlines())
    assert any(ln.startswith("fix             plate all wall/gran") and "heat radius" in ln for ln in text.splitlines())
    text = deck_for(small(effects=effects("conduction", "laser", "sintering")))  # a frozen bed with bonds
    assert "pair_style      zero" in text and "comm_modify     vel yes" in text.splitlines()  # bond bpm/rotational reads them


def newton_of(text: str) -> str | None:
    lines = [ln.split("#")[0].split()[1:] for ln in text.splitlines() if ln.startswith("newton ")]
    return " ".join(lines[0]) if lines else None


def test_newton_is_off_where_pairs_compute_nothing_or_a_storage_model_reads_the_heat_flow():
    """A frozen bed whose contacts the callback conducts (pair zero), or any bed with a storage model
    (melting), turns pair newton off; without bonds, bond newton too, so that LAMMPS sends no
    ghost's force back to its owner at every step (force->newton is either flag). Bonds keep it
    on; pair granular on a bed without a storage model keeps LAMMPS' default."""
    assert newton_of(deck_for(small())) == "off"
    assert newton_of(deck_for(small(effects=effects(*DEFAULT_ON, "melting")))) == "off"
    assert newton_of(deck_for(small(effects=effects("conduction", "laser", "sintering")))) == "off on"
    assert newton_of(deck_for(small(numerics={"frozen_contacts": "lammps"}))) is None
    assert newton_of(deck_for(small(effects=effects("conduction", "mechanics")))) is None
    assert newton_of(deck_for(small(effects=effects("conduction", "mechanics", "melting")))) == "off"


def test_mechanics_deck_integrates_and_rebuilds_neighbours():
    text = deck_for(small(effects=effects("conduction", "mechanics")))
    assert "fix             integrate all nve/sphere" in text and "fix             gravity" in text
    assert "neigh_modify    delay 0 every 1 check yes" in text and "comm_modify     vel yes" in text.splitlines()


def test_numbers_entering_a_deck_are_finite():
    with pytest.raises(ValueError):
        fmt(float("nan"))
    with pytest.raises(ValueError):
        fmt(float("inf"))
    assert float(fmt(0.1 + 0.2)) == 0.1 + 0.2


def test_scene_name_never_reaches_a_command():
    text = deck_for(small())
    name_lines = [ln for ln in text.splitlines() if "pa12-table1" in ln]
    assert name_lines and all(ln.startswith("#") for ln in name_lines)


def test_golden_liggghts_deck():
    """The LIGGGHTS deck of the example scene on the lattice bed (no LIGGGHTS needed to write it)."""
    from slswf.engines.liggghts import deck as liggghts_deck

    s = scene_mod.load(EXAMPLES / "pa12_table1.toml", ["bed.length=0.6e-3", "bed.width=0.4e-3", "bed.thickness=0.2e-3",
                                                       "laser.path=[[0.5e-3, 0.2e-3], [0.1e-3, 0.2e-3]]"])
    m = Model(s, lattice_bed(s))
    text, terms = liggghts_deck(m, choose(m))
    text = text.replace(f"slswf {__import__('slswf').__version__}", "slswf GOLDEN")
    assert terms == ["laser_absorbed_J", "convection_J", "radiation_J", "plate_J"]
    golden = GOLDEN / "pa12_table1.liggghts"
    if os.environ.get("SLSWF_UPDATE_GOLDEN"):
        golden.write_text(text)
    assert text == golden.read_text()


def test_liggghts_refuses_an_auto_cadence_that_cannot_divide_the_run():
    """163 steps (prime) with output_interval = "auto": no cadence of 2 or more steps divides the
    run, and the refusal says so instead of asking for an interval the scene never gave."""
    from slswf.core.errors import SceneError
    from slswf.engines.liggghts import LiggghtsEngine
    from slswf.stability import Timestep

    s = small(numerics={"output_interval": "auto"})
    m = Model(s, lattice_bed(s))
    with pytest.raises(SceneError, match="no cadence of 2 or more steps divides this run's 163 steps"):
        LiggghtsEngine(m, Timestep(dt=1e-5, steps_per_output=2, steps=163, limits=(), binding=None))
    with pytest.raises(SceneError, match="whole number of output intervals"):
        LiggghtsEngine(Model(small(), lattice_bed(small())), Timestep(dt=1e-5, steps_per_output=2, steps=163, limits=(), binding=None))


@pytest.mark.parametrize("laser, grid", [
    ({"path": [[0.7e-3, 0.25e-3], [0.1e-3, 0.25e-3]]}, "1 * 1"),  # along x: no cut across x
    ({"path": [[0.4e-3, 0.05e-3], [0.4e-3, 0.45e-3]]}, "* 1 1"),  # along y
    ({"path": [[0.1e-3, 0.1e-3], [0.7e-3, 0.4e-3]]}, "* * 1"),  # oblique: LAMMPS' choice
    ({"path": [[0.1e-3, 0.1e-3], [0.7e-3, 0.1e-3], [0.7e-3, 0.4e-3]]}, "* * 1"),  # a corner
    ({"pattern": "hatch", "hatch_region": [[0.1e-3, 0.1e-3], [0.7e-3, 0.4e-3]], "hatch_spacing": 100e-6,
      "hatch_angle": 90.0}, "* 1 1"),
])
def test_ranks_lie_along_the_tracks(laser, grid):
    """The ranks' grid has no cut across the direction every track runs in, so that every rank
    holds part of the beam's window (one layer of ranks in z always)."""
    s = make_scene(bed={"length": 0.8e-3, "width": 0.5e-3, "thickness": 0.2e-3}, laser={"radius": 100e-6, **laser})
    line = next(ln for ln in deck_for(s).splitlines() if ln.startswith("processors"))
    assert line.split("#")[0].split()[1:] == grid.split()
