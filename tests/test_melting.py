"""The melting effect (latent heat by an enthalpy model) against exact answers. The enthalpy curve
is written out again here, from its definition, so that the tests do not check the code with
itself: h(T) piecewise linear with slopes c_s, c_s + L/(T_end - T_on), c_l."""
from __future__ import annotations


import numpy as np
import pandas as pd
import pytest

from slswf import bed as bed_mod
from slswf import case
from slswf.effects import REGISTRY, StepState
from slswf.effects.laser import LaserSource
from slswf.model import Model
from slswf.stability import context, min_capacity

from .conftest import effects, make_scene, rerun_on_two_ranks

R = 50e-6
CS, CL, L, TON, TEND = 1700.0, 2040.0, 112e3, 448.15, 460.15  # the PA12 preset
RHO = 1000.0  # the built-in scene's density


def h_of(T):
    T = np.asarray(T, float)
    c_mid = CS + L / (TEND - TON)
    return np.where(T <= TON, CS * (T - TON), np.where(T < TEND, c_mid * (T - TON), CS * (TEND - TON) + L + CL * (T - TEND)))


def T_of(h):
    h = np.asarray(h, float)
    c_mid = CS + L / (TEND - TON)
    h_end = CS * (TEND - TON) + L
    return np.where(h <= 0, TON + h / CS, np.where(h < h_end, TON + h / c_mid, TEND + (h - h_end) / CL))


def melt_scene(*on, **tables):
    return make_scene(bed={"length": 0.6e-3, "width": 0.4e-3, "thickness": 0.2e-3, **tables.pop("bed", {})},
                      laser={"path": [[0.1e-3, 0.2e-3], [0.5e-3, 0.2e-3]], **tables.pop("laser", {})},
                      effects=effects("melting", *on), **tables)


def run(scene, bed, tmp_path, t0=None, name="case"):
    prepared = case.prepare(scene, bed=bed, initial_temperature=t0)
    summary = case.run(scene, tmp_path / name, bed=bed, prepared=prepared)
    assert summary["status"] == "ok", summary.get("error")
    return summary, prepared[0], pd.read_csv(tmp_path / name / "ledger.csv"), pd.read_csv(tmp_path / name / "particles.csv")


# --- without LAMMPS: the storage model, its capacity, its fusion temperature ---------------------

def test_melting_storage_follows_the_enthalpy_curve_under_a_constant_input():
    """One particle, a constant heat input: T(t) is piecewise linear with three slopes Q/(m c);
    each step's energy is exactly the enthalpy change, and a step that crosses the whole range
    lands on the curve (no overshoot)."""
    s = melt_scene()
    b = bed_mod.from_arrays(np.array([[0.3e-3, 0.2e-3, 0.1e-3]]), np.array([R]), RHO)
    m = Model(s, b, initial_temperature=[430.0])
    e = REGISTRY["melting"]
    store = e.storage(m)
    mass = b.mass[0]
    h = store.initial(np.array([0]), np.array([430.0]))
    props = {"enthalpy": h["enthalpy"].copy()}
    T, Q, dt = np.array([430.0]), 3e-3, 1e-4  # W, s
    times, temps = [0.0], [430.0]
    for k in range(400):
        st = StepState(rows=np.array([0]), temperature=T, heatflow=np.array([Q]), t=k * dt, t_mid=(k + 0.5) * dt, dt=dt, props=props)
        store.step(st)
        T = T + dt * st.heatflow / (mass * CS)  # what fix heat/flow does with the rewritten heat flow
        times.append((k + 1) * dt)
        temps.append(float(T[0]))
    t, T_sim = np.array(times), np.array(temps)
    exact = T_of(h_of(430.0) + Q * t / mass)
    np.testing.assert_allclose(T_sim, exact, rtol=1e-12, atol=1e-9)
    assert T_sim[-1] > TEND + 5  # crossed the range
    slopes = np.diff(T_sim) / dt
    below, inside, above = slopes[T_sim[1:] < TON - 1e-9], slopes[(T_sim[:-1] > TON + 1e-9) & (T_sim[1:] < TEND - 1e-9)], slopes[T_sim[:-1] > TEND + 1e-9]
    np.testing.assert_allclose(below, Q / (mass * CS), rtol=1e-9)
    np.testing.assert_allclose(inside, Q / (mass * (CS + L / (TEND - TON))), rtol=1e-9)  # the plateau-like middle
    np.testing.assert_allclose(above, Q / (mass * CL), rtol=1e-9)
    assert mass * (props["enthalpy"][0] - h_of(430.0)) == pytest.approx(Q * t[-1], rel=1e-12)
    # one step from below the onset to above the end
    props = {"enthalpy": h_of(np.array([440.0]))}
    big = mass * (h_of(480.0) - h_of(440.0)) / dt
    st = StepState(rows=np.array([0]), temperature=np.array([440.0]), heatflow=np.array([big]), t=0.0, t_mid=dt / 2, dt=dt, props=props)
    store.step(st)
    assert 440.0 + dt * st.heatflow[0] / (mass * CS) == pytest.approx(480.0, abs=1e-9)


