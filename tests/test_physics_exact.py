"""Physics against exact answers (docs/physics.md, "Verification"), on tiny hand-made or settled (deposited or poured) beds."""
from __future__ import annotations

import math
import re

import numpy as np
import pandas as pd
import pytest
from scipy.optimize import brentq

from slswf import case
from slswf.casefolder import read_summary
from slswf.core.constants import SIGMA_SB

from .conftest import effects, make_scene, sphere_capacity

R = 50e-6
SMALL_PATH = [[0.1e-3, 0.2e-3], [0.4e-3, 0.2e-3]]


def tiny_scene(effect_names, *, numerics=None, material=None, environment=None, bed=None, laser=None):
    return make_scene(
        bed={"length": 0.5e-3, "width": 0.4e-3, "thickness": 0.2e-3, **(bed or {})},
        laser={"path": SMALL_PATH, **(laser or {})},
        effects=effects(*effect_names),
        numerics={"output_interval": 1e-3, **(numerics or {})},
        material=material or {}, environment=environment or {},
    )


def run(scene, bed, tmp_path, t0=None):
    prepared = case.prepare(scene, bed=bed, initial_temperature=t0)
    summary = case.run(scene, tmp_path / "case", bed=bed, prepared=prepared)
    assert summary["status"] == "ok", summary.get("error")
    return summary, prepared[0], pd.read_csv(tmp_path / "case" / "ledger.csv"), pd.read_csv(tmp_path / "case" / "particles.csv")


def test_two_sphere_relaxation(hand_bed, tmp_path):
    delta = 1e-6
    bed = hand_bed([[0.2e-3, 0.2e-3, 0.1e-3], [0.2e-3 + 2 * R - delta, 0.2e-3, 0.1e-3]], [R, R])
    s = tiny_scene(["conduction"], numerics={"timestep": 1e-5, "cooldown": 0.04})
    summary, model, ledger, parts = run(s, bed, tmp_path, t0=[500.0, 400.0])
    C = sphere_capacity(R)
    # the conductance mapping: mean contact radius chi R, so H = 2 k_s chi R for two equal spheres
    H = 2 * s.material.conductivity * s.material.contact_radius_ratio * R
    assert model.contact_conductance[0] == pytest.approx(H, rel=1e-12)
    t = summary["simulated_time_s"]
    final = parts["final_temperature_K"].to_numpy()
    expected_dT = 100.0 * math.exp(-H * (2 / C) * t)
    assert final[0] - final[1] == pytest.approx(expected_dT, rel=2e-4)
    assert C * final.sum() == pytest.approx(C * 900.0, rel=1e-12)  # C1 T1 + C2 T2 conserved
    assert summary["energy"]["balance_error"] < 1e-9 or abs(summary["energy"]["stored_J"]) < 1e-15


def test_lumped_convection(hand_bed, tmp_path):
    bed = hand_bed([[0.25e-3, 0.2e-3, 0.1e-3]], [R])
    h = 2000.0
    s = tiny_scene(["convection"], numerics={"timestep": 1e-5, "cooldown": 0.05},
                   environment={"convection_coefficient": h, "chamber_temperature": 400.0})
    summary, model, ledger, parts = run(s, bed, tmp_path, t0=[600.0])
    area = model.exposed_area[0]
    assert area == pytest.approx(math.pi * R**2, rel=0.015)  # the ray-cast disc
    C = sphere_capacity(R)
    t = ledger["time_s"].to_numpy()
    exact = 400.0 + 200.0 * np.exp(-h * area * t / C)
    np.testing.assert_allclose(ledger["mean_temperature_K"], exact, rtol=2e-5)
    assert summary["energy"]["convection_J"] == pytest.approx(C * (600.0 - ledger["mean_temperature_K"].iloc[-1]), rel=1e-9)


