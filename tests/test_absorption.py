"""Volumetric absorption of the beam (laser.absorption = "volumetric"): Beer-Lambert along each
vertical ray through every sphere on its line, against exact answers."""
from __future__ import annotations

import math

import numpy as np
import pytest

from slswf import bed as bed_mod
from slswf import case
from slswf.core.errors import SceneError
from slswf.effects.laser import LaserSource, SurfaceExposure, VolumetricExposure
from slswf.engines import build_bed
from slswf.model import Model

from .conftest import effects, make_scene

R = 50e-6
A = 0.9


def volumetric(alpha, **tables):
    laser = {"path": [[0.1e-3, 0.2e-3], [0.5e-3, 0.2e-3]], "absorption": "volumetric", **tables.pop("laser", {})}
    return make_scene(bed={"length": 0.6e-3, "width": 0.4e-3, "thickness": 0.4e-3, **tables.pop("bed", {})}, laser=laser,
                      effects=effects("laser"), material={"absorption_coefficient": alpha}, **tables)


def hand_model(xyz, radius, alpha, **tables):
    s = volumetric(alpha, **tables)
    return Model(s, bed_mod.from_arrays(np.asarray(xyz, float), np.asarray(radius, float), s.material.density))


def uniform(model) -> np.ndarray:
    """The same power on every pixel (a beam much wider than the bed)."""
    g = model.grid
    return np.ones((g.nx, g.ny))


def test_absorption_single_sphere_against_the_closed_form():
    """A uniform beam on one sphere: it absorbs A (1 - <exp(-alpha l)>) of what falls on its disc,
    the mean over the chords l = 2 sqrt(R^2 - rho^2): 1 - (1 - e^(-2aR)(1 + 2aR)) / (2 a^2 R^2)."""
    for alpha in (2e3, 1e4, 5e4):
        m = hand_model([[0.3e-3, 0.2e-3, 0.2e-3]], [R], alpha)
        ex = VolumetricExposure(m.grid, m.bed.xyz, m.bed.radius, A, alpha)
        q = uniform(m)
        absorbed, transmitted, reflected = ex.split(0, m.grid.nx, 0, m.grid.ny, q)
        g = m.grid
        ix, iy = np.meshgrid(np.arange(g.nx), np.arange(g.ny), indexing="ij")
        rho2 = ((ix + 0.5) * g.h - 0.3e-3) ** 2 + ((iy + 0.5) * g.h - 0.2e-3) ** 2
        on = rho2 <= R**2
        chords = 2 * np.sqrt(R**2 - rho2[on])
        assert absorbed[0] == pytest.approx(A * np.sum(1 - np.exp(-alpha * chords)), rel=1e-12)  # the pixels' own sum
        x = alpha * R
        closed = 1 - (1 - math.exp(-2 * x) * (1 + 2 * x)) / (2 * x * x)
        assert absorbed[0] / (A * on.sum()) == pytest.approx(closed, rel=0.01)  # 10 pixels per radius
        assert absorbed[0] + transmitted + reflected == pytest.approx(q.sum(), rel=1e-12)


def test_absorption_column_of_spheres_decays_geometrically():
    """Under a central ray each sphere of a vertical column takes exp(-2 alpha R) of what the one
    above it took (chords 2R, centres on the ray)."""
    alpha = 8e3
    d = 2 * R * 0.99
    xyz = [[0.3e-3, 0.2e-3, R + k * d] for k in range(5)]
    m = hand_model(xyz, [R] * 5, alpha, bed={"thickness": 0.6e-3})
    ex = VolumetricExposure(m.grid, m.bed.xyz, m.bed.radius, A, alpha)
    g = m.grid
    # the pixel whose centre lies closest to the column's axis
    ix, iy = int(round(0.3e-3 / g.h - 0.5)), int(round(0.2e-3 / g.h - 0.5))
    rho2 = ((ix + 0.5) * g.h - 0.3e-3) ** 2 + ((iy + 0.5) * g.h - 0.2e-3) ** 2
    l = 2 * math.sqrt(R**2 - rho2)
    w = ex.w[ix * g.ny + iy].toarray().ravel()[::-1]  # from the top sphere down
    np.testing.assert_allclose(w[1:] / w[:-1], math.exp(-alpha * l), rtol=1e-12)
    assert w[0] == pytest.approx(A * (1 - math.exp(-alpha * l)), rel=1e-12)
    assert ex.transmit[ix, iy] == pytest.approx(A * math.exp(-5 * alpha * l), rel=1e-12)


