"""Each effect on its own, on hand-built models, without LAMMPS: its law (heat rate), its time-step
limit and its ledger term, against the formula it claims. A new effect needs a test_<name>_... of
its own, here or in its module's tests (test_every_effect_has_a_unit_test)."""
from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest

from slswf import bed as bed_mod
from slswf.core.constants import SIGMA_SB
from slswf.effects import LEDGER_COLUMNS, LOSSES, REGISTRY, SOURCES, Sparse, StepState, dense
from slswf.effects.sintering import Bonding, new_bonds
from slswf.model import Model
from slswf.stability import context

from .conftest import effects, make_scene, sphere_capacity

R = 50e-6
POUR = {"kn": 0.3, "kt": 0.3 * 2 / 7, "restitution": 0.3, "friction": 0.5, "kr": 0.3 * 2 / 7, "rolling_friction": 0.1}


def model_of(xyz, radius, *on, **tables):
    s = make_scene(bed={"length": 0.6e-3, "width": 0.4e-3, "thickness": 0.2e-3, **tables.pop("bed", {})},
                   laser={"path": [[0.1e-3, 0.2e-3], [0.5e-3, 0.2e-3]], **tables.pop("laser", {})}, effects=effects(*on), **tables)
    b = bed_mod.from_arrays(np.asarray(xyz, float), np.asarray(radius, float), s.material.density)
    b.info["pour"] = dict(POUR)
    return Model(s, b)


def state(model, temperature, t=0.0):
    n = model.bed.n
    return StepState(rows=np.arange(n), temperature=np.asarray(temperature, float), heatflow=np.zeros(n), t=t,
                     t_mid=t + 0.5e-5, dt=1e-5)


def only_limit(effect, model):
    lims = effect.limits(model, context(model))
    assert len(lims) == 1 and lims[0].effect == effect.name
    return lims[0].dt_max


def test_conduction_two_spheres():
    delta = 1e-6
    m = model_of([[0.2e-3, 0.2e-3, 0.1e-3], [0.2e-3 + 2 * R - delta, 0.2e-3, 0.1e-3]], [R, R], "conduction")
    e = REGISTRY["conduction"]
    mat = m.scene.material
    H = 2 * mat.conductivity * mat.contact_radius_ratio * R  # mean contact radius chi R, H = 2 k a
    assert m.contact_conductance == pytest.approx([H], rel=1e-12)
    np.testing.assert_allclose(e.conductance(m, context(m)), [H, H], rtol=1e-12)
    assert only_limit(e, m) == pytest.approx(sphere_capacity(R, mat.density, mat.specific_heat) / H, rel=1e-12)
    assert e.ledger_term is None  # internal: its heat sums to zero
    # a frozen bed: slswf's callback conducts, H (T_j - T_i) into each sphere, and LAMMPS' pair has no heat
    np.testing.assert_allclose(e.law(m)(state(m, [500.0, 450.0])), [H * -50.0, H * 50.0], rtol=1e-12)
    assert e.pair_heat(m) == ""
    m = model_of(m.bed.xyz, [R, R], "conduction", numerics={"frozen_contacts": "lammps"})
    assert e.law(m) is None and f"heat radius {m.k_contact!r}" in e.pair_heat(m)


def test_contact_heat_on_a_rank_reads_its_ghost_copies():
    """Three spheres in a row, the middle one on this rank, its neighbours ghost copies (listed after
    it, one of them twice as a periodic image would be): the rank's own row only, whole."""
    delta = 1e-6
    xyz = [[0.1e-3 + k * (2 * R - delta), 0.2e-3, 0.1e-3] for k in range(3)]
    m = model_of(xyz, [R] * 3, "conduction")
    H = float(m.contact_conductance[0])
    law = REGISTRY["conduction"].law(m)
    s = StepState(rows=np.array([1]), temperature=np.array([450.0]), heatflow=np.zeros(1), t=0.0, t_mid=0.0, dt=1e-5,
                  reach_rows=np.array([1, 0, 2, 0]), reach_temperature=np.array([450.0, 500.0, 430.0, 500.0]))
    np.testing.assert_allclose(law(s), [H * (50.0 - 20.0)], rtol=1e-12)
    s.reach_rows, s.reach_temperature = np.array([1, 0]), np.array([450.0, 500.0])  # particle 3 missing
    with pytest.raises(RuntimeError, match="particle 3, in contact with particle 2"):
        law(s)


