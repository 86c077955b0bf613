"""Hatched scans (laser.pattern = "hatch"): the hatch geometry and timing against closed forms, the
energy a hatch delivers, superposition of far tracks, overlap of close ones, tracks.csv."""
from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from slswf import case
from slswf.cli import main
from slswf.core.errors import SceneError
from slswf.core.scan import BeamPath, hatch_vectors
from slswf.engines.lammps.pour import build

from .conftest import effects, make_scene


def _angle(seg) -> float:
    (x0, y0), (x1, y1) = seg
    return math.degrees(math.atan2(y1 - y0, x1 - x0))


@pytest.mark.parametrize("angle", [0.0, 30.0, 45.0, 90.0, 135.0, -60.0])
@pytest.mark.parametrize("strategy", ["serpentine", "raster"])
def test_hatch_lines_are_parallel_evenly_spaced_and_clipped_to_the_region(angle, strategy):
    region, h = [(0.2, 0.1), (1.4, 0.9)], 0.13
    lines = hatch_vectors(region, h, angle, strategy)
    th = math.radians(angle)
    u, n = np.array([math.cos(th), math.sin(th)]), np.array([-math.sin(th), math.cos(th)])
    corners = np.array([[0.2, 0.1], [1.4, 0.1], [1.4, 0.9], [0.2, 0.9]]) @ n
    width = corners.max() - corners.min()
    assert (width / h) % 1 > 0.01  # no line through a corner only: floor(W/h) + 1 lines, centred
    assert len(lines) == int(width / h) + 1
    offsets = np.array([np.asarray(seg[0]) @ n for seg in lines])
    np.testing.assert_allclose(np.diff(offsets), h, rtol=1e-9)  # in order across, h apart
    assert offsets.min() - corners.min() == pytest.approx(corners.max() - offsets.max(), abs=1e-12)  # centred
    for k, seg in enumerate(lines):
        p, q = np.asarray(seg)
        d = (q - p) / np.linalg.norm(q - p)
        sign = -1.0 if strategy == "serpentine" and k % 2 else 1.0
        np.testing.assert_allclose(d, sign * u, atol=1e-12)  # along the angle; serpentine reverses every other line
        for x, y in seg:  # the ends lie on the rectangle's edges
            assert 0.2 - 1e-12 <= x <= 1.4 + 1e-12 and 0.1 - 1e-12 <= y <= 0.9 + 1e-12
            assert min(abs(x - 0.2), abs(x - 1.4), abs(y - 0.1), abs(y - 0.9)) < 1e-9


def test_hatch_at_zero_degrees_is_the_closed_form():
    lines = hatch_vectors([(0.5e-3, 0.3e-3), (2.5e-3, 0.7e-3)], 0.2e-3, 0.0, "serpentine")
    np.testing.assert_allclose(lines, [[(0.5e-3, 0.3e-3), (2.5e-3, 0.3e-3)], [(2.5e-3, 0.5e-3), (0.5e-3, 0.5e-3)],
                                       [(0.5e-3, 0.7e-3), (2.5e-3, 0.7e-3)]], rtol=1e-12)
    raster = hatch_vectors([(0.5e-3, 0.3e-3), (2.5e-3, 0.7e-3)], 0.2e-3, 0.0, "raster")
    assert [seg[0][0] for seg in raster] == [0.5e-3] * 3


HATCH = {"pattern": "hatch", "hatch_region": [[0.5e-3, 0.3e-3], [2.5e-3, 0.7e-3]], "hatch_spacing": 0.2e-3}