@pytest.fixture(scope="module")
def settled_bed():
    s = make_scene(bed={"length": 0.8e-3, "width": 0.6e-3, "thickness": 0.3e-3}, laser={"path": [[0.65e-3, 0.3e-3], [0.15e-3, 0.3e-3]]})
    return build_bed(s)


def test_absorption_opaque_limit_is_the_surface_model(settled_bed):
    """alpha -> infinity: the first sphere a ray meets takes all that enters: the surface model,
    particle by particle."""
    s = volumetric(1e12, bed={"length": 0.8e-3, "width": 0.6e-3, "thickness": 0.3e-3},
                   laser={"path": [[0.65e-3, 0.3e-3], [0.15e-3, 0.3e-3]], "radius": 100e-6})
    m = Model(s, settled_bed)
    vol = VolumetricExposure(m.grid, settled_bed.xyz, settled_bed.radius, A, 1e12)
    surf = SurfaceExposure(m.owner, A, settled_bed.n)
    src = LaserSource(m)
    for t in (0.0, 0.4e-3, 0.9e-3):
        box, q = src.window(t)
        a_v, t_v, r_v = vol.split(*box, q)
        a_s, t_s, r_s = surf.split(*box, q)
        np.testing.assert_allclose(a_v, a_s, rtol=1e-6, atol=1e-6 * a_s.max())
        assert t_v == pytest.approx(t_s, rel=1e-6) and r_v == pytest.approx(r_s, rel=1e-12)


def test_absorption_energy_closes_on_a_settled_bed(settled_bed, tmp_path):
    """absorbed + transmitted + reflected (+ what falls beyond the bed) = P t to 1e-9, and deeper
    particles take part: the penetration depth exceeds the surface model's."""
    base = dict(bed={"length": 0.8e-3, "width": 0.6e-3, "thickness": 0.3e-3}, effects=effects("laser", "conduction"),
                laser={"path": [[0.65e-3, 0.3e-3], [0.15e-3, 0.3e-3]], "radius": 100e-6}, numerics={"cooldown": 2e-4})
    out = {}
    for mode in ("surface", "volumetric"):
        s = make_scene(**{**base, "laser": {**base["laser"], "absorption": mode}}, material={"absorption_coefficient": 5e3})
        summary = case.run(s, tmp_path / mode, bed=settled_bed, prepared=case.prepare(s, bed=settled_bed))
        assert summary["status"] == "ok", summary.get("error")
        e = summary["energy"]
        total = e["laser_absorbed_J"] + e["laser_transmitted_J"] + e["laser_reflected_J"] + e["laser_outside_J"]
        assert total == pytest.approx(s.laser.power * s.laser.scan_time, rel=1e-9)
        assert e["balance_error"] < 1e-9
        out[mode] = summary
        assert (tmp_path / mode / "figures" / "absorption_vs_depth.png").stat().st_size > 10_000
    assert out["volumetric"]["laser_penetration_depth_m"] > 1.5 * out["surface"]["laser_penetration_depth_m"]
    assert out["volumetric"]["energy"]["laser_transmitted_J"] > out["surface"]["energy"]["laser_transmitted_J"]
    assert out["volumetric"]["peak_temperature_K"] < out["surface"]["peak_temperature_K"]  # spread over more particles


def test_absorption_needs_a_coefficient_and_the_lammps_engine():
    from slswf import scene as scene_mod
    from slswf.engines import ENGINES, refuse_unsupported

    raw = {"material": {"preset": "none", "density": 1000.0, "specific_heat": 1700.0, "sintering_temperature": 456.0,
                        "absorptivity": 0.9}, "laser": {"absorption": "volumetric"},
           "effects": {"conduction": False, "plate": False, "radiation": False}}
    with pytest.raises(SceneError, match="material.absorption_coefficient"):
        scene_mod.from_dict(raw)
    s = volumetric(1e4)
    for name in ("reference", "liggghts"):
        with pytest.raises(SceneError, match="laser.absorption"):
            refuse_unsupported(ENGINES[name], s)
    refuse_unsupported(ENGINES["lammps"], s)