def test_lumped_radiation(hand_bed, tmp_path):
    bed = hand_bed([[0.25e-3, 0.2e-3, 0.1e-3]], [R])
    ts_, t0 = 300.0, 1200.0
    s = tiny_scene(["radiation"], numerics={"timestep": 1e-4, "cooldown": 0.2, "output_interval": 1e-2},
                   material={"emissivity": 1.0}, environment={"chamber_temperature": ts_})
    summary, model, ledger, parts = run(s, bed, tmp_path, t0=[t0])
    area = model.exposed_area[0]
    C = sphere_capacity(R)

    def t_of(T):
        # exact time to cool from t0 to T under C dT/dt = -eps sigma A (T^4 - Ts^4), eps = 1.
        # (the prefactor C/(4 eps sigma A Ts^3) sometimes quoted is half the right one: integrating
        # 1/(T^4 - s^4) = [1/(T^2 - s^2) - 1/(T^2 + s^2)]/(2 s^2) gives C/(2 eps sigma A Ts^3))
        f = lambda x: 0.5 * math.log(abs((ts_ + x) / (ts_ - x))) + math.atan(x / ts_)
        return C / (2 * SIGMA_SB * area * ts_**3) * (f(T) - f(t0))

    t_end = summary["simulated_time_s"]
    T_exact = brentq(lambda T: t_of(T) - t_end, ts_ + 1e-6, t0)
    T_sim = ledger["mean_temperature_K"].iloc[-1]
    assert (t0 - T_sim) == pytest.approx(t0 - T_exact, rel=1e-3)
    assert T_sim < t0 - 100  # it really cooled


def test_plate_conduction_single_particle(hand_bed, tmp_path):
    dw = 0.5e-6
    bed = hand_bed([[0.25e-3, 0.2e-3, R - dw]], [R])
    s = tiny_scene(["plate"], numerics={"timestep": 1e-5, "cooldown": 0.05}, environment={"plate_temperature": 400.0})
    summary, model, ledger, parts = run(s, bed, tmp_path, t0=[500.0])
    G = 2 * s.material.conductivity * s.material.contact_radius_ratio * R
    assert model.plate_conductance[0] == pytest.approx(G, rel=1e-12)
    C = sphere_capacity(R)
    t = ledger["time_s"].to_numpy()
    np.testing.assert_allclose(ledger["mean_temperature_K"], 400.0 + 100.0 * np.exp(-G * t / C), rtol=1e-4)
    # the ledger's plate term is computed by slswf; LAMMPS applies the wall: they must agree
    assert summary["energy"]["balance_error"] < 1e-9


def test_adiabatic_single_pass_peak(hand_bed, tmp_path):
    r, w, v, P = 20e-6, 150e-6, 0.5, 2.0
    bed = hand_bed([[0.8e-3, 0.2e-3, 30e-6]], [r])
    s = make_scene(bed={"length": 1.6e-3, "width": 0.4e-3, "thickness": 0.1e-3, "particle_radius": r},
                   laser={"path": [[0.1e-3, 0.2e-3], [1.5e-3, 0.2e-3]], "radius": w, "speed": v, "power": P},
                   effects=effects("laser"), numerics={"cooldown": 0.0})
    summary, model, ledger, parts = run(s, bed, tmp_path)
    A, C = s.material.absorptivity, sphere_capacity(r, s.material.density, s.material.specific_heat)
    dT_formula = A * P * math.pi * r**2 * math.sqrt(2 / math.pi) / (w * v * C)  # docs/physics.md
    peak = summary["peak_temperature_K"] - s.bed.temperature
    assert peak == pytest.approx(dT_formula, rel=0.02)
    # exact for what the code integrates: the Gaussian line integral over each lit pixel
    own = model.owner
    yc = (np.arange(own.shape[1]) + 0.5) * model.grid.h - 0.2e-3
    weight = (np.exp(-2 * yc**2 / w**2)[None, :] * (own == 0)).sum() * model.grid.h**2
    dT_pixels = A * P * math.sqrt(2 / math.pi) / (w * v * C) * weight
    assert peak == pytest.approx(dT_pixels, rel=1e-5)


def test_laser_energy_on_a_settled_bed(tmp_path):
    """A beam wholly over the bed deposits absorptivity x power per second, whatever the particle size."""
    s = make_scene(bed={"length": 1.0e-3, "width": 1.0e-3, "thickness": 0.4e-3},
                   laser={"path": [[0.45e-3, 0.5e-3], [0.55e-3, 0.5e-3]], "radius": 120e-6, "speed": 0.1},
                   effects=effects("laser"), numerics={"cooldown": 0.0})
    summary, model, ledger, parts = run(s, None, tmp_path)
    expected = s.material.absorptivity * s.laser.power * s.laser.scan_time
    assert summary["energy"]["laser_absorbed_J"] == pytest.approx(expected, rel=0.01)
    assert summary["energy"]["balance_error"] < 1e-3
    # what the particles do not absorb went through gaps to the plate: the two add up to the beam
    e = summary["energy"]
    assert e["laser_absorbed_J"] / s.material.absorptivity + e["laser_transmitted_J"] == pytest.approx(s.laser.power * s.laser.scan_time, rel=1e-6)