@pytest.mark.parametrize("jump", [0.0, 3e-5, 2e-4])
def test_beam_on_time_and_scan_time_are_the_closed_form(jump):
    s = make_scene(laser={**HATCH, "jump_time": jump, "speed": 0.5})
    n, length = 3, 2e-3
    assert len(s.laser.tracks) == n
    assert s.laser.on_time == pytest.approx(n * length / 0.5, rel=1e-12)
    assert s.laser.scan_time == pytest.approx(n * length / 0.5 + (n - 1) * jump, rel=1e-12)
    beam = BeamPath(s.laser)
    np.testing.assert_allclose(beam.t_on, [k * (length / 0.5 + jump) for k in range(n)], rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(beam.t_off - beam.t_on, length / 0.5, rtol=1e-12)
    # every step's pieces add up to the on-time exactly, whatever the step (shorter or longer than a jump)
    for dt in (1e-5, 7.3e-5, 2.9e-4):
        steps = int(math.ceil(s.laser.scan_time / dt)) + 2
        on = sum(f for k in range(steps) for f, _ in beam.pieces(k * dt, (k + 1) * dt, (k + 0.5) * dt)) * dt
        assert on == pytest.approx(s.laser.on_time, rel=1e-12)
        for k in range(steps):  # every piece takes the beam where it is on: on a hatch line
            for _, t in beam.pieces(k * dt, (k + 1) * dt, (k + 0.5) * dt):
                assert beam.is_on(t)
                x, y = beam.position(t)
                assert min(abs(y - c) for c in (0.3e-3, 0.5e-3, 0.7e-3)) < 1e-15
    # in a jump the beam is off, and it moves straight to the next line's start
    if jump:
        t = beam.t_off[0] + jump / 2
        assert not beam.is_on(t)
        np.testing.assert_allclose(beam.position(t), [2.5e-3, 0.4e-3], rtol=1e-9)


@pytest.mark.parametrize("laser", [{**HATCH, "jump_time": 2e-4, "strategy": "serpentine"},
                                   {"path": [[0.2e-3, 0.3e-3], [1.5e-3, 0.3e-3], [1.5e-3, 0.9e-3], [0.4e-3, 0.5e-3]]}])
def test_the_beams_point_is_its_position(laser):
    """BeamPath.point (one time, the laser's per-step call) gives position's numbers to the bit:
    before the scan, on the tracks and their knots, in the jumps, after the scan."""
    beam = BeamPath(make_scene(laser=laser).laser)
    times = np.r_[-1e-4, np.linspace(0.0, beam.t_end, 997), np.concatenate(beam.knots), beam.t_off, beam.t_end + 1e-4]
    got = np.array([beam.point(t) for t in times])
    assert np.array_equal(got, beam.position(times))


def test_hatch_fields_are_checked_and_named():
    with pytest.raises(SceneError, match="laser.hatch_region: missing"):
        make_scene(laser={"pattern": "hatch", "hatch_spacing": 1e-4})
    with pytest.raises(SceneError, match="laser.hatch_spacing: missing"):
        make_scene(laser={"pattern": "hatch", "hatch_region": [[0.5e-3, 0.3e-3], [2.5e-3, 0.7e-3]]})
    with pytest.raises(SceneError, match=r"laser.jump_time: is used only with laser.pattern = \"hatch\""):
        make_scene(laser={"jump_time": 1e-4})
    with pytest.raises(SceneError, match=r"laser.hatch_region\[1\]: point .* outside the bed top"):
        make_scene(laser={**HATCH, "hatch_region": [[0.5e-3, 0.3e-3], [3.5e-3, 0.7e-3]]})
    with pytest.raises(SceneError, match=r"laser.jump_time: 2000 s between 3 hatch lines .* is the jump time in s\?"):
        make_scene(laser={**HATCH, "jump_time": 2000.0})
    with pytest.raises(SceneError, match="laser.hatch_spacing: .* more than 10000 hatch lines"):
        make_scene(laser={**HATCH, "hatch_spacing": 1e-9})
    from slswf.engines.liggghts import LiggghtsEngine

    with pytest.raises(SceneError, match="laser.pattern: the liggghts engine scans one path"):
        LiggghtsEngine.refuse_scene(make_scene(laser=HATCH))


def test_check_prints_the_scan_and_the_energy_densities(tmp_path):
    over = ["--set", 'laser.pattern="hatch"', "--set", "laser.hatch_region=[[0.5e-3, 0.3e-3], [2.5e-3, 0.7e-3]]",
            "--set", "laser.hatch_spacing=0.2e-3", "--set", "laser.jump_time=1e-4", "--set", "bed.packing=\"deposited\""]
    res = CliRunner().invoke(main, ["check", *over])
    assert res.exit_code == 0, res.output
    assert "# scan: 3 tracks, 6 mm with the beam on for 12 ms, 12.2 ms from the first start to the last end" in res.output
    # P/v = 5 W / 0.5 m/s = 10 J/m; P/(v h_s) = 10 / 2e-4 = 5e4 J/m2 = 5 J/cm2
    assert "line energy P/v = 10 J/m, area energy density P/(v h_s) = 5 J/cm2 (Andrew number)" in res.output


# a tiny bed; the beam (r_l 100 um) wholly over it: 3.5 beam radii from every edge
ENERGY_BASE = dict(bed={"length": 1.2e-3, "width": 1.2e-3, "thickness": 0.4e-3, "packing": "deposited"},
                   laser={"pattern": "hatch", "hatch_region": [[0.45e-3, 0.5e-3], [0.75e-3, 0.7e-3]], "hatch_spacing": 0.1e-3,
                          "radius": 100e-6, "speed": 0.2}, effects=effects("laser"))


@pytest.mark.parametrize("engine", ["lammps", "reference"])
def test_a_hatch_delivers_power_times_on_time(tmp_path, engine):
    """Over a hatch of 3 lines with jumps shorter and longer than a step, the beam delivers P t_on
    (absorbed / A + transmitted) to 1e-9 and the particles absorb A P t_on to 1e-3."""
    bed = build(make_scene(**ENERGY_BASE))
    for dt, jump in ((2.3e-4, 1e-4), (1.1e-4, 4e-4)):
        base = {**ENERGY_BASE, "laser": {**ENERGY_BASE["laser"], "jump_time": jump}}
        s = make_scene(**base, numerics={"timestep": dt, "output_interval": dt, "cooldown": 2 * dt})
        assert len(s.laser.tracks) == 3
        summary = case.run(s, tmp_path / f"{engine}-{dt:g}", bed=bed, prepared=case.prepare(s, bed=bed), engine=engine)
        assert summary["status"] == "ok", summary.get("error")
        e, t_on, A, P = summary["energy"], s.laser.on_time, s.material.absorptivity, s.laser.power
        assert e["laser_absorbed_J"] / A + e["laser_transmitted_J"] + e["laser_outside_J"] == pytest.approx(P * t_on, rel=1e-9)
        assert e["laser_absorbed_J"] == pytest.approx(A * P * t_on, rel=1e-3)
        assert summary["laser_incident_J"] == pytest.approx(P * t_on, rel=1e-12)


TRACKS_BED = {"length": 1.6e-3, "width": 1.2e-3, "thickness": 0.25e-3, "packing": "deposited"}
TRACK_LASER = {"radius": 100e-6, "speed": 0.5, "power": 2.0}
TRACK_NUMERICS = {"timestep": 1e-4, "output_interval": 2e-4, "cooldown": 1e-3}


def _run(s, bed, folder):
    summary = case.run(s, folder, bed=bed, prepared=case.prepare(s, bed=bed))
    assert summary["status"] == "ok", summary.get("error")
    return summary, pd.read_csv(folder / "tracks.csv"), pd.read_csv(folder / "particles.csv")


def test_two_tracks_far_apart_equal_two_single_tracks(tmp_path):
    """Tracks 0.8 mm apart do not feel each other (heat diffuses ~30 um in the run): each track of
    the hatch fuses the same particles, at the same times after its start and to the same peaks,
    as the same line scanned alone for as long."""
    fx = effects("laser", "conduction")
    region = [[0.4e-3, 0.2e-3], [1.2e-3, 1.0e-3]]
    hatch = make_scene(bed=TRACKS_BED, effects=fx, numerics=TRACK_NUMERICS,
                       laser={**TRACK_LASER, "pattern": "hatch", "hatch_region": region, "hatch_spacing": 0.8e-3, "jump_time": 2e-4})
    bed = build(hatch)
    both, table, parts = _run(hatch, bed, tmp_path / "hatch")
    assert len(table) == 2
    for j, row in table.iterrows():
        line = [[row.x0_m, row.y0_m], [row.x1_m, row.y1_m]]
        # the same time after the line's start as in the hatch: the first line alone cools for longer
        after = hatch.total_time - row.t_on_s - (row.t_off_s - row.t_on_s)
        alone = make_scene(bed=TRACKS_BED, effects=fx, numerics={**TRACK_NUMERICS, "cooldown": after},
                           laser={**TRACK_LASER, "path": line})
        one, single, p1 = _run(alone, bed, tmp_path / f"single{j}")
        assert single["fused_particles"].iloc[0] > 5
        assert row.fused_particles == single["fused_particles"].iloc[0]
        assert row.peak_temperature_K == pytest.approx(single["peak_temperature_K"].iloc[0], rel=1e-6)
        # the hatch takes a track's width on its outer side (away from the other line), where no other
        # track fuses: twice the single track's extent on that side
        f1 = p1[p1["time_fused_s"].notna()]
        away = -1.0 if j == 0 else 1.0  # the lines run along x, the second above the first
        side = (f1["y_m"] - row.y0_m) * away
        assert row.width_m == pytest.approx(2 * float((side + f1["radius_m"])[side >= 0].max()), rel=1e-9)
        assert row.width_m == pytest.approx(single["width_m"].iloc[0], rel=0.15)  # and near its full width
        # the same particles, fused at the same time after their line's start
        mine = (parts["fused_by_track"] == row.track).to_numpy()
        assert set(parts["id"][mine]) == set(f1["id"])
        later = parts[mine].set_index("id")["time_fused_s"] - row.t_on_s
        np.testing.assert_allclose(later.sort_index(), f1.set_index("id")["time_fused_s"].sort_index(), atol=1e-12)
    assert table["overlap_fraction"].iloc[1] == 0.0
    assert not table["joined_previous"].iloc[1] and both["fused"]["tracks_joined"] is False
    assert both["fused"]["particles"] == table["fused_particles"].sum()


def test_close_tracks_overlap_and_join_far_ones_do_not(tmp_path):
    fx = effects("laser", "conduction")
    out = {}
    bed = None
    for spacing in (0.15e-3, 0.45e-3):
        s = make_scene(bed=TRACKS_BED, effects=fx, numerics=TRACK_NUMERICS,
                       laser={**TRACK_LASER, "pattern": "hatch", "hatch_region": [[0.4e-3, 0.3e-3], [1.2e-3, 0.3e-3 + spacing]],
                              "hatch_spacing": spacing})
        bed = bed or build(s)
        summary, table, _ = _run(s, bed, tmp_path / f"h{spacing:g}")
        assert len(table) == 2 and (table["fused_particles"] > 0).all()
        out[spacing] = (summary["fused"], table)
    close, far = out[0.15e-3], out[0.45e-3]
    for _, table in out.values():  # a track's peak: at least what made its particles fused
        assert (table["peak_temperature_K"] >= make_scene().material.sintering_temperature).all()
        assert pd.isna(table["joined_previous"].iloc[0])  # no track before the first
    assert close[0]["track_overlap_fraction"] > 0.2 and close[0]["tracks_joined"] is True
    assert far[0]["track_overlap_fraction"] < close[0]["track_overlap_fraction"]
    assert far[0]["tracks_joined"] is False
    # the width shared with the first track: w1/2 + w2/2 - spacing, over the second's width
    t = close[1]
    shared = t.width_m.iloc[0] / 2 + t.width_m.iloc[1] / 2 - 0.15e-3
    assert t.overlap_fraction.iloc[1] == pytest.approx(shared / t.width_m.iloc[1], rel=1e-9)
    assert (tmp_path / "h0.00015" / "figures" / "tracks_cross_section.png").is_file()


def test_a_hatch_spacing_sweep_maps_the_process_window(tmp_path):
    """sweep --grid laser.hatch_spacing=...: sweep.csv gains the tracks' overlap, whether they joined
    and the area energy density P/(v h_s); the sweep draws the process-window figure."""
    import slswf

    scene = slswf.load_scene(overrides={"bed": TRACKS_BED, "effects": effects("laser", "conduction"), "numerics": TRACK_NUMERICS,
                                        "laser": {**TRACK_LASER, "pattern": "hatch", "hatch_region": [[0.4e-3, 0.3e-3], [1.2e-3, 0.75e-3]],
                                                  "hatch_spacing": 0.15e-3}, "output": {"figures": False}})
    sw = slswf.sweep(scene, power=[2.0], speed=[0.5], grid={"laser.hatch_spacing": [0.15e-3, 0.45e-3]}, out=tmp_path / "sw")
    t = sw.table
    assert list(t["status"]) == ["ok", "ok"]
    assert list(t["fused_tracks"]) == [4, 2]
    np.testing.assert_allclose(t["area_energy_density_J_m2"], [2.0 / (0.5 * 0.15e-3), 2.0 / (0.5 * 0.45e-3)], rtol=1e-6)
    assert list(t["tracks_joined"]) == [True, False]
    assert t["track_overlap_fraction"].iloc[0] > t["track_overlap_fraction"].iloc[1] == 0.0
    assert (tmp_path / "sw" / "figures" / "track_overlap_vs_energy_density.png").is_file()
    assert sw.plot.track_overlap_vs_energy_density().axes
    from .test_sweep import labels_inside_and_apart
    from slswf.sweep_report import draw_process_window

    labels_inside_and_apart(draw_process_window(t), "track_overlap_vs_energy_density.png")  # its labels too


def test_lines_on_the_bed_edges_get_their_width_from_the_inner_side(tmp_path):
    """A hatch over the whole bed puts its first and last lines on the bed's edges, with nothing
    beyond them: their widths come from the side inside the bed; overlaps stay within [0, 1]."""
    s = make_scene(bed=TRACKS_BED, effects=effects("laser", "conduction"), numerics=TRACK_NUMERICS,
                   laser={**TRACK_LASER, "pattern": "hatch", "hatch_region": [[0.0, 0.0], [1.6e-3, 1.2e-3]], "hatch_spacing": 0.3e-3})
    summary, table, _ = _run(s, build(s), tmp_path / "edges")
    assert len(table) == 5 and table["y0_m"].iloc[0] == 0.0 and table["y0_m"].iloc[-1] == pytest.approx(1.2e-3)
    fused = table["fused_particles"] > 0
    assert fused.all() and (table["width_m"] > 0).all()
    later = table["overlap_fraction"].iloc[1:]
    assert ((later >= 0) & (later <= 1)).all()
    assert summary["fused"]["track_overlap_fraction"] is not None


def test_a_scan_that_fuses_nothing_neither_joins_nor_parts_its_tracks(tmp_path):
    s = make_scene(bed=TRACKS_BED, effects=effects("laser", "conduction"), numerics=TRACK_NUMERICS,
                   laser={**TRACK_LASER, "power": 0.0, "pattern": "hatch", "hatch_region": [[0.4e-3, 0.3e-3], [1.2e-3, 0.9e-3]],
                          "hatch_spacing": 0.3e-3})
    summary, table, _ = _run(s, build(s), tmp_path / "cold")
    assert summary["fused"]["particles"] == 0 and summary["fused"]["tracks_joined"] is None
    assert summary["fused"]["track_overlap_fraction"] is None and summary["fused"]["relative_density"] is None
    assert table["peak_temperature_K"].isna().all()  # no particle was heated: no track's peak

