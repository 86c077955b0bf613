"""Hard cases stay numerically stable: each asserts boundedness and energy balance, not just 'it ran'."""
from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from slswf import bed as bed_mod
from slswf.engines.lammps.pour import build
from slswf import case
from slswf.core.errors import SceneError, StabilityError
from slswf.stability import limits, temperature_bounds

from .conftest import effects, make_scene

R = 50e-6


def finish(scene, tmp_path, bed=None, t0=None, name="case"):
    prep = case.prepare(scene, bed=bed, initial_temperature=t0)
    summary = case.run(scene, tmp_path / name, bed=bed, prepared=prep)
    assert summary["status"] == "ok", summary.get("error")
    ledger = pd.read_csv(tmp_path / name / "ledger.csv")
    parts = pd.read_csv(tmp_path / name / "particles.csv")
    return summary, prep[0], ledger, parts


def assert_bounded(model, ledger, parts):
    lo, hi = temperature_bounds(model)
    assert np.isfinite(parts["peak_temperature_K"]).all()
    assert parts["final_temperature_K"].min() >= lo - 1e-6
    assert parts["peak_temperature_K"].max() <= hi


def test_high_power_density_on_a_small_beam(tmp_path):
    s = make_scene(bed={"length": 0.6e-3, "width": 0.6e-3, "thickness": 0.2e-3},
                   laser={"power": 40.0, "radius": 50e-6, "speed": 1.0, "path": [[0.5e-3, 0.3e-3], [0.1e-3, 0.3e-3]]},
                   numerics={"cooldown": 1e-3})
    summary, model, ledger, parts = finish(s, tmp_path)
    assert_bounded(model, ledger, parts)
    assert summary["peak_temperature_K"] > 1500  # really hard: thousands of kelvin in a few steps
    assert summary["energy"]["balance_error"] < 1e-2


def test_small_particles(tmp_path):
    s = make_scene(bed={"length": 0.25e-3, "width": 0.25e-3, "thickness": 0.06e-3, "particle_radius": 12e-6},
                   laser={"radius": 50e-6, "power": 1.0, "path": [[0.2e-3, 0.125e-3], [0.05e-3, 0.125e-3]]},
                   numerics={"cooldown": 5e-4})
    summary, model, ledger, parts = finish(s, tmp_path)
    assert summary["particles"] > 100
    assert_bounded(model, ledger, parts)
    assert summary["energy"]["balance_error"] < 1e-2
    # the small particles' thermal limit scales with R^2: the same bed at 50 um has a limit
    # (50/12)^2 = 17x longer (exactly: capacity ~ R^3, contact conductance 2 k a ~ R)
    from slswf.model import Model

    k = 50e-6 / 12e-6
    big = bed_mod.from_arrays(model.bed.xyz * k, model.bed.radius * k, model.bed.density, folder=tmp_path / "big")
    scaled = make_scene(bed={"length": 0.25e-3 * k, "width": 0.25e-3 * k, "thickness": 0.06e-3 * k, "particle_radius": 50e-6},
                        laser={"radius": 50e-6 * k, "power": 1.0, "path": [[0.2e-3 * k, 0.125e-3 * k], [0.05e-3 * k, 0.125e-3 * k]]},
                        numerics={"cooldown": 5e-4})

    def conduction_limit(m):
        return next(l.dt_max for l in limits(m) if l.effect == "conduction")

    assert conduction_limit(model) == pytest.approx(conduction_limit(Model(scaled, big)) / k**2, rel=1e-9)
    assert conduction_limit(model) < 30 * summary["timestep_s"]  # and comes within reach of the beam's step