@pytest.mark.parametrize("radius,thickness", [(50e-6, 0.4e-3), (30e-6, 0.25e-3)])
def test_laser_energy_independent_of_particle_size(tmp_path, radius, thickness):
    """Beds thick enough (8 radii) that no vertical ray reaches the plate."""
    s = make_scene(bed={"length": 0.8e-3, "width": 0.8e-3, "thickness": thickness, "particle_radius": radius},
                   laser={"path": [[0.38e-3, 0.4e-3], [0.42e-3, 0.4e-3]], "radius": 100e-6, "speed": 0.1},
                   effects=effects("laser"), numerics={"cooldown": 0.0})
    summary, *_ = run(s, None, tmp_path)
    expected = s.material.absorptivity * s.laser.power * s.laser.scan_time
    assert summary["energy"]["laser_absorbed_J"] == pytest.approx(expected, rel=0.01)


def test_energy_ledger_closes_with_all_effects(tmp_path):
    s = make_scene(bed={"length": 1.0e-3, "width": 0.6e-3, "thickness": 0.2e-3},
                   laser={"path": [[0.8e-3, 0.3e-3], [0.2e-3, 0.3e-3]], "radius": 100e-6},
                   environment={"convection_coefficient": 50.0, "plate_temperature": 420.0}, numerics={"cooldown": 2e-3})
    summary, model, ledger, parts = run(s, None, tmp_path)
    e = summary["energy"]
    assert e["laser_absorbed_J"] > 0 and e["convection_J"] > 0 and e["radiation_J"] > 0
    assert e["balance_error"] < 1e-2


def test_fused_counts_peaks_between_dumps(hand_bed, tmp_path):
    """'Fused' = reached T_s at any step, not only at a dump: a particle heated by the beam and quenched
    by strong convection between two dumps is fused though no dump shows it hot."""
    r = 20e-6
    bed = hand_bed([[0.8e-3, 0.2e-3, 30e-6]], [r])
    s = make_scene(bed={"length": 1.6e-3, "width": 0.4e-3, "thickness": 0.1e-3, "particle_radius": r},
                   laser={"path": [[0.1e-3, 0.2e-3], [1.5e-3, 0.2e-3]], "radius": 150e-6, "speed": 0.5, "power": 2.0},
                   effects=effects("laser", "convection"), environment={"convection_coefficient": 2e4},
                   numerics={"cooldown": 0.03, "output_interval": 0.03, "timestep": 5e-5})
    summary, model, ledger, parts = run(s, bed, tmp_path)
    assert (ledger["max_temperature_K"] < s.material.sintering_temperature).all()  # no dump sees it
    assert summary["peak_temperature_K"] > s.material.sintering_temperature
    assert summary["fused"]["particles"] == 1
    assert summary["fused"]["area_m2"] == pytest.approx(math.pi * r**2, rel=0.05)


def test_guard_stops_an_unstable_run(hand_bed, tmp_path):
    """LAMMPS accepts any step; our guard stops a run that breaks the maximum principle."""
    from slswf.stability import Timestep

    bed = hand_bed([[0.2e-3, 0.2e-3, 0.1e-3], [0.2e-3 + 2 * R - 1e-6, 0.2e-3, 0.1e-3]], [R, R])
    s = tiny_scene(["conduction"], numerics={"cooldown": 1.0})
    model, ts = case.prepare(s, bed=bed, initial_temperature=[500.0, 400.0])
    C, H = sphere_capacity(R), model.contact_conductance[0]
    dt = 1.5 * C / H  # 2 H dt / C = 3: the difference flips and grows 2x per step
    bad = Timestep(dt=dt, steps_per_output=10, steps=100, limits=ts.limits, binding=ts.binding)
    summary = case.run(s, tmp_path / "case", bed=bed, prepared=(model, bad))
    assert summary["status"] == "failed"
    assert "below the coldest boundary" in summary["error"] or "above" in summary["error"]
    assert read_summary(tmp_path / "case")["status"] == "failed"
    # the callback stopped LAMMPS within the first output segment of 10 steps, right after the step
    # it flagged, instead of letting the run go on to overflow
    loops = re.findall(r"Loop time of \S+ on \d+ procs for (\d+) steps", (tmp_path / "case" / "log.lammps").read_text())
    assert len(loops) == 1 and int(loops[0]) < 10, loops