def test_laser_single_particle_under_the_beam():
    # the beam (40 um, reach 3.5 r_l) lies wholly over the bed
    m = model_of([[0.2e-3, 0.2e-3, 0.1e-3]], [R], "laser", laser={"radius": 40e-6, "power": 3.0, "path": [[0.2e-3, 0.2e-3], [0.4e-3, 0.2e-3]]})
    e = REGISTRY["laser"]
    L, A = m.scene.laser, m.scene.material.absorptivity
    s = state(m, [446.15])
    q = dense(e.law(m)(s), 1)
    # the same sum written out: A x q0(r) h^2 over the pixels the particle owns, beam at the path start
    ix, iy = np.nonzero(m.owner == 0)
    x, y = (ix + 0.5) * m.grid.h, (iy + 0.5) * m.grid.h
    bx, by = 0.2e-3 + L.speed * s.t_mid, 0.2e-3
    q0 = 2 * L.power / (math.pi * L.radius**2) * np.exp(-2 * ((x - bx) ** 2 + (y - by) ** 2) / L.radius**2)
    assert q[0] == pytest.approx(A * q0.sum() * m.grid.h**2, rel=1e-12)
    # what the particle does not take goes to the plate: the beam power adds up
    assert q[0] / A + s.extra["laser_transmitted_J"] == pytest.approx(L.power, rel=1e-9)
    assert only_limit(e, m) == pytest.approx(0.5 * L.radius / L.speed)
    assert e.scene_limits(m.scene)[0].dt_max == pytest.approx(0.5 * L.radius / L.speed)
    assert e.ledger_term == "laser_absorbed_J" and e.ledger_term in SOURCES and not e.native_heat
    s_off = state(m, [446.15], t=2 * L.scan_time)
    assert dense(e.law(m)(s_off), 1)[0] == 0.0  # after the scan the beam is off


def test_convection_rate_and_limit():
    m = model_of([[0.2e-3, 0.2e-3, 0.1e-3], [0.4e-3, 0.2e-3, 0.1e-3]], [R, R], "convection",
                 environment={"convection_coefficient": 50.0, "chamber_temperature": 400.0})
    e = REGISTRY["convection"]
    A = m.exposed_area
    assert A == pytest.approx([math.pi * R**2] * 2, rel=0.015)
    q = dense(e.law(m)(state(m, [500.0, 300.0])), 2)
    np.testing.assert_allclose(q, 50.0 * A * (400.0 - np.array([500.0, 300.0])), rtol=1e-14)
    assert only_limit(e, m) == pytest.approx(sphere_capacity(R, m.scene.material.density, m.scene.material.specific_heat) / (50.0 * A.max()))
    assert e.ledger_term in LOSSES and e.boundary_temperatures(m.scene) == [400.0]


def test_radiation_rate_and_linearised_limit():
    m = model_of([[0.2e-3, 0.2e-3, 0.1e-3]], [R], "radiation", material={"emissivity": 0.8},
                 environment={"chamber_temperature": 300.0})
    e = REGISTRY["radiation"]
    A = m.exposed_area[0]
    q = dense(e.law(m)(state(m, [900.0])), 1)
    assert q[0] == pytest.approx(0.8 * SIGMA_SB * A * (300.0**4 - 900.0**4), rel=1e-14)
    ctx = context(m)
    assert e.conductance(m, ctx)[0] == pytest.approx(4 * 0.8 * SIGMA_SB * A * ctx.t_high**3, rel=1e-14)
    C = sphere_capacity(R, m.scene.material.density, m.scene.material.specific_heat)
    assert only_limit(e, m) == pytest.approx(C / (4 * 0.8 * SIGMA_SB * A * ctx.t_high**3), rel=1e-12)
    assert e.ledger_term in LOSSES


def test_plate_rate_limit_and_native_heat():
    dw = 0.5e-6
    m = model_of([[0.2e-3, 0.2e-3, R - dw], [0.4e-3, 0.2e-3, 3 * R]], [R, R], "plate", environment={"plate_temperature": 400.0})
    e = REGISTRY["plate"]
    mat = m.scene.material
    G = 2 * mat.conductivity * mat.contact_radius_ratio * R
    np.testing.assert_allclose(m.plate_conductance, [G, 0.0], rtol=1e-12)
    q = dense(e.law(m)(state(m, [500.0, 500.0])), 2)
    np.testing.assert_allclose(q, [G * (400.0 - 500.0), 0.0], rtol=1e-12)
    assert only_limit(e, m) == pytest.approx(sphere_capacity(R, mat.density, mat.specific_heat) / G, rel=1e-12)
    assert not e.native(m) and e.wall_heat(m) == "" and e.ledger_term in LOSSES  # frozen: the law applies it
    m = model_of(m.bed.xyz, [R, R], "plate", environment={"plate_temperature": 400.0}, numerics={"frozen_contacts": "lammps"})
    assert e.native(m) and f"heat radius {m.k_plate!r}" in e.wall_heat(m)  # LAMMPS' wall applies it; the law feeds the ledger


