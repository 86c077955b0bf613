"""The mechanics effect during the heating run (eq. 2-3, 8, gravity) and sintering bonds (section 2.5)."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from slswf import case
from slswf.analysis import read_dump
from slswf.engines import build_bed
from slswf.model import Model

from .conftest import effects, make_scene

R = 50e-6
G = 9.81
LAW = {"kn": 1.0, "kt": 2 / 7, "restitution": 0.3, "friction": 0.5, "kr": 2 / 7, "rolling_friction": 0.1}


def air_scene(**numerics):
    return make_scene(bed={"length": 1.0e-3, "width": 1.0e-3, "thickness": 0.9e-3},
                      laser={"path": [[0.1e-3, 0.5e-3], [0.9e-3, 0.5e-3]]}, effects=effects("mechanics"),
                      numerics={"output_interval": 1e-5, **numerics})


def run_with_velocity(scene, bed, v, tmp_path):
    bed.info["pour"] = dict(LAW)
    model, ts = case.prepare(scene, bed=bed)
    model.initial_velocity = np.asarray(v, float)
    summary = case.run(scene, tmp_path / "case", bed=bed, prepared=(model, ts))
    assert summary["status"] == "ok", summary.get("error")
    return summary, model, read_dump(tmp_path / "case" / "dump.lammpstrj", summary["timestep_s"])


@pytest.mark.parametrize("steps_per_contact,tol", [(200, 0.01), (40, 0.08)])
def test_binary_collision_restitution(hand_bed, tmp_path, steps_per_contact, tol):
    """Hooke spring with the damping LAMMPS derives from e: the pair parts with e times its approach
    speed, to 1 % at t_c/200; the default t_c/40 (half the t_c/20 limit) loses up to 8 % (velocity
    Verlet evaluates the damping at half steps): what accuracy costs in time."""
    b = hand_bed([[0.45e-3, 0.5e-3, 0.5e-3], [0.45e-3 + 2 * R + 2e-7, 0.5e-3, 0.5e-3]], [R, R])
    v0 = 0.01
    t_c = np.pi * np.sqrt(b.mass[0] / 2 / LAW["kn"])
    scene = air_scene(cooldown=4e-4, timestep=t_c / steps_per_contact, output_interval=t_c / steps_per_contact * 10)
    summary, model, frames = run_with_velocity(scene, b, [[v0, 0, 0], [-v0, 0, 0]], tmp_path)
    f1, f2 = frames[-2], frames[-1]
    vx = (f2.xyz[:, 0] - f1.xyz[:, 0]) / (f2.time - f1.time)
    assert np.linalg.norm(f2.xyz[0] - f2.xyz[1]) > 2 * R  # parted
    e = (vx[1] - vx[0]) / (2 * v0)
    assert e == pytest.approx(LAW["restitution"], rel=tol)
    assert vx.sum() == pytest.approx(0.0, abs=1e-3 * v0)  # equal masses: momentum conserved (float32 dump positions)


def test_momentum_without_walls(hand_bed, tmp_path):
    """A cloud of spheres colliding in mid-air: the centre of mass moves as one free body under gravity."""
    rng = np.random.default_rng(4)
    centres = np.array([[0.35e-3 + 1.05e-4 * i, 0.4e-3 + 1.05e-4 * j, 0.5e-3 + 1.05e-4 * k]
                        for i in range(3) for j in range(3) for k in range(2)])
    b = hand_bed(centres, [R] * len(centres))
    v = rng.normal(0, 0.02, (len(centres), 3))
    summary, model, frames = run_with_velocity(air_scene(cooldown=3e-4), b, v, tmp_path)
    m = model.bed.mass
    t = frames[-1].time
    com0 = (m[:, None] * frames[0].xyz).sum(0) / m.sum()
    com = (m[:, None] * frames[-1].xyz).sum(0) / m.sum()
    p0 = (m[:, None] * v).sum(0) / m.sum()
    expected = com0 + p0 * t + np.array([0, 0, -0.5 * G * t * t])
    np.testing.assert_allclose(com, expected, atol=1e-4 * R)  # float32 dump positions: ~1e-5 R
    assert (frames[-1].xyz[:, 2] > R).all()  # nobody reached the plate or a wall


def test_fix_externals_force_array_adds_nothing_at_step_0(hand_bed, tmp_path, monkeypatch):
    """fix external (pf/callback 1 1000000000) adds its force array to the atoms' forces at step 0;
    LAMMPS leaves that array as allocated and slswf's callback zeroes it. Filled with 1 N before the
    first run (what unset memory may hold), a sphere in mid-air still falls freely: z0 - g t^2 / 2."""
    from slswf.engines.lammps import engine as engine_mod

    register = engine_mod.LammpsEngine._register_callback

    def with_garbage(self):
        register(self)
        self.lmp.numpy.fix_external_get_force("slswf")[:] = 1.0  # 1e8 g on a 50 um PA12 sphere

    monkeypatch.setattr(engine_mod.LammpsEngine, "_register_callback", with_garbage)
    b = hand_bed([[0.5e-3, 0.5e-3, 0.6e-3]], [R])
    summary, model, frames = run_with_velocity(air_scene(cooldown=2e-4), b, [[0.0, 0.0, 0.0]], tmp_path)
    t = frames[-1].time
    assert t > 1e-4
    np.testing.assert_allclose(frames[-1].xyz[0], [0.5e-3, 0.5e-3, 0.6e-3 - 0.5 * G * t * t], atol=1e-4 * R)


def test_bed_at_rest_stays_at_rest(tmp_path):
    s = make_scene(bed={"length": 0.6e-3, "width": 0.6e-3, "thickness": 0.2e-3}, laser={"path": [[0.1e-3, 0.3e-3], [0.5e-3, 0.3e-3]]},
                   effects=effects("mechanics"), numerics={"cooldown": 5e-3, "output_interval": 5e-4})
    summary = case.run(s, tmp_path / "c")
    assert summary["status"] == "ok", summary.get("error")
    frames = read_dump(tmp_path / "c" / "dump.lammpstrj", summary["timestep_s"])
    drift = np.linalg.norm(frames[-1].xyz - frames[0].xyz, axis=1)
    assert drift.max() < 0.05 * R  # rattlers may creep; the packing does not
    assert np.median(drift) < 5e-3 * R  # settled to 0.1 % of sqrt(g r): 5 ms creeps ~0.1 % R


@pytest.fixture(scope="module")
def sintered(tmp_path_factory):
    out = tmp_path_factory.mktemp("sinter") / "c"
    s = make_scene(bed={"length": 1.2e-3, "width": 0.6e-3, "thickness": 0.25e-3},
                   laser={"path": [[1.0e-3, 0.3e-3], [0.2e-3, 0.3e-3]], "radius": 120e-6},
                   effects={**effects("conduction", "laser", "convection", "radiation", "plate", "mechanics", "sintering")},
                   numerics={"cooldown": 1e-3, "output_interval": 2e-4})
    summary = case.run(s, out)
    assert summary["status"] == "ok", summary.get("error")
    return s, out, summary


def test_bonds_and_clusters_match_the_fused_region(sintered):
    s, out, summary = sintered
    sint = summary["sintering"]
    assert sint["bonds"] > 10 and sint["bonded_not_fused"] == 0
    assert sint["largest_cluster"] >= 0.6 * summary["fused"]["particles"]
    assert sint["fused_in_clusters"] > 0.8
    bonds = pd.read_csv(out / "bonds.csv")
    parts = pd.read_csv(out / "particles.csv").set_index("id")
    for col in ("id_i", "id_j"):
        assert (parts.loc[bonds[col], "peak_temperature_K"] >= s.material.sintering_temperature).all()
    assert "figures/fused_region.png" in summary["figures"]


def test_fused_region_figure_draws_every_bond(sintered):
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    from slswf.analysis import Case
    from slswf.report import draw_fused_region

    s, out, summary = sintered
    bonds = pd.read_csv(out / "bonds.csv")
    fig, ax = plt.subplots()
    draw_fused_region(Case(out), ax=ax)
    lines = [c for c in ax.collections if isinstance(c, LineCollection)]
    assert len(lines) == 1 and len(lines[0].get_segments()) == len(bonds)
    assert f"{len(bonds)} bonds in {summary['sintering']['clusters']} clusters" in ax.get_title()
    plt.close(fig)


def test_bonded_particles_stay_together(sintered):
    s, out, summary = sintered
    bonds = pd.read_csv(out / "bonds.csv")
    parts = pd.read_csv(out / "particles.csv").set_index("id")
    xyz = parts[["x_m", "y_m", "z_m"]].to_numpy()
    r = parts["radius_m"].to_numpy()
    i, j = bonds["id_i"].to_numpy() - 1, bonds["id_j"].to_numpy() - 1
    gap = np.linalg.norm(xyz[i] - xyz[j], axis=1) - (r[i] + r[j])
    assert np.abs(gap).max() < 0.02 * R


def test_sintering_and_mechanics_leave_no_trace_when_off():
    from slswf.deck import run_deck
    from slswf.model import Model
    from slswf.stability import choose

    from .test_deck import lattice_bed, small

    on = small(effects=effects("conduction", "mechanics", "sintering"))
    m = Model(on, lattice_bed(on))
    text = run_deck(m, choose(m))
    assert "bond_style      bpm/rotational" in text and "bpm/sphere" in text and "nve/bpm/sphere" in text
    off = small()
    m = Model(off, lattice_bed(off))
    text = run_deck(m, choose(m))
    assert "bond" not in text and "bpm" not in text and "nve" not in text.replace("convection", "")


def test_sintering_on_a_frozen_bed_runs(tmp_path):
    """Sintering without mechanics: the bed stays frozen and the callback conducts, but the bond
    style reads the ghost atoms' velocities, so the deck keeps sending them (without them LAMMPS
    stops: "Bond bpm/rotational requires ghost atoms store velocity")."""
    s = make_scene(bed={"length": 0.4e-3, "width": 0.4e-3, "thickness": 0.2e-3, "particle_radius": 50e-6},
                   laser={"path": [[0.3e-3, 0.2e-3], [0.1e-3, 0.2e-3]], "radius": 100e-6},
                   effects=effects("conduction", "laser", "sintering"))
    b = build_bed(s)
    assert Model(s, b).contacts_in_callback
    summ = case.run(s, tmp_path / "c", bed=b)
    assert summ["status"] == "ok", summ.get("error")
