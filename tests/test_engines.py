"""Engines against each other: the numpy reference engine (the paper's equations) and LIGGGHTS 3.8
against LAMMPS on the same bed. LIGGGHTS tests skip where the `liggghts` binary is absent."""
from __future__ import annotations

import shutil

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from scipy.spatial import cKDTree

from slswf import case
from slswf.cli import main
from slswf.engines.lammps.engine import LammpsEngine
from slswf.engines.reference import cell_list_pairs

from .conftest import effects, make_scene

R = 50e-6
needs_liggghts = pytest.mark.skipif(shutil.which("liggghts") is None,
                                    reason="LIGGGHTS not installed: apt-get install liggghts (.ci/run does)")


def test_cell_list_finds_the_same_contacts_as_a_kd_tree():
    rng = np.random.default_rng(0)
    xyz = rng.uniform(0, 1e-3, (600, 3))
    r = rng.uniform(20e-6, 60e-6, 600)
    pairs, delta = cell_list_pairs(xyz, r)
    tree = cKDTree(xyz).query_pairs(2 * r.max(), output_type="ndarray")
    d = np.linalg.norm(xyz[tree[:, 0]] - xyz[tree[:, 1]], axis=1)
    ref = {tuple(p) for p, dd in zip(np.sort(tree, axis=1), d) if r[p[0]] + r[p[1]] - dd > 0}
    assert {tuple(p) for p in pairs} == ref and np.all(delta > 0)


def small_scene(**kw):
    return make_scene(bed={"length": 1.0e-3, "width": 0.6e-3, "thickness": 0.25e-3},
                      laser={"path": [[0.85e-3, 0.3e-3], [0.15e-3, 0.3e-3]], "radius": 100e-6},
                      numerics={"cooldown": 1e-3, **kw.pop("numerics", {})}, **kw)


def both(tmp_path, engine, scene=None, bed=None):
    s = scene or small_scene()
    prep = case.prepare(s, bed=bed)
    a = case.run(s, tmp_path / "lammps", prepared=prep)
    b = case.run(s, tmp_path / engine, prepared=prep, engine=engine)
    assert a["status"] == "ok" and b["status"] == "ok", (a.get("error"), b.get("error"))
    return a, b, pd.read_csv(tmp_path / "lammps" / "particles.csv"), pd.read_csv(tmp_path / engine / "particles.csv")


def timeseries_from_full_frames(folder):
    """The case's timeseries computed from its full dump frames (its melt record set aside)."""
    from slswf.analysis import Case

    record = folder / "melt.lammpstrj"
    aside = folder / "melt.aside"
    record.rename(aside)
    try:
        return Case(folder).timeseries()
    finally:
        aside.rename(record)


def assert_melt_record_gives_the_timeseries(folder):
    ts = pd.read_csv(folder / "timeseries.csv")
    assert (ts["melt_particles"] > 0).any()  # the comparison can fail
    pd.testing.assert_frame_equal(timeseries_from_full_frames(folder), ts)


def test_reference_engine_matches_lammps_to_round_off(tmp_path):
    a, b, pa, pb = both(tmp_path, "reference")
    assert b["engine"] == "reference"
    assert_melt_record_gives_the_timeseries(tmp_path / "reference")
    ta, tb = (pd.read_csv(tmp_path / n / "timeseries.csv") for n in ("lammps", "reference"))
    assert ta["melt_particles"].tolist() == tb["melt_particles"].tolist()
    assert b["peak_temperature_K"] == pytest.approx(a["peak_temperature_K"], rel=1e-10)
    assert b["fused"] == a["fused"]
    # particles.csv holds 10 significant digits (csv_text's %.10g): two values equal to round-off
    # can be written one unit of the last digit apart (661.9915822 and ...821 on the bed settled
    # since slswf 0.3), up to 1e-9 relative
    np.testing.assert_allclose(pb["peak_temperature_K"], pa["peak_temperature_K"], rtol=1e-9)
    np.testing.assert_allclose(pb["final_temperature_K"], pa["final_temperature_K"], rtol=1e-9)
    for k in ("laser_absorbed_J", "convection_J", "radiation_J", "plate_J", "stored_J"):
        assert b["energy"][k] == pytest.approx(a["energy"][k], rel=1e-8, abs=1e-15)