def polydisperse_bed(tmp_path, ratio=10.0):
    """Big spheres on the plate, small ones (radius / ratio) resting in contact on their tops and between."""
    big, small = R, R / ratio
    xyz, rad = [], []
    for i in range(4):
        for j in range(3):
            xyz.append([(i + 0.5) * 2 * big * 0.995, (j + 0.5) * 2 * big * 0.995, big * 0.995])
            rad.append(big)
    for c in list(xyz):
        xyz.append([c[0], c[1], c[2] + big + small * 0.99])
        rad.append(small)
        xyz.append([c[0] + big * 0.995, c[1], c[2] + math.sqrt(max((big + small) ** 2 - (big * 0.995) ** 2, 0)) * 0.999])
        rad.append(small)
    return bed_mod.from_arrays(np.array(xyz), np.array(rad), 1000.0, folder=tmp_path / "bed")


def test_polydisperse_ten_to_one(tmp_path):
    b = polydisperse_bed(tmp_path)
    s = make_scene(bed={"length": 0.4e-3, "width": 0.3e-3, "thickness": 0.15e-3, "particle_radius": 27.5e-6,
                        "radius_distribution": "uniform", "radius_min": 5e-6, "radius_max": 50e-6},
                   laser={"radius": 80e-6, "power": 1.0, "path": [[0.35e-3, 0.15e-3], [0.05e-3, 0.15e-3]]},
                   numerics={"cooldown": 1e-3})
    summary, model, ledger, parts = finish(s, tmp_path, bed=b)
    assert model.bed.radius.max() / model.bed.radius.min() == pytest.approx(10.0)
    assert_bounded(model, ledger, parts)
    assert summary["energy"]["balance_error"] < 1e-2
    # after the beam: cooling, never heating past the hottest particle (maximum principle)
    after = ledger[ledger["time_s"] > s.laser.scan_time + 1e-12]["max_temperature_K"].to_numpy()
    assert np.all(np.diff(after) <= 1e-9)


def conduction_bed(tmp_path):
    s = make_scene(bed={"length": 0.5e-3, "width": 0.5e-3, "thickness": 0.2e-3},
                   laser={"path": [[0.1e-3, 0.25e-3], [0.4e-3, 0.25e-3]]}, effects=effects("conduction", "plate"))
    b = build(s)
    rng = np.random.default_rng(3)
    t0 = np.where(rng.random(b.n) < 0.2, 700.0, 446.15)
    return s, b, t0


def test_step_at_nine_tenths_of_the_limit_cools_monotonically(tmp_path):
    s, b, t0 = conduction_bed(tmp_path)
    prep = case.prepare(s, bed=b, initial_temperature=t0)
    lim = min(l.dt_max for l in prep[1].limits)
    s2 = make_scene(bed=s.bed.model_dump(exclude_none=True), laser={"path": [[0.1e-3, 0.25e-3], [0.4e-3, 0.25e-3]]},
                    effects=effects("conduction", "plate"),
                    numerics={"timestep": 0.9 * lim, "output_interval": 0.9 * lim, "cooldown": 40 * lim})
    summary, model, ledger, parts = finish(s2, tmp_path, bed=b, t0=t0)
    tmax = ledger["max_temperature_K"].to_numpy()
    assert np.all(np.diff(tmax) <= 1e-9)  # hottest never hotter
    assert parts["final_temperature_K"].min() >= 446.15 - 1e-9  # coldest never colder
    assert summary["energy"]["balance_error"] < 1e-9
    assert tmax[-1] < 700.0 - 1.0  # it did cool


def test_step_above_the_limit_is_refused(tmp_path):
    s, b, t0 = conduction_bed(tmp_path)
    lim = min(l.dt_max for l in case.prepare(s, bed=b)[1].limits)
    s2 = make_scene(bed=s.bed.model_dump(exclude_none=True), laser={"path": [[0.1e-3, 0.25e-3], [0.4e-3, 0.25e-3]]},
                    effects=effects("conduction", "plate"), numerics={"timestep": 1.1 * lim})
    with pytest.raises(StabilityError, match=r"above the stable limit of effect 'conduction(\+plate)?'") as err:
        case.prepare(s2, bed=b)
    assert f"{1.1 * lim:.3g} s" in str(err.value) and f"{lim:.3g} s" in str(err.value)