@pytest.mark.slow
def test_absorption_peak_converges_in_particle_size(tmp_path):
    """The adiabatic pass on beds of 50, 35 and 25 um particles (deposited, the default): with surface absorption the
    peak rise scales as 1/r (the beam heats only the particles it sees); with the light absorbed
    over a few diameters it hardly depends on the particle size."""
    rises = {}
    for mode in ("surface", "volumetric"):
        for r in (50e-6, 35e-6, 25e-6):
            s = make_scene(bed={"length": 1.2e-3, "width": 0.6e-3, "thickness": 0.4e-3, "particle_radius": r},
                           laser={"path": [[1.0e-3, 0.3e-3], [0.2e-3, 0.3e-3]], "radius": 150e-6, "power": 2.0, "absorption": mode},
                           material={"absorption_coefficient": 3e3}, effects=effects("laser"), numerics={"cooldown": 0.0},
                           output={"dumps": False})
            summary = case.run(s, tmp_path / f"{mode}-{r}")
            assert summary["status"] == "ok", summary.get("error")
            rises[mode, r] = summary["peak_temperature_K"] - s.bed.temperature
    surface = [rises["surface", r] / rises["surface", 25e-6] for r in (50e-6, 35e-6)]
    vol = [rises["volumetric", r] / rises["volumetric", 25e-6] for r in (50e-6, 35e-6)]
    assert surface[0] < 0.55 and surface[1] < 0.75  # about r_25 / r: 0.5 and 0.71
    assert all(abs(v - 1) < 0.15 for v in vol), vol  # measured -9.9 % and -3.7 % (on poured beds -8.2 and -3.5)


class Gathers:
    def __init__(self, xyz):
        self.xyz = xyz

    def gather(self, name, width=1):
        assert name == "x" and width == 3
        return self.xyz


@pytest.mark.parametrize("mode", ["surface", "volumetric"])
def test_absorption_a_moving_bed_is_seen_anew_each_output(mode):
    """With mechanics on, the exposure is recomputed from the particles' positions after every
    output interval; on a frozen bed it is computed once."""
    from slswf.effects import REGISTRY

    laser = REGISTRY["laser"]
    xyz = [[0.2e-3, 0.2e-3, R], [0.4e-3, 0.2e-3, R]]
    frozen = hand_model(xyz, [R, R], 1e4, laser={"absorption": mode, "radius": 50e-6})
    assert laser.between_segments(frozen) is None
    s = make_scene(bed={"length": 0.6e-3, "width": 0.4e-3, "thickness": 0.4e-3}, effects=effects("laser", "mechanics"),
                   laser={"path": [[0.2e-3, 0.2e-3], [0.4e-3, 0.2e-3]], "absorption": mode, "radius": 50e-6},
                   material={"absorption_coefficient": 1e4})
    m = Model(s, bed_mod.from_arrays(np.asarray(xyz), np.full(2, R), s.material.density))
    work = laser.between_segments(m)
    src = laser.source(m)
    before = src.absorbed(0.0, 1e-5, 0.5e-5)
    assert before[0] > 0 and before[1] < 1e-6 * before[0]  # the beam starts over particle 0
    work(Gathers(np.asarray(xyz)[::-1].copy()), 1e-4)  # the two particles swap places
    after = src.absorbed(0.0, 1e-5, 0.5e-5)
    assert after[1] == pytest.approx(before[0], rel=1e-9) and after[0] < 1e-6 * after[1]