def test_reference_mechanics_collision_conserves_momentum_and_restitution(hand_bed, tmp_path):
    """Eq. 2 with the damping chosen for restitution e: two spheres meet head on; x-momentum is
    conserved and they part with e times their approach speed."""
    from slswf.engines.reference import ReferenceEngine
    from slswf.model import Model
    from slswf.stability import Timestep

    b = hand_bed([[0.3e-3, 0.3e-3, 0.3e-3], [0.3e-3 + 2 * R + 1e-7, 0.3e-3, 0.3e-3]], [R, R])
    b.info["pour"] = {"kn": 1.0, "kt": 0.3, "restitution": 0.5, "friction": 0.0, "kr": 0.3, "rolling_friction": 0.0}
    s = make_scene(bed={"length": 0.8e-3, "width": 0.6e-3, "thickness": 0.6e-3}, laser={"path": [[0.1e-3, 0.3e-3], [0.5e-3, 0.3e-3]]},
                   effects=effects("mechanics"))
    m = Model(s, b)
    runner = ReferenceEngine(m, Timestep(1e-7, 10, 10, (), None))
    xyz, vel = m.bed.xyz.copy(), np.array([[0.01, 0, 0], [-0.01, 0, 0]])
    mass = m.bed.mass
    for _ in range(20000):
        pairs, delta = cell_list_pairs(xyz, m.bed.radius)
        xyz, vel = runner._move(xyz, vel, m.bed.radius, mass, pairs, delta, 1e-7)
        vel[:, 2] = 0.0  # gravity is not the subject here
        if len(pairs) == 0 and vel[0, 0] < 0:
            break
    assert mass @ vel[:, 0] == pytest.approx(0.0, abs=1e-12 * mass[0])
    e = (vel[1, 0] - vel[0, 0]) / 0.02
    assert e == pytest.approx(0.5, rel=0.05)


@needs_liggghts
def test_liggghts_conductance_mapping_on_two_spheres_and_the_plate(hand_bed, tmp_path):
    """A sphere on a hot plate and a second sphere on top of it: LIGGGHTS' lens conductance, mapped
    by slswf, relaxes both as LAMMPS does."""
    b = hand_bed([[0.2e-3, 0.2e-3, R - 0.5e-6], [0.2e-3, 0.2e-3, 3 * R - 1.5e-6]], [R, R])
    s = make_scene(bed={"length": 0.4e-3, "width": 0.4e-3, "thickness": 0.2e-3}, laser={"path": [[0.1e-3, 0.2e-3], [0.3e-3, 0.2e-3]]},
                   effects=effects("conduction", "plate"), environment={"plate_temperature": 600.0},
                   numerics={"cooldown": 0.05, "timestep": 1e-5, "output_interval": 1e-3})
    a, g, pa, pg = both(tmp_path, "liggghts", s, b)
    rise_a = pa["final_temperature_K"].to_numpy() - s.bed.temperature
    rise_g = pg["final_temperature_K"].to_numpy() - s.bed.temperature
    assert rise_a[1] > 1.0  # heat reached the upper sphere through the contact
    np.testing.assert_allclose(rise_g, rise_a, rtol=2e-3)


@needs_liggghts
def test_liggghts_agrees_with_lammps_on_a_settled_bed(tmp_path):
    """With the paper's beam (r_l = 4 particle radii): LIGGGHTS integrates the Gaussian over each
    visible area to second order, the others over pixels; they agree within 1 % on the peak."""
    s = make_scene(bed={"length": 1.4e-3, "width": 1.0e-3, "thickness": 0.25e-3},
                   laser={"path": [[1.2e-3, 0.5e-3], [0.2e-3, 0.5e-3]]}, numerics={"cooldown": 1e-3})
    a, g, pa, pg = both(tmp_path, "liggghts", s)
    base = 446.15
    assert (g["peak_temperature_K"] - base) == pytest.approx(a["peak_temperature_K"] - base, rel=0.01)
    assert g["fused"]["particles"] == pytest.approx(a["fused"]["particles"], rel=0.02)
    assert g["energy"]["balance_error"] < 1e-2
    assert (tmp_path / "liggghts" / "in.liggghts").exists() and (tmp_path / "liggghts" / "log.liggghts").exists()
    assert_melt_record_gives_the_timeseries(tmp_path / "liggghts")