def test_melting_capacity_limits_and_fusion_temperature():
    s = melt_scene("conduction", material={"fused_melt_fraction": 0.5, "specific_heat_liquid": 1500.0})
    d = 2 * R - 1e-6
    b = bed_mod.from_arrays(np.array([[0.2e-3, 0.2e-3, 0.1e-3], [0.2e-3 + d, 0.2e-3, 0.1e-3]]), np.array([R, R]), RHO)
    m = Model(s, b)
    e = REGISTRY["melting"]
    np.testing.assert_allclose(e.capacity(m), b.mass * 1500.0)  # the liquid's c_p is the smaller here
    np.testing.assert_allclose(min_capacity(m), b.mass * 1500.0)
    H = m.contact_conductance[0]
    lim = [l for l in REGISTRY["conduction"].limits(m, context(m))][0]
    assert lim.dt_max == pytest.approx(b.mass[0] * 1500.0 / H, rel=1e-12)  # limits use the smallest capacity
    assert e.fusion_temperature(s) == pytest.approx(TON + 0.5 * (TEND - TON))
    assert e.ledger_term is None and e.law(m) is None  # it stores heat, it adds none


def test_melting_range_must_have_a_width():
    from slswf.core.errors import SceneError

    with pytest.raises(SceneError, match="material.melting_end"):
        melt_scene(material={"melting_end": TON})
    make_scene(material={"melting_end": TON})  # not checked when melting is off


# --- with LAMMPS --------------------------------------------------------------------------------

def test_melting_one_particle_heated_through_the_range_and_cooled_back(hand_bed, tmp_path):
    """Laser, then strong convection to a cold chamber: at every output the temperature is the
    enthalpy curve's at h0 + (absorbed - lost)/m, to 1e-9; the melt fraction rises to 1 and falls
    back (the latent heat is released again)."""
    r = 20e-6
    b = hand_bed([[0.8e-3, 0.2e-3, 30e-6]], [r])
    s = make_scene(bed={"length": 1.6e-3, "width": 0.4e-3, "thickness": 0.1e-3, "particle_radius": r},
                   laser={"path": [[0.1e-3, 0.2e-3], [1.5e-3, 0.2e-3]], "radius": 150e-6, "speed": 0.5, "power": 2.0},
                   effects=effects("laser", "convection", "melting"),
                   environment={"convection_coefficient": 2e4, "chamber_temperature": 400.0},
                   numerics={"cooldown": 0.08, "output_interval": 1e-4})
    summary, model, ledger, parts = run(s, b, tmp_path)
    mass = b.mass[0]
    h = h_of(446.15) + (ledger["laser_absorbed_J"] - ledger["convection_J"]).to_numpy() / mass
    np.testing.assert_allclose(ledger["mean_temperature_K"], T_of(h), rtol=1e-9)
    T = ledger["mean_temperature_K"].to_numpy()
    assert T.max() > TEND + 10 and T[-1] < TON - 10  # melted completely, then solidified completely
    assert parts["peak_melt_fraction"].iloc[0] == 1.0
    assert summary["melt"] == {"fully_molten_particles": 1, "partly_molten_particles": 0, "max_melt_fraction": 1.0}
    assert summary["energy"]["latent_J"] == pytest.approx(0.0, abs=1e-15)  # all released again
    assert summary["energy"]["stored_J"] == pytest.approx(mass * (h[-1] - h_of(446.15)), rel=1e-9)
    assert summary["energy"]["balance_error"] < 1e-9
    assert summary["fused"]["particles"] == 1
    ts = pd.read_csv(tmp_path / "case" / "timeseries.csv")
    assert ts["molten_particles"].max() == 1 and ts["molten_particles"].iloc[-1] == 0


