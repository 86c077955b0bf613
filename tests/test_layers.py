"""Builds of several layers (layers.count > 1): the blade's spread layer, temperatures and fused
flags carried from layer to layer, the build folder's merged records, refusals."""
from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from slswf import case
from slswf.core.geometry import Grid, surface_height
from slswf.cli import main
from slswf.core.errors import SceneError
from slswf.engines import spread_layer
from slswf.engines.lammps.pour import build
from slswf.engines.lammps.recoat import mean_surface

from .conftest import effects, make_scene

R = 50e-6


def test_a_blade_over_a_flat_bed_leaves_a_layer_of_the_requested_thickness(tmp_path):
    """A deposited bed (flat on the scale of the bed, rough on the scale of a particle): the blade's
    edge passes `thickness` above its top (the 95th percentile of its surface's height), and the
    new layer's mean surface ends up `thickness` above the old one, within a particle radius."""
    thickness = 150e-6
    s = make_scene(bed={"length": 0.8e-3, "width": 0.8e-3, "thickness": 0.25e-3, "particle_radius": R, "packing": "deposited"},
                   laser={"path": [[0.2e-3, 0.4e-3], [0.6e-3, 0.4e-3]]},
                   layers={"count": 2, "thickness": thickness, "recoater_speed": 0.05}, effects=effects("laser"))
    below = build(s)
    xyz, r = below.xyz, below.radius
    heights = surface_height(Grid.for_bed(0.8e-3, 0.8e-3, R), xyz, r)
    bed = spread_layer(s, below, xyz, 2, cache=tmp_path / "cache")
    sp = bed.info["spread"]
    assert sp["previous_top_m"] == pytest.approx(np.nanpercentile(heights, 95), abs=0.02 * R)
    assert sp["blade_edge_m"] == pytest.approx(sp["previous_top_m"] + thickness, rel=1e-12)
    new_xyz, new_r = bed.xyz[len(r):], bed.radius[len(r):]
    assert sp["new_particles"] == len(new_r) > 0
    assert sp["brought_particles"] == sp["new_particles"] + sp["pushed_off_particles"]
    rise = mean_surface(s, bed.xyz, bed.radius) - mean_surface(s, xyz, r)
    assert rise == pytest.approx(thickness, abs=R)
    assert sp["layer_thickness_m"] == pytest.approx(rise, rel=1e-9)
    # nothing is left above the blade's edge (but for a particle pressed into the passing blade's lower face
    # by the heap, by its contact overlap: at most 0.2 r on impact, and up to about 0.3 r within a few
    # diameters of the end walls, where the powder is jammed between the blade or the heap and the wall)
    top_new = new_xyz[:, 2] + new_r
    near_end = (new_xyz[:, 0] < 6 * R) | (new_xyz[:, 0] > 0.8e-3 - 6 * R)
    assert top_new[~near_end].max() <= sp["blade_edge_m"] + 0.2 * R
    assert top_new.max() <= sp["blade_edge_m"] + 0.35 * R
    slack = 0.05 * new_r  # a particle pressed against an end wall overlaps it a little: it is on the bed
    assert (new_xyz[:, 0] >= new_r - slack).all() and (new_xyz[:, 0] <= 0.8e-3 - new_r + slack).all()
    # and such particles are kept: some touch the wall at x = 0 and some the chamber's at x = L
    assert (new_xyz[:, 0] < new_r).any() and (new_xyz[:, 0] > 0.8e-3 - new_r).any()
    # the layer below stays where it was, to the bit
    np.testing.assert_array_equal(bed.xyz[: len(r)], xyz)
    # spread once: the same call again reads the cache
    again = spread_layer(s, below, xyz, 2, cache=tmp_path / "cache")
    np.testing.assert_array_equal(again.xyz, bed.xyz)
    # the layer is at rest, by the pour's criterion, before it is heated
    assert sp["settled"] and sp["settle_v_max_m_s"] < sp["settle_v_rest_m_s"]
    # it ends against the build chamber's wall at x = L: the last two diameters hold about as much new
    # powder per length as the rest, their surface within a radius or so of the rest's (the pixels next to
    # a wall see deeper). Over an open end the heap spilled: 0.43 as much powder, a surface 2.9 r lower.
    grid = Grid.for_bed(0.8e-3, 0.8e-3, R)
    surface = surface_height(grid, bed.xyz, bed.radius)
    end, middle = grid.xc >= 0.8e-3 - 4 * R, (grid.xc >= 0.2e-3) & (grid.xc < 0.8e-3 - 4 * R)
    assert np.nanmean(surface[end]) > np.nanmean(surface[middle]) - 1.5 * R
    per_length_end = (new_xyz[:, 0] >= 0.8e-3 - 4 * R).sum() / (4 * R)
    per_length_middle = ((new_xyz[:, 0] >= 0.2e-3) & (new_xyz[:, 0] < 0.8e-3 - 4 * R)).sum() / (0.6e-3 - 4 * R)
    assert per_length_end > 0.8 * per_length_middle