@needs_liggghts
@pytest.mark.parametrize("cadence", ["auto", 3e-4], ids=["auto", "every-3-steps"])
def test_liggghts_ledger_closes_with_outputs_several_steps_apart(tmp_path, cadence):
    """fix ave/time with N > 1 samples the steps 1..step, not 0..step: with outputs several steps
    apart (the default "auto" cadence) the ledger closes and LIGGGHTS absorbs what it absorbs with
    an output every step (to the one-sample offset of its running mean)."""
    base = dict(bed={"length": 1.0e-3, "width": 0.6e-3, "thickness": 0.25e-3},
                laser={"path": [[0.85e-3, 0.3e-3], [0.15e-3, 0.3e-3]], "radius": 100e-6})
    s = make_scene(**base, numerics={"cooldown": 1e-3, "output_interval": cadence})
    prep = case.prepare(s)
    ts = prep[1]
    assert ts.steps_per_output >= 2 and ts.steps % ts.steps_per_output == 0
    g = case.run(s, tmp_path / "g", prepared=prep, engine="liggghts")
    assert g["status"] == "ok", g.get("error")
    every = make_scene(**base, numerics={"cooldown": 1e-3, "timestep": ts.dt, "output_interval": ts.dt})
    g1 = case.run(every, tmp_path / "g1", prepared=case.prepare(every, bed=prep[0].bed), engine="liggghts")
    assert g1["status"] == "ok" and g1["steps"] == g["steps"]
    assert g["energy"]["laser_absorbed_J"] == pytest.approx(g1["energy"]["laser_absorbed_J"], rel=2e-3)
    assert g["energy"]["balance_error"] < 1e-3 and g["peak_temperature_K"] == pytest.approx(g1["peak_temperature_K"], rel=1e-9)


def test_compare_command_writes_table_and_figure(tmp_path):
    res = CliRunner().invoke(main, ["compare", "--quiet", "--engines", "lammps,reference", "--out", str(tmp_path),
                                    "--set", "bed.length=0.8e-3", "--set", "bed.width=0.5e-3", "--set", "bed.thickness=0.2e-3",
                                    "--set", "laser.radius=100e-6", "--set", "laser.path=[[0.7e-3, 0.25e-3], [0.1e-3, 0.25e-3]]",
                                    "--set", "numerics.cooldown=3e-4"])
    assert res.exit_code == 0, res.output + res.stderr
    t = pd.read_csv(tmp_path / "compare.csv")
    assert list(t["engine"]) == ["lammps", "reference"]
    assert {"peak_temperature_K", "fused_particles", "fused_area_m2", "laser_absorbed_J", "wall_time_s", "particle_steps_per_s"} <= set(t.columns)
    assert abs(t["peak_rise_diff_vs_lammps"].iloc[1]) < 1e-9
    assert (tmp_path / "compare.png").exists()
    res = CliRunner().invoke(main, ["compare", "--engines", "lammps,abaqus"])
    assert res.exit_code == 2 and "--engines" in res.stderr


@pytest.mark.parametrize("extra", [{}, {"effects": effects("conduction", "laser", "convection", "radiation", "plate", "melting")}],
                         ids=["five-effects", "melting"])
def test_frozen_bed_contact_kernel_gives_the_answers_of_pair_granular(tmp_path, extra):
    """On a frozen bed slswf's callback conducts over the fixed contact list and to the plate
    (numerics.frozen_contacts = "slswf", the default); LAMMPS' pair granular and wall/gran (the
    same H_ij = 2 k a_ij from the same overlaps) must give the same run to round-off."""
    s_fast = small_scene(**extra)
    s_pair = small_scene(numerics={"frozen_contacts": "lammps"}, **extra)
    prep = case.prepare(s_fast)
    a = case.run(s_fast, tmp_path / "slswf", prepared=prep)
    b = case.run(s_pair, tmp_path / "pair", prepared=case.prepare(s_pair, bed=prep[0].bed))
    assert a["status"] == "ok" and b["status"] == "ok", (a.get("error"), b.get("error"))
    assert "pair_style      zero" in (tmp_path / "slswf" / "in.lammps").read_text()
    assert "pair_style      granular" in (tmp_path / "pair" / "in.lammps").read_text()
    assert a["peak_temperature_K"] == pytest.approx(b["peak_temperature_K"], rel=1e-10)
    assert a["fused"]["particles"] == b["fused"]["particles"]
    pa, pb = pd.read_csv(tmp_path / "slswf" / "particles.csv"), pd.read_csv(tmp_path / "pair" / "particles.csv")
    for col in ("peak_temperature_K", "final_temperature_K"):  # (10 significant digits in the file)
        np.testing.assert_allclose(pa[col], pb[col], rtol=1e-9)
    for k in ("laser_absorbed_J", "convection_J", "radiation_J", "plate_J", "stored_J"):
        assert a["energy"][k] == pytest.approx(b["energy"][k], rel=1e-9, abs=1e-15)