def test_melting_two_spheres_relax_to_the_enthalpy_weighted_equilibrium(hand_bed, tmp_path):
    b = hand_bed([[0.2e-3, 0.2e-3, 0.1e-3], [0.2e-3 + 2 * R - 1e-6, 0.2e-3, 0.1e-3]], [R, R])
    s = melt_scene("conduction", numerics={"cooldown": 8.0, "output_interval": 0.5})
    summary, model, ledger, parts = run(s, b, tmp_path, t0=[480.0, 400.0])
    T_eq = float(T_of((h_of(480.0) + h_of(400.0)) / 2))
    assert TON < T_eq < TEND  # the equilibrium is partly molten
    np.testing.assert_allclose(parts["final_temperature_K"], [T_eq, T_eq], atol=1e-6)
    assert summary["energy"]["stored_J"] == pytest.approx(0.0, abs=1e-12 * b.mass[0] * 1e5)  # enthalpy conserved
    f = (T_eq - TON) / (TEND - TON)
    assert summary["energy"]["latent_J"] == pytest.approx(2 * b.mass[0] * L * f, rel=1e-6)
    assert summary["melt"]["fully_molten_particles"] == 1  # the hot one started molten


def test_melting_adiabatic_pass_each_enthalpy_is_what_it_absorbed(tmp_path):
    """Laser only on a settled bed: every particle's final temperature is the curve's at h0 + E_i/m_i,
    E_i its absorbed energy summed step by step from the beam's law."""
    s = make_scene(bed={"length": 0.8e-3, "width": 0.6e-3, "thickness": 0.2e-3},
                   laser={"path": [[0.65e-3, 0.3e-3], [0.15e-3, 0.3e-3]], "radius": 100e-6, "power": 3.0},
                   effects=effects("laser", "melting"), numerics={"cooldown": 2e-4})
    summary, model, ledger, parts = run(s, None, tmp_path)
    src = LaserSource(model)
    dt, steps = summary["timestep_s"], summary["steps"]
    E = sum(src.absorbed(k * dt, k * dt + dt, (k + 0.5) * dt) for k in range(steps)) * dt
    expected = T_of(h_of(446.15) + E / model.bed.mass)
    np.testing.assert_allclose(parts["final_temperature_K"], expected, rtol=1e-9)
    assert summary["melt"]["fully_molten_particles"] > 0 and summary["melt"]["partly_molten_particles"] > 0
    assert summary["energy"]["balance_error"] < 1e-9


def test_melting_lowers_the_peak_and_fuses_only_molten_particles(tmp_path):
    base = dict(bed={"length": 1.0e-3, "width": 0.6e-3, "thickness": 0.25e-3},
                laser={"path": [[0.85e-3, 0.3e-3], [0.15e-3, 0.3e-3]], "radius": 100e-6}, numerics={"cooldown": 1e-3})
    plain = make_scene(**base)
    melt = make_scene(**base, effects={**{n: e.default for n, e in REGISTRY.items()}, "melting": True})
    a, *_ = run(plain, None, tmp_path, name="plain")
    b, model, ledger, parts = run(melt, None, tmp_path, name="melt")
    assert b["peak_temperature_K"] < a["peak_temperature_K"] - 20  # latent heat takes the top off the peak
    assert b["fused"]["particles"] < a["fused"]["particles"]
    fused = parts["time_fused_s"].notna()
    assert (parts.loc[fused, "peak_melt_fraction"] >= 1.0).all() and (parts.loc[~fused, "peak_melt_fraction"] < 1.0).all()
    assert b["energy"]["balance_error"] < 1e-9