def test_the_recoat_leaves_out_only_held_spheres_the_new_powder_cannot_touch(tmp_path, monkeypatch):
    """The recoat simulates the new powder with the held spheres it can reach; with every held
    sphere in the simulation the spread comes out the same to the bit (the ones left out exert no
    force), and the guard refuses a result where new powder touches one left out."""
    from slswf.engines.lammps import recoat

    s = make_scene(bed={"length": 0.6e-3, "width": 0.6e-3, "thickness": 0.4e-3, "particle_radius": R, "packing": "deposited"},
                   laser={"path": [[0.2e-3, 0.3e-3], [0.4e-3, 0.3e-3]]},
                   layers={"count": 2, "thickness": 120e-6, "recoater_speed": 0.1}, effects=effects("laser"))
    below = build(s, cache=tmp_path / "beds")
    part = spread_layer(s, below, below.xyz, 2, cache=tmp_path / "a")
    sp = part.info["spread"]
    assert 0 < sp["simulated_held_particles"] < 0.7 * below.n  # the deep half of the bed takes no part
    monkeypatch.setattr(recoat, "in_reach", lambda scene, xyz, r, r_new: np.ones(len(r) + len(r_new), dtype=bool))
    whole = spread_layer(s, below, below.xyz, 2, cache=tmp_path / "b")
    assert whole.info["spread"]["simulated_held_particles"] == below.n
    np.testing.assert_array_equal(part.xyz, whole.xyz)
    np.testing.assert_array_equal(part.radius, whole.radius)
    # the guard: a new sphere overlapping a held one left out is found, one just clear of it is not
    held, r = np.array([[0.0, 0.0, 0.0], [1e-3, 0.0, 0.0]]), np.array([R, R])
    assert not recoat.untouched(held, r, np.array([[0.0, 0.0, 1.99 * R]]), np.array([R]))
    assert recoat.untouched(held, r, np.array([[0.0, 0.0, 2.01 * R]]), np.array([R]))


BUILD = dict(bed={"length": 1.0e-3, "width": 0.8e-3, "thickness": 0.25e-3, "particle_radius": R, "packing": "deposited"},
             laser={"pattern": "hatch", "hatch_region": [[0.3e-3, 0.3e-3], [0.7e-3, 0.5e-3]], "hatch_spacing": 0.2e-3,
                    "radius": 100e-6, "speed": 0.5, "power": 2.0},
             layers={"count": 3, "thickness": 120e-6, "interlayer_time": 1e-3, "recoater_speed": 0.1},
             effects=effects("laser", "conduction", "plate"), numerics={"timestep": 1e-4, "output_interval": 2e-4, "cooldown": 1e-3},
             output={"figures": False})