def spy_on_laws(monkeypatch, see) -> list[int]:
    """Every law a LAMMPS engine runs calls see(state) before it; the number of laws of each engine
    started, in a list that fills as they start."""
    laws: list[int] = []
    start = LammpsEngine.start

    def spying(self, folder):
        laws.append(len(self.laws))
        self.laws = [(lambda s, law=law: (see(s), law(s))[1], term, native) for law, term, native in self.laws]
        return start(self, folder)

    monkeypatch.setattr(LammpsEngine, "start", spying)
    return laws


def short_scan(output_interval: float):
    """A small frozen bed under a 0.4 mm scan at steps of 0.1 ms, no figures."""
    return make_scene(bed={"length": 0.6e-3, "width": 0.4e-3, "thickness": 0.2e-3},
                      laser={"path": [[0.5e-3, 0.2e-3], [0.1e-3, 0.2e-3]], "radius": 100e-6},
                      numerics={"timestep": 1e-4, "output_interval": output_interval, "cooldown": 3e-4}, output={"figures": False})


def test_a_frozen_beds_laws_see_one_rows_array_for_the_whole_run(tmp_path, monkeypatch):
    """The laws keep what they derive from a rank's particles (the beam's runs of them, the contact
    operator, the surface laws' values) by the identity of the rows array they are handed: on a
    frozen bed it is one array from the first step to the last, across the output segments (a new
    array with the same ids at each segment made every law build its cache again at every output)."""
    seen: list[tuple] = []
    spy_on_laws(monkeypatch, lambda s: seen.append((s.rows, s.reach_rows)))
    summary = case.run(short_scan(output_interval=2e-4), tmp_path / "c")
    assert summary["status"] == "ok", summary.get("error")
    assert summary["steps"] >= 3 * 2  # several segments
    rows, reach = seen[0]
    assert reach is not None  # the contacts are conducted in the callback, over ghost copies too
    assert all(r is rows and g is reach for r, g in seen)
    np.testing.assert_array_equal(np.sort(rows), np.arange(len(rows)))


def test_a_moving_beds_views_are_taken_anew_when_lammps_reorders_its_atoms(tmp_path, monkeypatch):
    """On a moving bed the views into LAMMPS' arrays are kept from step to step while the atoms'
    ids are those they were taken with; LAMMPS moves and reorders atoms when it builds its
    neighbour lists again, without changing the atom count or reallocating, and the next state
    must then follow the atoms (here two ids swapped in LAMMPS' own array, and back)."""
    seen: list[tuple] = []
    advance = LammpsEngine.advance

    def checking(self, steps):
        segment = advance(self, steps)
        if not seen:
            nlocal = self.lmp.extract_setting("nlocal")
            first = self._state(nlocal)
            kept = self._state(nlocal).rows is first.rows  # nothing moved: the same views
            ids = self.lmp.numpy.extract_atom("id")
            ids[[0, 1]] = ids[[1, 0]]
            swapped = self._state(nlocal)
            ids[[0, 1]] = ids[[1, 0]]
            seen.append((first.rows.copy(), kept, swapped.rows.copy(), self._state(nlocal).rows.copy()))
        return segment

    monkeypatch.setattr(LammpsEngine, "advance", checking)
    s = make_scene(bed={"length": 0.4e-3, "width": 0.4e-3, "thickness": 0.2e-3}, laser={"path": [[0.3e-3, 0.2e-3], [0.1e-3, 0.2e-3]]},
                   effects=effects("conduction", "laser", "mechanics"), output={"figures": False}, numerics={"cooldown": 0.0})
    summary = case.run(s, tmp_path / "c")
    assert summary["status"] == "ok", summary.get("error")
    (first, kept, swapped, back), = seen
    assert kept
    assert swapped[0] == first[1] and swapped[1] == first[0] and np.array_equal(swapped[2:], first[2:])
    np.testing.assert_array_equal(back, first)


def test_the_laws_run_once_per_step_not_again_at_each_segments_setup(tmp_path, monkeypatch):
    """fix external also calls back during a run's setup, at a step already integrated: the laws
    are computed at each integrated step only, at that step's own time (they were computed once
    more at the setup, the heat thrown away by fix heat/flow), one output a step included."""
    calls: list[float] = []
    laws = spy_on_laws(monkeypatch, lambda s: calls.append(s.t))
    summary = case.run(short_scan(output_interval=1e-4), tmp_path / "c")
    assert summary["status"] == "ok", summary.get("error")
    steps, dt = summary["steps"], summary["timestep_s"]
    assert laws and len(calls) == steps * laws[0]
    assert sorted(set(calls)) == pytest.approx([k * dt for k in range(steps)], abs=1e-12)