def test_surface_split_of_a_separable_beam_is_the_pixel_sum(settled_bed):
    """The run-length split (one product per run of one owner along a pixel row) gives what the
    pixel-by-pixel split gives for q = outer(gx, gy), shadowing included, also for windows cut by
    the bed's edges."""
    s = make_scene(bed={"length": 0.8e-3, "width": 0.6e-3, "thickness": 0.3e-3},
                   laser={"path": [[0.65e-3, 0.3e-3], [0.15e-3, 0.3e-3]], "radius": 100e-6})
    m = Model(s, settled_bed)
    surf = SurfaceExposure(m.owner, A, settled_bed.n)
    g = m.grid
    rng = np.random.default_rng(3)
    boxes = [(0, g.nx, 0, g.ny), (0, 7, g.ny - 9, g.ny), (g.nx // 3, g.nx // 2, 2, g.ny // 2)]
    lit = []
    for i0, i1, j0, j1 in boxes:
        gx, gy = rng.uniform(0.1, 1.0, i1 - i0), rng.uniform(0.1, 1.0, j1 - j0)
        a_px, t_px, r_px = surf.split(i0, i1, j0, j1, np.outer(gx, gy))
        a_rl, t_rl, r_rl = surf.split_separable(i0, i1, j0, j1, gx, gy)
        np.testing.assert_allclose(a_rl, a_px, rtol=1e-12, atol=1e-14 * a_px.max())
        assert t_rl == pytest.approx(t_px, rel=1e-11) and r_rl == pytest.approx(r_px, rel=1e-12)
        lit.append(a_px.sum() > 0)
        # two ranks, each with half the particles in its own order: each takes its own particles'
        # share, and the ranks' shares of the transmitted and reflected power add up to the window's
        ids = rng.permutation(settled_bed.n)
        t_sum = r_sum = 0.0
        for rows in (ids[: settled_bed.n // 2], ids[settled_bed.n // 2:]):
            a_rank, t_rank, r_rank = surf.split_separable(i0, i1, j0, j1, gx, gy, rows)
            np.testing.assert_allclose(a_rank, a_px[rows], rtol=1e-12, atol=1e-14 * a_px.max())
            t_sum, r_sum = t_sum + t_rank, r_sum + r_rank
        assert t_sum == pytest.approx(t_px, rel=1e-11) and r_sum == pytest.approx(r_px, rel=1e-12)
    assert lit[0] and lit[2]  # the corner window may see only the plate


def test_a_window_over_gaps_only_reflects_nothing():
    """Only the plate under the beam: nothing absorbed, all transmitted (the window's total less
    no lit run), reflected exactly 0, not a rounding of two sums."""
    owner = np.full((40, 30), -1, dtype=np.int64)
    owner[:5, :5] = 0  # one particle in a corner, outside the window below
    surf = SurfaceExposure(owner, A, 1)
    rng = np.random.default_rng(5)
    for _ in range(50):
        gx, gy = rng.uniform(1e-3, 1.0, 20), rng.uniform(1e-3, 1.0, 17)
        absorbed, transmitted, reflected = surf.split_separable(10, 30, 8, 25, gx, gy)
        assert absorbed.tolist() == [0.0] and reflected == 0.0
        assert transmitted == pytest.approx(gx.sum() * gy.sum(), rel=1e-12)


def test_the_models_of_one_bed_share_one_ray_cast(monkeypatch):
    """A sweep's cases run on one bed: the second model on it takes the first's ray cast (read-only,
    shared) instead of casting again; a bed with one sphere moved is cast anew."""
    from slswf import model as model_mod
    from slswf.core import geometry
    from slswf.core.geometry import ray_cast

    calls = []
    monkeypatch.setattr(model_mod, "ray_cast", lambda *a: calls.append(1) or ray_cast(*a))
    monkeypatch.setattr(geometry, "_KEPT", {})
    s = make_scene(bed={"length": 0.6e-3, "width": 0.4e-3}, laser={"path": [[0.1e-3, 0.2e-3], [0.5e-3, 0.2e-3]]}, effects=effects("laser"))
    g = np.stack(np.meshgrid(np.arange(5), np.arange(3), indexing="ij"), axis=-1).reshape(-1, 2)
    xyz = np.c_[(g + 0.7) * 0.9e-4, np.full(len(g), 50e-6)]  # discs that overlap seen from above
    bed = bed_mod.from_arrays(xyz, np.full(len(g), 50e-6), 1000.0)
    first, second = Model(s, bed), Model(s, bed_mod.from_arrays(xyz.copy(), np.full(len(g), 50e-6), 1000.0))
    assert first.owner is second.owner and len(calls) == 1
    assert not first.owner.flags.writeable
    moved = xyz.copy()
    moved[0, 2] += 30e-6  # the first sphere raised: it is seen over a larger disc
    third = Model(s, bed_mod.from_arrays(moved, np.full(len(g), 50e-6), 1000.0))
    assert (third.owner == 0).sum() > (first.owner == 0).sum() and len(calls) == 2
    np.testing.assert_array_equal(third.owner, ray_cast(third.grid, moved, third.bed.radius))
    wider = make_scene(bed={"length": 0.6e-3, "width": 0.5e-3}, laser={"path": [[0.1e-3, 0.2e-3], [0.5e-3, 0.2e-3]]}, effects=effects("laser"))
    fourth = Model(wider, bed)  # the first bed again, on another grid: cast anew
    assert fourth.grid != first.grid and fourth.owner.shape != first.owner.shape and len(calls) == 3
    stamps = geometry.kept("stamps", first.grid, xyz, bed.radius, lambda: geometry.DiscStamps(first.grid, xyz, bed.radius))
    assert not any(a.flags.writeable for a in (stamps.particle, stamps.pixel, stamps.start, stamps._pixel_top()))