def test_melting_two_ranks_give_the_result_of_one(tmp_path):
    """The storage model reads each atom's whole heat flow: with pair newton off, on 2 MPI ranks too."""
    s = make_scene(bed={"length": 1.0e-3, "width": 0.6e-3, "thickness": 0.25e-3},
                   laser={"path": [[0.85e-3, 0.3e-3], [0.15e-3, 0.3e-3]], "radius": 100e-6}, numerics={"cooldown": 1e-3},
                   effects={**{n: e.default for n, e in REGISTRY.items()}, "melting": True})
    one = case.run(s, tmp_path / "one")
    assert one["status"] == "ok", one.get("error")
    two = tmp_path / "two"
    b = rerun_on_two_ranks(tmp_path / "one", two)
    assert b["ranks"] == 2 and b["status"] == "ok"
    ta, tb = pd.read_csv(tmp_path / "one" / "particles.csv"), pd.read_csv(two / "particles.csv")
    assert (tb["final_temperature_K"] - ta["final_temperature_K"]).abs().max() < 1e-9 * ta["final_temperature_K"].max()
    assert b["melt"] == one["melt"] and b["fused"]["particles"] == one["fused"]["particles"]
    assert b["energy"]["balance_error"] < 1e-9


def test_melting_is_refused_by_engines_that_cannot_run_it():
    from slswf.core.errors import SceneError
    from slswf.engines import ENGINES, refuse_unsupported

    s = melt_scene()
    for name in ("reference", "liggghts"):
        with pytest.raises(SceneError, match="effects.melting"):
            refuse_unsupported(ENGINES[name], s)


def test_melting_hard_case_high_power_on_a_small_beam(tmp_path):
    """40 W on a 50 um beam: the beam melts through in a step or two; temperatures stay finite and
    within the guards, and the ledger closes exactly (the enthalpy is the state)."""
    s = make_scene(bed={"length": 0.6e-3, "width": 0.6e-3, "thickness": 0.2e-3},
                   laser={"power": 40.0, "radius": 50e-6, "speed": 1.0, "path": [[0.5e-3, 0.3e-3], [0.1e-3, 0.3e-3]]},
                   effects={**{n: e.default for n, e in REGISTRY.items()}, "melting": True}, numerics={"cooldown": 1e-3})
    summary, model, ledger, parts = run(s, None, tmp_path)
    assert np.isfinite(parts["peak_temperature_K"]).all() and summary["peak_temperature_K"] > 1000
    assert parts["final_temperature_K"].min() >= 446.15 - 1e-6
    assert summary["energy"]["balance_error"] < 1e-9
    assert summary["melt"]["fully_molten_particles"] > 0 and summary["degraded_particles"] > 0
    assert any("degradation temperature" in w for w in summary["warnings"])


def test_melting_time_step_ladder(tmp_path):
    """`slswf converge` on a melting scene: the peak converges as the step shrinks (the ladder a user
    runs to see what accuracy costs)."""
    from click.testing import CliRunner

    from slswf.cli import main

    res = CliRunner().invoke(main, ["converge", "--quiet", "--out", str(tmp_path), "--set", "effects.melting=true",
                                    "--set", "bed.length=0.8e-3", "--set", "bed.width=0.5e-3", "--set", "bed.thickness=0.2e-3",
                                    "--set", "laser.radius=100e-6", "--set", "laser.path=[[0.7e-3, 0.25e-3], [0.1e-3, 0.25e-3]]",
                                    "--set", "numerics.cooldown=3e-4", "--set", "laser.speed=1.0"])
    assert res.exit_code == 0, res.output + res.stderr
    t = pd.read_csv(tmp_path / "converge.csv")
    err = t["error_peak"].to_numpy()[:-1]
    assert err[0] > 0 and err[-1] < err[0] / 4  # 0.9 -> 0.125 x the limit: the error shrinks with the step