def test_t4_radiation_from_very_hot_particles(hand_bed, tmp_path):
    b = hand_bed([[0.15e-3, 0.15e-3, 0.1e-3], [0.3e-3, 0.15e-3, 0.1e-3]], [R, 20e-6])
    s = make_scene(bed={"length": 0.4e-3, "width": 0.3e-3, "thickness": 0.2e-3},
                   laser={"path": [[0.1e-3, 0.15e-3], [0.3e-3, 0.15e-3]]}, effects=effects("radiation"),
                   material={"emissivity": 1.0}, environment={"chamber_temperature": 300.0}, numerics={"cooldown": 0.5})
    summary, model, ledger, parts = finish(s, tmp_path, bed=b, t0=[3000.0, 3000.0])
    assert parts["final_temperature_K"].min() > 300.0  # approached from above, never undershot
    assert np.all(np.diff(ledger["max_temperature_K"]) <= 1e-9)
    assert ledger["max_temperature_K"].iloc[-1] < 1500
    assert summary["energy"]["balance_error"] < 1e-2


def test_hot_plate(tmp_path):
    s = make_scene(bed={"length": 0.5e-3, "width": 0.5e-3, "thickness": 0.2e-3},
                   laser={"path": [[0.1e-3, 0.25e-3], [0.4e-3, 0.25e-3]]}, effects=effects("conduction", "plate"),
                   environment={"plate_temperature": 700.0}, numerics={"cooldown": 0.5, "output_interval": 0.01})
    summary, model, ledger, parts = finish(s, tmp_path)
    assert parts["peak_temperature_K"].max() <= 700.0 + 1e-9
    assert summary["energy"]["plate_J"] < 0  # heat flows in from the plate
    assert ledger["mean_temperature_K"].is_monotonic_increasing
    assert summary["energy"]["balance_error"] < 1e-6


def test_beam_that_leaves_the_bed(tmp_path):
    s = make_scene(bed={"length": 0.6e-3, "width": 0.6e-3, "thickness": 0.3e-3},
                   laser={"radius": 100e-6, "path": [[0.3e-3, 0.3e-3], [0.6e-3, 0.3e-3], [0.6e-3, 0.0]]},
                   effects=effects("laser", "conduction"), numerics={"cooldown": 0.0})
    summary, model, ledger, parts = finish(s, tmp_path)
    e = summary["energy"]
    full = s.material.absorptivity * s.laser.power * s.laser.scan_time
    assert 0.2 * full < e["laser_absorbed_J"] < 0.9 * full  # half the beam hangs over the edge for most of the path
    assert e["balance_error"] < 1e-3
    assert_bounded(model, ledger, parts)


def test_beam_faster_than_one_radius_per_step(tmp_path):
    base = dict(bed={"length": 0.8e-3, "width": 0.6e-3, "thickness": 0.3e-3},
                laser={"radius": 100e-6, "speed": 10.0, "path": [[0.6e-3, 0.3e-3], [0.2e-3, 0.3e-3]]}, effects=effects("laser"))
    with pytest.raises(StabilityError, match="laser"):
        case.prepare(make_scene(**base, numerics={"timestep": 2e-5}))  # 2 r_l per step
    s = make_scene(**base, numerics={"cooldown": 0.0})
    summary, model, ledger, parts = finish(s, tmp_path)
    assert summary["timestep_s"] * s.laser.speed <= 0.5 * s.laser.radius
    assert summary["energy"]["laser_absorbed_J"] == pytest.approx(s.material.absorptivity * s.laser.power * s.laser.scan_time, rel=0.03)


def test_single_particle_all_effects(hand_bed, tmp_path):
    b = hand_bed([[0.3e-3, 0.3e-3, R * 0.99]], [R])
    s = make_scene(bed={"length": 0.6e-3, "width": 0.6e-3, "thickness": 0.15e-3},
                   laser={"radius": 100e-6, "path": [[0.5e-3, 0.3e-3], [0.1e-3, 0.3e-3]]}, numerics={"cooldown": 1e-3})
    summary, model, ledger, parts = finish(s, tmp_path, bed=b)
    assert summary["particles"] == 1 and summary["fused"]["particles"] == 1
    assert_bounded(model, ledger, parts)
    assert summary["energy"]["balance_error"] < 1e-2