def test_a_build_carries_temperatures_and_fused_flags_from_layer_to_layer(tmp_path):
    s = make_scene(**BUILD)
    summary = case.run(s, tmp_path / "build")
    assert summary["status"] == "ok", summary.get("error")
    out = tmp_path / "build"
    one, two = (pd.read_csv(out / f"layer_{k}" / "particles.csv") for k in (1, 2))
    build = pd.read_csv(out / "particles.csv")
    n1 = len(one)
    assert len(build) == summary["particles"] > len(two) > n1
    # layer 2 starts where layer 1 ended: the old particles at their final temperatures, the new at the preheat
    start = pd.read_csv(out / "layer_2" / "ledger.csv")["mean_temperature_K"].iloc[0]
    expected = (one["final_temperature_K"].sum() + (len(two) - n1) * s.bed.temperature) / len(two)
    assert start == pytest.approx(expected, rel=1e-9)
    # fused flags carry: a particle fused in layer 1 keeps its first fused time (layer 2 may heat it again)
    f1 = one["time_fused_s"].notna().to_numpy()
    assert f1.sum() > 0
    np.testing.assert_allclose(build["time_fused_s"][:n1][f1], one["time_fused_s"][f1], rtol=0, atol=1e-12)
    t2 = summary["layers"][1]["t_start_s"]
    later = build["time_fused_s"].notna().to_numpy() & ~np.r_[f1, np.zeros(len(build) - n1, bool)]
    assert (build["time_fused_s"][later] >= t2).all()
    assert (build["peak_temperature_K"][:n1].to_numpy() >= one["peak_temperature_K"].to_numpy()).all()
    # the build's records: one clock, energies summed, the ledger closing
    e1, e2 = (json.loads((out / f"layer_{k}" / "summary.json").read_text())["energy"] for k in (1, 2))
    e3 = json.loads((out / "layer_3" / "summary.json").read_text())["energy"]
    assert summary["energy"]["laser_absorbed_J"] == pytest.approx(e1["laser_absorbed_J"] + e2["laser_absorbed_J"] + e3["laser_absorbed_J"], rel=1e-9)
    assert summary["energy"]["laser_absorbed_J"] == pytest.approx(3 * s.material.absorptivity * s.laser.power * s.laser.on_time, rel=2e-3)
    assert summary["energy"]["balance_error"] < 1e-9
    led = pd.read_csv(out / "ledger.csv")
    assert np.all(np.diff(led["time_s"]) > 0) and led["time_s"].iloc[-1] == pytest.approx(summary["simulated_time_s"])
    # per layer: the powder layer of each particle, fused counts, tracks of both layers
    f = summary["fused"]
    news = [summary["layers"][k]["spread"]["new_particles"] for k in (1, 2)]
    assert list(build["layer"].value_counts().sort_index()) == [n1, *news]  # each particle's powder layer
    assert (build["layer"][:n1] == 1).all() and (build["layer"][n1:n1 + news[0]] == 2).all()
    assert sum(f["layers"]) == f["particles"] and f["layers"][1] > 0 and f["layers"][2] > 0
    assert 0 < f["interlayer_bonded"][0] <= f["layers"][1] and 0 < f["interlayer_bonded"][1] <= f["layers"][2]
    tracks = pd.read_csv(out / "tracks.csv")
    assert list(tracks["layer"]) == [1, 1, 2, 2, 3, 3] and tracks["fused_particles"].sum() == f["particles"]
    assert tracks["t_on_s"][tracks["layer"] == 2].iloc[0] == pytest.approx(t2, rel=1e-9)
    # the spread layer is recorded, and where the time went
    sp = summary["layers"][1]["spread"]
    assert sp["layer_thickness_m"] == pytest.approx(120e-6, abs=R)
    # both spread layers came to rest before heating (the blade clears the chamber wall's top, pinching nothing)
    assert all(summary["layers"][k]["spread"]["settled"] for k in (1, 2))
    assert not any("still moving" in w for w in summary["warnings"])
    assert set(summary["timing"]) == {"bed_s", "spread_s", "prepare_s", "engine_s", "analysis_s", "figures_s", "merge_s"}
    assert summary["timing"]["spread_s"] > 0
    # the build reopens through the API, its cross-section across tracks and layers drawn
    import slswf

    build_case = slswf.Case(out)
    assert build_case.ok and "tracks_cross_section" in build_case.plot.names()
    assert build_case.plot.tracks_cross_section().axes
    assert list(build_case.timeseries["layer"].unique()) == [1, 2, 3]


def test_builds_refuse_what_they_cannot_carry():
    with pytest.raises(SceneError, match="effects.mechanics: is not available with layers.count > 1"):
        make_scene(layers={"count": 2}, effects={**effects("laser"), "mechanics": True})
    with pytest.raises(SceneError, match="layers.thickness: .* less than the largest particle's diameter"):
        make_scene(layers={"count": 2, "thickness": 80e-6})
    res = CliRunner().invoke(main, ["run", "--set", "layers.count=2", "--engine", "liggghts", "--out", "/tmp/never-made"])
    assert res.exit_code == 2 and "layers.count: the liggghts engine runs one layer" in res.output, res.output