@pytest.mark.parametrize("engine", ["lammps", "reference"])
def test_beam_switching_is_exact_for_steps_that_do_not_divide_the_scan(tmp_path, engine):
    """The first and last step count only their overlap with the scan: the beam delivers P t_scan
    (absorbed / A + transmitted) to 1e-9 whatever the step, and the particles absorb A P t_scan to
    1e-3 where the beam stays over the bed."""
    from slswf.engines.lammps.pour import build

    # five diameters thick: no line of sight to the plate under this path (on a bed of four, the bed
    # settled since slswf 0.3 lets 0.19 % of the beam through a gap to the plate)
    base = dict(bed={"length": 1.0e-3, "width": 1.0e-3, "thickness": 0.5e-3},
                laser={"path": [[0.45e-3, 0.5e-3], [0.553e-3, 0.5e-3]], "radius": 120e-6, "speed": 0.1}, effects=effects("laser"))
    bed = build(make_scene(**base))
    for dt in (0.7e-4, 1.99e-4, 2.4e-4):  # scan 1.03 ms: 14.7, 5.2, 4.3 steps
        s = make_scene(**base, numerics={"timestep": dt, "output_interval": dt, "cooldown": 3 * dt})
        prepared = case.prepare(s, bed=bed)
        summary = case.run(s, tmp_path / f"{engine}-{dt:g}", bed=bed, prepared=prepared, engine=engine)
        assert summary["status"] == "ok", summary.get("error")
        e, t_scan = summary["energy"], s.laser.scan_time
        assert (t_scan / dt) % 1 > 0.1  # the step does not divide the scan
        assert e["laser_absorbed_J"] / s.material.absorptivity + e["laser_transmitted_J"] == pytest.approx(s.laser.power * t_scan, rel=1e-9)
        assert e["laser_absorbed_J"] == pytest.approx(s.material.absorptivity * s.laser.power * t_scan, rel=1e-3)


def test_relative_density_of_a_lattice_is_its_solid_fraction():
    """Voronoi cells of a simple cubic lattice's interior spheres are the lattice's cubes: the solid
    fraction is pi/6 exactly; the open cells of the faces are left out."""
    from slswf.core.geometry import voronoi_solid_fraction

    g = np.stack(np.meshgrid(*[np.arange(8)] * 3, indexing="ij"), -1).reshape(-1, 3) * 2e-4 + 1e-4
    r = np.full(len(g), 1e-4)
    inner = np.all((g > 3e-4) & (g < 1.3e-3), axis=1)
    frac, used = voronoi_solid_fraction(g, r, inner)
    assert frac == pytest.approx(math.pi / 6, rel=1e-9) and used == inner.sum() > 100
    assert voronoi_solid_fraction(g, r, np.zeros(len(g), bool)) == (None, 0)


def test_relative_density_sums_the_same_cells_as_their_convex_hulls():
    """The cells' volumes from their faces (pyramids on each face) against each closed cell's convex
    hull, on a random loose packing of 400 points in a box."""
    from scipy.spatial import ConvexHull, Voronoi

    from slswf.core.geometry import voronoi_solid_fraction

    rng = np.random.default_rng(5)
    g = rng.random((400, 3)) * np.array([1e-3, 1e-3, 0.6e-3])
    r = np.full(len(g), 5e-5)  # (reach 4 r = 0.2 mm: the cells of points ~0.11 mm apart close within it)
    which = np.all((g > 2e-4) & (g < np.array([8e-4, 8e-4, 4e-4])), axis=1)
    frac, used = voronoi_solid_fraction(g, r, which)
    top, reach = float((g[:, 2] + r).max()), 4 * float(r.max())
    lo, hi = g[which].min(axis=0) - reach, g[which].max(axis=0) + reach
    near = np.flatnonzero(np.all((g >= lo) & (g <= hi), axis=1))  # the centres it tessellates
    vor = Voronoi(g[near])
    cells, n = 0.0, 0
    for k, i in enumerate(near):
        region = vor.regions[vor.point_region[k]]
        v = vor.vertices[region] if which[i] and region and -1 not in region else None
        if v is None or v[:, 2].max() > top or v[:, 2].min() < 0 or np.linalg.norm(v - g[i], axis=1).max() > reach:
            continue
        cells += ConvexHull(v).volume
        n += 1
    assert used == n > 5 and frac == pytest.approx(n * 4.0 / 3.0 * math.pi * 5e-5 ** 3 / cells, rel=1e-12)