def test_beam_over_an_empty_region(hand_bed, tmp_path):
    """Particles only in the left half; the beam scans the right half: nothing absorbs, nothing breaks."""
    xyz = [[(i + 0.5) * 2 * R, (j + 0.5) * 2 * R, R * 0.99] for i in range(3) for j in range(6)]
    b = hand_bed(xyz, [R] * len(xyz))
    s = make_scene(bed={"length": 1.2e-3, "width": 0.6e-3, "thickness": 0.15e-3},
                   laser={"radius": 50e-6, "path": [[1.1e-3, 0.3e-3], [0.9e-3, 0.3e-3]]}, numerics={"cooldown": 1e-3})
    summary, model, ledger, parts = finish(s, tmp_path, bed=b)
    e = summary["energy"]
    assert e["laser_absorbed_J"] < 1e-9 * s.laser.power * s.laser.scan_time
    assert e["laser_transmitted_J"] == pytest.approx(s.laser.power * s.laser.scan_time, rel=1e-6)
    assert summary["fused"]["particles"] == 0 and summary["peak_temperature_K"] == pytest.approx(s.bed.temperature)


def test_empty_bed_is_refused(tmp_path):
    with pytest.raises(SceneError):
        make_scene(bed={"length": 0.6e-3, "width": 0.6e-3, "thickness": 80e-6, "particle_radius": 50e-6})


# --- property-based: the maximum principle and energy conservation on small random beds -----------

@st.composite
def random_chain(draw):
    n = draw(st.integers(min_value=2, max_value=8))
    radii = draw(st.lists(st.floats(min_value=15e-6, max_value=50e-6), min_size=n, max_size=n))
    temps = draw(st.lists(st.floats(min_value=300.0, max_value=900.0), min_size=n, max_size=n))
    overlap = draw(st.floats(min_value=1e-3, max_value=5e-2))  # fraction of the smaller radius
    xyz, x = [], 60e-6
    for i, r in enumerate(radii):
        if i:
            x += radii[i - 1] + r - overlap * min(r, radii[i - 1])
        xyz.append([x, 0.2e-3, 0.1e-3])
    return np.array(xyz), np.array(radii), np.array(temps)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(random_chain())
def test_property_max_principle_and_energy(tmp_path_factory, chain):
    xyz, radii, temps = chain
    folder = tmp_path_factory.mktemp("chain")
    b = bed_mod.from_arrays(xyz, radii, 1000.0, folder=folder / "bed")
    length = float(xyz[-1, 0] + radii[-1] + 60e-6)
    sizes = {"radius_distribution": "uniform", "radius_min": float(radii.min()), "radius_max": float(radii.max())} \
        if radii.min() < radii.max() else {}
    s = make_scene(bed={"length": length, "width": 0.4e-3, "thickness": 0.2e-3, "particle_radius": float(np.clip(radii.mean(), radii.min(), radii.max())),
                        **sizes},
                   laser={"path": [[length / 4, 0.2e-3], [length / 2, 0.2e-3]]}, effects=effects("conduction"),
                   numerics={"cooldown": 2e-3, "output_interval": 2e-4})
    model, ts = case.prepare(s, bed=b, initial_temperature=temps)
    summary = case.run(s, folder / "case", bed=b, prepared=(model, ts))
    assert summary["status"] == "ok", summary["error"]
    parts = pd.read_csv(folder / "case" / "particles.csv")
    final = parts["final_temperature_K"].to_numpy()
    tol = 1e-9 + 5e-10 * float(np.abs(temps).max())  # particles.csv holds 10 significant digits (%.10g)
    assert final.min() >= temps.min() - tol and final.max() <= temps.max() + tol
    C = model.capacity
    assert float(C @ final) == pytest.approx(float(C @ temps), rel=1e-12)