def test_a_sweep_of_builds_records_the_interlayer_bonding(tmp_path):
    import slswf

    scene = slswf.load_scene(overrides={**BUILD, "layers": {**BUILD["layers"], "count": 2}})
    sw = slswf.sweep(scene, power=[0.05, 2.0], out=tmp_path / "sw", progress=False)
    t = sw.table
    assert list(t["status"]) == ["ok", "ok"]
    assert t["interlayer_bonded_min"].iloc[0] == 0 < t["interlayer_bonded_min"].iloc[1]  # 0.05 W fuses nothing
    assert t["tracks_joined"].iloc[1] == True and t["tracks_joined"].iloc[0] != True  # noqa: E712 (a column read back from CSV)
    assert (tmp_path / "sw" / "figures" / "track_overlap_vs_energy_density.png").is_file()


def test_layer_of_a_time_at_a_layer_boundary_is_the_earlier_layer():
    from slswf.tracks import layer_index

    starts = np.array([0.0, 0.01, 0.02])
    got = layer_index(starts, np.array([0.0, 0.005, 0.01, 0.010001, 0.02, 0.03, np.nan]))
    assert list(got) == [0, 0, 0, 1, 1, 2, -1]  # a layer's last step (t = the next start) is its own


def test_a_blade_too_fast_for_the_contacts_is_refused_before_anything_is_written(tmp_path):
    s = make_scene(**{**BUILD, "layers": {**BUILD["layers"], "recoater_speed": 0.9}})
    with pytest.raises(SceneError, match=r"layers.recoater_speed: 0.9 m/s: a blade faster than [0-9.]+ m/s drives"):
        case.run(s, tmp_path / "build")
    assert not (tmp_path / "build").exists()


def test_a_spread_still_moving_when_its_settle_stops_is_a_build_warning(tmp_path, monkeypatch):
    from slswf.engines.lammps import recoat

    monkeypatch.setenv("SLSWF_CACHE", str(tmp_path / "cache"))  # spread here, not read from the session's cache
    monkeypatch.setattr(recoat, "MAX_SETTLE", 1e-9)  # one settle chunk: the layer the blade left is still moving
    summary = case.run(make_scene(**{**BUILD, "layers": {**BUILD["layers"], "count": 2}}), tmp_path / "build")
    assert summary["status"] == "ok", summary.get("error")
    sp = summary["layers"][1]["spread"]
    assert sp["settled"] is False and sp["settle_v_max_m_s"] > sp["settle_v_rest_m_s"]
    assert any(w.startswith("layer 2: the spread layer was still moving when its settle stopped") for w in summary["warnings"])


def test_a_spread_that_fails_leaves_a_failed_build_summary(tmp_path, monkeypatch):
    from slswf import layered

    def broken(*a, **k):
        raise RuntimeError("the recoat lost atoms: 3")

    monkeypatch.setattr(layered, "spread_layer", broken)
    summary = case.run(make_scene(**{**BUILD, "layers": {**BUILD["layers"], "count": 2}}), tmp_path / "build")
    assert summary["status"] == "failed" and summary["error"].startswith("layer 2: spreading or preparing it: RuntimeError")
    on_disk = json.loads((tmp_path / "build" / "summary.json").read_text())
    assert on_disk["status"] == "failed" and [x["layer"] for x in on_disk["layers"]] == [1]


def test_a_build_and_a_case_into_each_others_folders_leave_nothing_stale(tmp_path):
    one = {**BUILD, "layers": {**BUILD["layers"], "count": 1}}
    folder = tmp_path / "x"
    assert case.run(make_scene(**one), folder)["status"] == "ok"
    assert (folder / "dump.lammpstrj").is_file() and (folder / "bed.data").is_file()
    two = {**BUILD, "layers": {**BUILD["layers"], "count": 2}}
    assert case.run(make_scene(**two), folder)["status"] == "ok"
    for name in ("dump.lammpstrj", "in.lammps", "log.lammps", "bed.data", "bed.json"):
        assert not (folder / name).exists(), name  # the single case's files: not the build's
    assert (folder / "layer_2" / "summary.json").is_file()
    assert case.run(make_scene(**one), folder)["status"] == "ok"
    assert not (folder / "layer_1").exists() and not (folder / "layer_2").exists()
    # a build with figures, then without: its emptied figures/ goes
    assert case.run(make_scene(**{**two, "output": {"figures": True}}), folder)["status"] == "ok"
    assert (folder / "figures" / "tracks_cross_section.png").is_file()
    assert case.run(make_scene(**two), folder)["status"] == "ok" and not (folder / "figures").exists()