@pytest.mark.parametrize("name", ["convection", "radiation", "plate"])
def test_surface_laws_give_rates_only_where_their_particles_are(name):
    """On a frozen bed the surface laws return their rates at the particles that have a surface
    (seen from above, or on the plate) only, by position in the state's rows, on a rank's subset
    too: the engine adds them there instead of adding a whole array of zeros."""
    # two columns of two: the bottom ones (0, 2) on the plate and hidden from above by the top ones (1, 3)
    xyz = [[0.15e-3, 0.2e-3, R * 0.99], [0.15e-3, 0.2e-3, 3 * R], [0.4e-3, 0.2e-3, R * 0.99], [0.4e-3, 0.2e-3, 3 * R]]
    m = model_of(xyz, [R] * 4, name, environment={"chamber_temperature": 400.0, "plate_temperature": 400.0})
    law = REGISTRY[name].law(m)
    full = law(state(m, [500.0, 520.0, 540.0, 560.0]))
    assert isinstance(full, Sparse) and full.at.dtype == np.int64 and full.values.dtype == np.float64
    assert full.at.tolist() == ([0, 2] if name == "plate" else [1, 3]) and np.all(full.values != 0.0)
    rows = np.array([3, 0])  # a rank holding particles 4 and 1, in that order
    s = StepState(rows=rows, temperature=np.array([560.0, 500.0]), heatflow=np.zeros(2), t=0.0, t_mid=0.5e-5, dt=1e-5)
    np.testing.assert_array_equal(dense(law(s), 2), dense(full, 4)[rows])


def test_mechanics_contact_time_limit():
    m = model_of([[0.2e-3, 0.2e-3, R]], [R], "mechanics")
    e = REGISTRY["mechanics"]
    t_c = math.pi * math.sqrt(m.bed.mass[0] / 2 / POUR["kn"])
    assert only_limit(e, m) == pytest.approx(t_c / 20)
    assert e.ledger_term is None and e.law(m) is None
    assert "nve/sphere" in e.fragment(m)


class FakeEngine:
    def __init__(self, xyz, v, temperature):
        self.data = {"x": xyz, "v": v, "temperature": temperature}
        self.commands: list[str] = []

    def gather(self, name, width=1):
        return self.data[name]

    def command(self, text):
        self.commands.append(text)


def test_sintering_criteria_and_bonds():
    d = 2 * R - 1e-8  # touching, an overlap whose elastic force kn delta is far below the critical force
    xyz = np.array([[0.1e-3, 0.2e-3, R], [0.1e-3 + d, 0.2e-3, R], [0.1e-3 + 2 * d, 0.2e-3, R], [0.5e-3, 0.2e-3, R]])
    m = model_of(xyz, [R] * 4, "sintering")
    e = REGISTRY["sintering"]
    ts = m.scene.material.sintering_temperature
    v = np.zeros((4, 3))
    hot = np.array([ts + 1, ts + 1, ts - 1, ts + 5])  # 2 is too cold, 3 touches nobody
    assert new_bonds(m, xyz, v, hot, set()) == [(0, 1)]
    fast = v.copy()
    fast[1, 0] = 2 * m.scene.sintering.critical_speed
    assert new_bonds(m, xyz, fast, hot, set()) == []  # too fast
    squeezed = xyz.copy()
    squeezed[1, 0] = 0.1e-3 + 2 * R - 2 * m.scene.sintering.critical_force / POUR["kn"]
    assert new_bonds(m, squeezed, v, hot, set()) == []  # too much normal force
    assert new_bonds(m, xyz, v, hot, {(0, 1)}) == []  # bonded already
    work = e.between_segments(m)
    assert isinstance(work, Bonding)
    engine = FakeEngine(xyz, v, hot)
    work(engine, 1e-3)
    work(engine, 2e-3)  # the same pair is never bonded twice
    assert engine.commands == ["create_bonds single/bond 1 1 2 special yes"] and work.bonds == [(1, 2, 1e-3)]
    kb = POUR["kn"]
    assert only_limit(e, m) == pytest.approx(math.pi * math.sqrt(m.bed.mass[0] / 2 / kb) / 20)
    assert e.atom_style == "bpm/sphere" and m.atom_style == "bpm/sphere"


@pytest.mark.parametrize("name", [n for n, e in REGISTRY.items() if e.ledger_term])
def test_an_effect_with_a_ledger_term_has_a_law_for_it(name):
    """The ledger column of an effect is filled by its law: on a one-particle model the law gives a
    finite rate per particle."""
    m = model_of([[0.3e-3, 0.2e-3, R * 0.99]], [R], name, environment={"chamber_temperature": 400.0, "plate_temperature": 400.0})
    law = REGISTRY[name].law(m)
    assert law is not None, f"{name} has the ledger column {REGISTRY[name].ledger_term} but no law"
    q = dense(law(state(m, [500.0])), 1)
    assert q.shape == (1,) and np.isfinite(q).all()
    assert REGISTRY[name].ledger_term in LEDGER_COLUMNS and (REGISTRY[name].ledger_term in LOSSES) == REGISTRY[name].ledger_loss


def test_every_effect_has_a_unit_test():
    """A test named test_<effect>_... for every registered effect, here or in its own test module."""
    names = {node.name for p in Path(__file__).parent.glob("test_*.py") for node in ast.walk(ast.parse(p.read_text()))
             if isinstance(node, ast.FunctionDef)}
    for effect in REGISTRY:
        assert any(n.startswith(f"test_{effect}_") for n in names), f"no test_{effect}_... in tests/"