def _failing_law(monkeypatch, error: BaseException, after: int, rank: str | None = None):
    """The convection law raises `error` from its (after + 1)-th call on (on `rank` only, by the
    launcher's PMI_RANK)."""
    import os

    from slswf.effects.convection import Convection

    real = Convection.law

    def law(self, model):
        rate, calls = real(self, model), [0]

        def failing(s):
            calls[0] += 1
            if calls[0] > after and (rank is None or os.environ.get("PMI_RANK", "0") == rank):
                raise error
            return rate(s)

        return failing

    monkeypatch.setattr(Convection, "law", law)


def test_an_error_in_a_law_fails_the_case_instead_of_being_skipped(hand_bed, tmp_path, monkeypatch):
    """ctypes prints an exception raised in LAMMPS' callback and lets the run go on: a law that
    raises must fail the case, named, and stop LAMMPS at that step, not be skipped every step."""
    bed = hand_bed([[0.2e-3, 0.2e-3, 0.1e-3], [0.2e-3 + 2 * R - 1e-6, 0.2e-3, 0.1e-3]], [R, R])
    s = tiny_scene(["conduction", "convection"], numerics={"cooldown": 1.0, "output_interval": 1.0})
    _failing_law(monkeypatch, ZeroDivisionError("a law's bug"), after=3)
    model, ts = case.prepare(s, bed=bed)
    assert ts.steps_per_output > 10
    summary = case.run(s, tmp_path / "case", bed=bed, prepared=(model, ts))
    assert summary["status"] == "failed"
    assert "per-step callback failed" in summary["error"] and "ZeroDivisionError: a law's bug" in summary["error"]
    assert "test_physics_exact.py" in summary["error"]  # where it came from
    loops = re.findall(r"Loop time of \S+ on \d+ procs for (\d+) steps", (tmp_path / "case" / "log.lammps").read_text())
    assert len(loops) == 1 and int(loops[0]) < ts.steps_per_output, loops


def test_ctrl_c_inside_the_callback_stops_the_run(hand_bed, tmp_path, monkeypatch):
    """A Ctrl-C lands, as a rule, inside the per-step callback (the run spends its time there): it
    must stop the run and reach the caller as KeyboardInterrupt, not be printed and lost."""
    bed = hand_bed([[0.2e-3, 0.2e-3, 0.1e-3], [0.2e-3 + 2 * R - 1e-6, 0.2e-3, 0.1e-3]], [R, R])
    s = tiny_scene(["conduction", "convection"], numerics={"cooldown": 1.0})
    _failing_law(monkeypatch, KeyboardInterrupt(), after=3)
    with pytest.raises(KeyboardInterrupt):
        case.run(s, tmp_path / "case", bed=bed)


@pytest.mark.filterwarnings("error::pytest.PytestUnraisableExceptionWarning")  # what ctypes printed, as pytest sees it
@pytest.mark.parametrize("delay", [0.3, 0.5, 0.7, 0.9])
def test_ctrl_c_while_lammps_runs_its_own_code_stops_the_run(tmp_path, capfd, delay):
    """A Ctrl-C that arrives while LAMMPS runs its C code is raised as Python next runs: as fix
    external's callback is entered, before its `try`, where ctypes printed it ("Exception ignored
    on calling ctypes callback function") and LAMMPS ran on, the interrupt lost. A real SIGINT at
    a moment of a run must stop it as KeyboardInterrupt, with nothing printed. With mechanics on,
    about two thirds of a step is LAMMPS' own (contact forces): on the code before this test, two
    of three runs of the four delays failed."""
    import os
    import signal
    import threading

    s = make_scene(bed={"length": 1.2e-3, "width": 0.8e-3, "thickness": 0.3e-3}, laser={"path": [[1.0e-3, 0.4e-3], [0.2e-3, 0.4e-3]]},
                   numerics={"timestep": 2e-6, "cooldown": 0.015}, output={"figures": False}, effects={"mechanics": True})  # ~5 s of run
    prepared = case.prepare(s)  # the bed and model first: the signal must fall in the run
    timer = threading.Timer(delay, os.kill, (os.getpid(), signal.SIGINT))
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            case.run(s, tmp_path / "case", prepared=prepared)
    finally:
        timer.cancel()
    assert "Exception ignored" not in capfd.readouterr().err