def test_check_refuses_a_blade_too_fast_as_run_does():
    over = ["--set", "layers.count=2", "--set", "layers.recoater_speed=0.9"]
    res = CliRunner().invoke(main, ["check", *over])
    assert res.exit_code == 2 and "layers.recoater_speed: 0.9 m/s: a blade faster than" in res.output, res.output
    res = CliRunner().invoke(main, ["check", "--set", "layers.count=2"])
    assert res.exit_code == 0 and "this bed's contacts take at most" in res.output


def test_a_build_run_again_after_it_stopped_goes_on_from_its_first_unfinished_layer(tmp_path, monkeypatch):
    """A build that failed (or was stopped) at layer 3 and is run again with the same scene takes
    layers 1 and 2 from its folders (not run again: their logs untouched, marked resumed) and ends
    with the files an uninterrupted build writes; a build that finished, or one of another scene,
    starts again from layer 1."""
    from slswf import layered

    s = make_scene(**BUILD)
    whole = case.run(s, tmp_path / "whole")
    assert whole["status"] == "ok", whole.get("error")
    spread = layered.spread_layer

    def fails_at_3(scene, previous, xyz, k, *a, **kw):
        if k == 3:
            raise RuntimeError("killed")
        return spread(scene, previous, xyz, k, *a, **kw)

    out = tmp_path / "build"
    monkeypatch.setattr(layered, "spread_layer", fails_at_3)
    assert case.run(s, out)["error"].startswith("layer 3: spreading or preparing it: RuntimeError: killed")
    assert [len(layered.finished_layers(out, s, "lammps")), len(layered.finished_layers(out, s, "reference"))] == [2, 0]
    logs = {k: (out / f"layer_{k}" / "log.lammps").stat().st_mtime_ns for k in (1, 2)}
    monkeypatch.setattr(layered, "spread_layer", spread)
    again = case.run(s, out)
    assert again["status"] == "ok", again.get("error")
    assert {k: (out / f"layer_{k}" / "log.lammps").stat().st_mtime_ns for k in (1, 2)} == logs
    assert [st.get("resumed", False) for st in again["layers"]] == [True, True, False]
    for name in ("particles.csv", "ledger.csv", "timeseries.csv", "tracks.csv"):
        pd.testing.assert_frame_equal(pd.read_csv(out / name), pd.read_csv(tmp_path / "whole" / name), check_exact=True, obj=name)
    for key in ("peak_temperature_K", "fused", "energy", "particles", "steps", "simulated_time_s"):
        assert again[key] == whole[key], key
    assert layered.finished_layers(out, s, "lammps") == []  # finished: a run again starts over
    other = make_scene(**{**BUILD, "laser": {**BUILD["laser"], "power": 2.5}})
    (out / "summary.json").write_text('{"status": "failed"}')
    assert layered.finished_layers(out, other, "lammps") == []


@pytest.mark.parametrize("stop", ["in layer 1", "after layer 2"])
def test_a_build_stopped_by_a_signal_exits_1_and_continues_from_where_it_stopped(tmp_path, monkeypatch, stop):
    """SIGUSR1 (a batch system's warning) during layer 1's run: the layer checkpoints, the build
    stops (exit 1, never a layer's results as the build's) and a run again continues layer 1 from
    its checkpoint; during layer 2's analysis: layer 2 finishes, the build stops, and a run again
    goes on from layer 3. Either way the build's files are an uninterrupted build's."""
    import os
    import signal

    from slswf import case as case_mod
    from slswf.engines.lammps.engine import LammpsEngine

    s = make_scene(**BUILD)
    whole = case.run(s, tmp_path / "whole")
    assert whole["status"] == "ok", whole.get("error")
    (tmp_path / "build.toml").write_text(s.to_toml())
    out = tmp_path / "build"
    if stop == "in layer 1":
        advance, calls = LammpsEngine.advance, []

        def signalled(self, steps):
            calls.append(steps)
            if len(calls) == 3:
                os.kill(os.getpid(), signal.SIGUSR1)  # recorded: the segment under way ends with a checkpoint
            return advance(self, steps)

        monkeypatch.setattr(LammpsEngine, "advance", signalled)
    else:
        analysed, layers = case_mod.case_figures, []

        def signalled(c, series, skip):
            layers.append(c.folder.name)
            if c.folder.name == "layer_2":
                os.kill(os.getpid(), signal.SIGUSR1)
            return analysed(c, series, skip)

        monkeypatch.setattr(case_mod, "case_figures", signalled)
    res = CliRunner().invoke(main, ["run", str(tmp_path / "build.toml"), "--out", str(out), "--quiet"])
    assert res.exit_code == 1, res.output + res.stderr
    assert f"build stopped {stop} of 3" in res.stderr and "run the same command again to continue the build" in res.stderr
    assert not (out / "summary.json").exists()
    monkeypatch.undo()
    checkpoint = json.loads((out / "layer_1" / "summary.json").read_text()).get("checkpoint") if stop == "in layer 1" else None
    again = case.run(s, out)
    assert again["status"] == "ok", again.get("error")
    if stop == "in layer 1":
        assert checkpoint and json.loads((out / "layer_1" / "run.json").read_text())["resumed_from_step"] == checkpoint["step"]
        assert [st.get("resumed", False) for st in again["layers"]] == [False, False, False]
    else:
        assert [st.get("resumed", False) for st in again["layers"]] == [True, True, False]
    for name in ("particles.csv", "ledger.csv", "timeseries.csv", "tracks.csv"):
        pd.testing.assert_frame_equal(pd.read_csv(out / name), pd.read_csv(tmp_path / "whole" / name), check_exact=True, obj=name)


def test_a_finished_layer_whose_files_are_damaged_runs_again(tmp_path, monkeypatch):
    """A finished layer counts only with the files the next layer and the merge read: a truncated
    particles.csv or a missing ledger.csv makes it (and those after it) run again."""
    from slswf import layered

    s = make_scene(**{**BUILD, "layers": {**BUILD["layers"], "count": 2}})
    out = tmp_path / "build"
    assert case.run(s, out)["status"] == "ok"
    (out / "summary.json").write_text('{"status": "failed"}')  # as a build stopped during its merge
    assert len(layered.finished_layers(out, s, "lammps")) == 2
    text = (out / "layer_2" / "particles.csv").read_text().splitlines(keepends=True)
    (out / "layer_2" / "particles.csv").write_text("".join(text[: len(text) // 2]))
    assert len(layered.finished_layers(out, s, "lammps")) == 1
    (out / "layer_1" / "ledger.csv").unlink()
    assert layered.finished_layers(out, s, "lammps") == []
    again = case.run(s, out)
    assert again["status"] == "ok" and not any(st.get("resumed") for st in again["layers"])


@pytest.mark.parametrize("sig", ["SIGUSR1", "SIGTERM"])
def test_a_signal_between_layers_stops_the_build_and_a_rerun_goes_on(tmp_path, monkeypatch, sig):
    """SIGUSR1 (a batch system's warning before its time limit) or SIGTERM while the next layer is
    spread: the build stops with exit 1 and says so, where the signal killed it without a word; run
    again, it keeps layer 1."""
    import os
    import signal

    from slswf import layered

    s = make_scene(**{**BUILD, "layers": {**BUILD["layers"], "count": 2}})
    (tmp_path / "build.toml").write_text(s.to_toml())
    spread = layered.spread_layer

    def signalled(*a, **kw):
        os.kill(os.getpid(), getattr(signal, sig))
        return spread(*a, **kw)

    monkeypatch.setattr(layered, "spread_layer", signalled)
    args = ["run", str(tmp_path / "build.toml"), "--out", str(tmp_path / "b"), "--quiet"]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 1 and f"build stopped by {sig} between layers" in res.stderr, res.output + res.stderr
    assert signal.getsignal(getattr(signal, sig)) is signal.SIG_DFL  # put back
    monkeypatch.undo()
    assert CliRunner().invoke(main, args).exit_code == 0
    again = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert [st.get("resumed", False) for st in again["layers"]] == [True, False]
