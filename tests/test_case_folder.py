"""The case folder contract (README "Output contract"): files, summary fields, timeseries columns, dumps."""
from __future__ import annotations

import json
from itertools import islice

import numpy as np
import pandas as pd
import pytest

from slswf import case
from slswf.scene import from_dict
from slswf.engines.records import write_dump_frame, write_melt_frame
from slswf.analysis import TIMESERIES_COLUMNS, Case, _skip_lines, dump_index, dump_steps, read_dump, read_dump_at, read_melt_record

from .conftest import make_scene

SUMMARY_FIELDS = ["status", "error", "engine", "engine_version", "slswf_version", "particles", "timestep_s", "steps",
                  "simulated_time_s", "wall_time_s", "peak_temperature_K", "peak_temperature_C", "time_of_peak_s", "fused", "energy"]
FUSED = ["particles", "area_m2", "width_m", "depth_m", "length_m"]
ENERGY = ["laser_absorbed_J", "convection_J", "radiation_J", "plate_J", "stored_J", "balance_error"]


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    out = tmp_path_factory.mktemp("case") / "c"
    s = make_scene(bed={"length": 1.0e-3, "width": 0.6e-3, "thickness": 0.2e-3},
                   laser={"path": [[0.8e-3, 0.3e-3], [0.2e-3, 0.3e-3]], "radius": 100e-6}, numerics={"cooldown": 1e-3})
    summary = case.run(s, out)
    return s, out, summary


def test_case_folder_has_the_contract_files(finished):
    s, out, summary = finished
    for name in ["scene.toml", "in.lammps", "log.lammps", "dump.lammpstrj", "timeseries.csv", "summary.json", "bed.data", "in.bed.lammps"]:
        assert (out / name).exists(), name
    assert {p.name for p in (out / "figures").iterdir()} >= {"temperature_field.png", "temperature_vs_time.png", "melt_pool_vs_time.png"}


def test_summary_fields(finished):
    s, out, summary = finished
    on_disk = json.loads((out / "summary.json").read_text())
    for f in SUMMARY_FIELDS:
        assert f in on_disk, f
    assert all(f in on_disk["fused"] for f in FUSED) and all(f in on_disk["energy"] for f in ENERGY)
    assert on_disk["status"] == "ok" and on_disk["error"] is None and on_disk["engine"] == "lammps"
    assert on_disk["peak_temperature_C"] == pytest.approx(on_disk["peak_temperature_K"] - 273.15)


def test_timeseries_columns_and_consistency(finished):
    s, out, summary = finished
    ts = pd.read_csv(out / "timeseries.csv")
    assert list(ts.columns) == TIMESERIES_COLUMNS
    assert ts["time_s"].iloc[-1] == pytest.approx(summary["simulated_time_s"])
    assert ts["laser_absorbed_J"].is_monotonic_increasing
    # peaks are tracked every step: never below what any output row shows
    assert summary["peak_temperature_K"] >= ts["max_temperature_K"].max() - 1e-9
    # fused (any step) contains every particle melted at an output
    assert summary["fused"]["particles"] >= ts["melt_particles"].max()
    # fused-so-far grows monotonically and ends at the summary's fused region
    assert ts["fused_particles"].is_monotonic_increasing and ts["fused_area_m2"].is_monotonic_increasing
    assert ts["fused_particles"].iloc[-1] == summary["fused"]["particles"]
    assert ts["fused_area_m2"].iloc[-1] == pytest.approx(summary["fused"]["area_m2"])


def test_resolved_scene_reproduces_the_case(finished):
    from slswf import scene

    s, out, _ = finished
    assert scene.load(out / "scene.toml") == s


def test_dump_read_back_through_mdanalysis(finished):
    s, out, summary = finished
    frames = read_dump(out / "dump.lammpstrj", summary["timestep_s"])
    assert len(frames) == len(pd.read_csv(out / "timeseries.csv"))
    last = frames[-1]
    parts = pd.read_csv(out / "particles.csv")
    assert last.temperature == pytest.approx(parts["final_temperature_K"].to_numpy(), rel=1e-9)
    header = (out / "dump.lammpstrj").read_text().splitlines()[8]
    assert header.split()[2:] == ["id", "type", "radius", "x", "y", "z", "temperature"]  # OVITO reads radius and temperature
    # slswf's own reader gives MDAnalysis' frames: the same steps and temperatures, the positions
    # to MDAnalysis' float32 (slswf keeps the dump's 10 digits)
    import warnings

    from slswf.analysis import open_dump

    u = open_dump(out / "dump.lammpstrj")
    order = np.argsort(u.atoms.ids)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        seen = 0
        for frame, ts in zip(frames, u.trajectory):
            assert frame.step == int(ts.data["step"]) and frame.time == pytest.approx(frame.step * summary["timestep_s"])
            np.testing.assert_array_equal(frame.temperature, np.asarray(ts.data["temperature"], float)[order])
            np.testing.assert_allclose(frame.xyz, np.asarray(ts.positions, float)[order], rtol=1e-6, atol=0)
            seen += 1
    assert seen == len(frames) == len(u.trajectory)


def test_dump_reader_refuses_what_is_not_a_whole_dump(tmp_path):
    good = "ITEM: TIMESTEP\n0\nITEM: NUMBER OF ATOMS\n2\nITEM: BOX BOUNDS ff ff ff\n0 1\n0 1\n0 1\nITEM: ATOMS id x y z temperature\n"
    (tmp_path / "ok").write_text(good + "2 0.5 0.5 0.5 450\n1 0.1 0.2 0.3 460\n")
    (f,) = read_dump(tmp_path / "ok", 1e-5)
    assert f.temperature.tolist() == [460.0, 450.0] and f.xyz[0].tolist() == [0.1, 0.2, 0.3]  # sorted by id
    (tmp_path / "cut").write_text(good + "2 0.5 0.5 0.5 450\n")
    with pytest.raises(ValueError, match="1 atoms of 2"):
        read_dump(tmp_path / "cut", 1e-5)
    (tmp_path / "short").write_text(good + "2 0.5 0.5 0.5 450\n1 0.1 0.2\n")  # a last line cut off
    with pytest.raises(ValueError, match="missing values"):
        read_dump(tmp_path / "short", 1e-5)
    (tmp_path / "junk").write_text("hello\n")
    with pytest.raises(ValueError, match="not a LAMMPS text dump"):
        read_dump(tmp_path / "junk", 1e-5)
    (tmp_path / "no_t").write_text(good.replace(" temperature", "") + "2 0.5 0.5 0.5\n1 0.1 0.2 0.3\n")
    with pytest.raises(ValueError, match="has no column 'temperature'"):
        read_dump(tmp_path / "no_t", 1e-5)
    (tmp_path / "negative").write_text(good.replace("ATOMS\n2\n", "ATOMS\n-2\n") + "2 0.5 0.5 0.5 450\n1 0.1 0.2 0.3 460\n")
    for read in (lambda p: read_dump(p, 1e-5), dump_steps):
        with pytest.raises(ValueError, match="says it holds -2 atoms"):
            read(tmp_path / "negative")
    with pytest.raises(ValueError, match="names particle 2, not one of the bed's 1..1"):
        read_melt_record(tmp_path / "ok", 1e-5, 1)


@pytest.mark.parametrize("lines, ask", [(0, 0), (1, 1), (5, 3), (5, 5), (5, 9), (40_000, 39_999), (40_000, 40_000), (40_000, 50_000)])
@pytest.mark.parametrize("last_newline", [True, False])
def test_reading_past_lines_counts_them_in_chunks(tmp_path, lines, ask, last_newline):
    """_skip_lines reads in chunks of up to a megabyte and seeks back to the line after the last
    one asked for: the same count and position as reading line by line, past chunk boundaries
    (40 000 lines of ~40 bytes: several chunks) and with a last line that has no newline."""
    text = "".join(f"{i} 0.123456789 0.987654321 {i * 7 % 13}\n" for i in range(lines))
    if not last_newline and text:
        text = text[:-1]
    (tmp_path / "f").write_text(text)
    with open(tmp_path / "f", "rb") as fh:
        got = _skip_lines(fh, ask)
        rest = fh.read()
    with open(tmp_path / "f", "rb") as fh:
        expect = sum(1 for _ in islice(fh, ask))
        assert got == expect and rest == fh.read()


def test_frames_found_by_their_offsets_are_the_frames_read_in_order(tmp_path):
    """dump_index gives each frame's step and byte offset in one pass; read_dump_at parses the one
    frame there: the same frames as reading the whole dump, and a frame cut short while it is read
    past is named."""
    ids, radius = np.arange(1, 4), np.full(3, 5e-5)
    rng = np.random.default_rng(3)
    with open(tmp_path / "d", "w") as fh:
        for step in (0, 10, 25):
            write_dump_frame(fh, step, ids[::-1], radius, rng.random((3, 3)), 300 + 100 * rng.random(3))
    whole = read_dump(tmp_path / "d", 1e-5)
    index = dump_index(tmp_path / "d")
    assert [s for s, _ in index] == [0, 10, 25] == dump_steps(tmp_path / "d")
    for f, (step, at) in zip(whole, index):
        g = read_dump_at(tmp_path / "d", 1e-5, at)
        assert g.step == f.step == step and np.array_equal(g.temperature, f.temperature) and np.array_equal(g.xyz, f.xyz)
    text = (tmp_path / "d").read_text()
    (tmp_path / "cut").write_text(text[: text.rindex("\n", 0, index[2][1] - 1) + 1])  # the second frame loses its last line
    with pytest.raises(ValueError, match="step 10 is cut short"):
        dump_index(tmp_path / "cut")


def test_melt_record_reader_refuses_what_is_not_a_whole_record(tmp_path):
    """The melt record is read in one pass (all frames' atom lines parsed at once): the same
    refusals as the dump reader, and frames of any size, empty ones too, each sorted by id."""
    head = "ITEM: TIMESTEP\n{step}\nITEM: NUMBER OF ATOMS\n{n}\nITEM: BOX BOUNDS ff ff ff\n0 1\n0 1\n0 1\nITEM: ATOMS id x y z temperature\n"
    frames = [(0, []), (5, ["3 0.3 0.3 0.3 470", "1 0.1 0.1 0.1 460"]), (10, ["2 0.2 0.2 0.2 455"])]
    text = "".join(head.format(step=st, n=len(rows)) + "".join(r + "\n" for r in rows) for st, rows in frames)
    (tmp_path / "ok").write_text(text)
    recs = read_melt_record(tmp_path / "ok", 1e-5, 3)
    assert [r.step for r in recs] == [0, 5, 10] and [r.rows.tolist() for r in recs] == [[], [0, 2], [1]]
    assert recs[1].temperature.tolist() == [460.0, 470.0] and recs[1].xyz[1].tolist() == [0.3, 0.3, 0.3]
    for name, body, match in [("cut", text[: text.rindex("\n2 0.2") + 1], "cut short"),
                              ("short", text.replace("1 0.1 0.1 0.1 460", "1 0.1 0.1"), "missing values"),
                              ("word", text.replace("1 0.1 0.1 0.1 460", "1 0.1 0.1 0.1 hot"), "not a number"),
                              ("junk", "hello\n", "not a LAMMPS text dump"),
                              ("no_t", text.replace(" temperature", ""), "has no column 'temperature'")]:
        (tmp_path / name).write_text(body)
        with pytest.raises(ValueError, match=match):
            read_melt_record(tmp_path / name, 1e-5, 3)


def _small(**output):
    return make_scene(bed={"length": 1.0e-3, "width": 0.6e-3, "thickness": 0.2e-3},
                      laser={"path": [[0.8e-3, 0.3e-3], [0.2e-3, 0.3e-3]], "radius": 100e-6},
                      numerics={"cooldown": 1e-3, "output_interval": 1e-4}, output={"figures": False, **output})


def test_melt_record_gives_the_timeseries_without_full_dumps(finished, tmp_path):
    """melt.lammpstrj holds, at every output, the particles at or above the melt-pool threshold:
    the timeseries is the same whether full dump frames come every output, every third, or not
    at all, and the same as the one computed from the full frames themselves."""
    s, out, summary = finished
    every = pd.read_csv(out / "timeseries.csv")
    assert (every["melt_particles"] > 0).any()  # the test can see a difference
    records = read_melt_record(out / "melt.lammpstrj", summary["timestep_s"], summary["particles"])
    assert len(records) == len(every)
    full = read_dump(out / "dump.lammpstrj", summary["timestep_s"])
    for m, f in zip((r.frame(summary["particles"]) for r in records), full):
        on = f.temperature >= s.material.sintering_temperature
        assert m.step == f.step and np.array_equal(np.isfinite(m.temperature), on)
        assert np.array_equal(m.temperature[on], f.temperature[on]) and np.array_equal(m.xyz[on], f.xyz[on])
    # the same case analysed from its full frames alone (an engine without the record)
    (out / "melt.lammpstrj").rename(tmp_path / "melt.lammpstrj")
    try:
        from_frames = Case(out).timeseries()
    finally:
        (tmp_path / "melt.lammpstrj").rename(out / "melt.lammpstrj")
    pd.testing.assert_frame_equal(from_frames, every)

    sparse = case.run(_small(dump_interval=3e-4), tmp_path / "sparse")
    none = case.run(_small(dumps=False), tmp_path / "none")
    auto = case.run(_small(), tmp_path / "auto")  # dump_interval "auto": every output on a bed this small
    base = pd.read_csv(tmp_path / "auto" / "timeseries.csv")
    assert (base["melt_particles"] > 0).any()
    for name in ("sparse", "none"):
        pd.testing.assert_frame_equal(pd.read_csv(tmp_path / name / "timeseries.csv"), base)
    steps = [f.step for f in read_dump(tmp_path / "sparse" / "dump.lammpstrj", sparse["timestep_s"])]
    every_step = [f.step for f in read_dump(tmp_path / "auto" / "dump.lammpstrj", auto["timestep_s"])]
    k = 3 * round(1e-4 / sparse["timestep_s"])
    assert steps == [n for n in every_step if n % k == 0] + ([every_step[-1]] if every_step[-1] % k else [])
    assert not (tmp_path / "none" / "dump.lammpstrj").exists() and none["status"] == "ok"
    # a frame of the sparse dump equals the full dump's frame at that step
    a = {f.step: f for f in read_dump(tmp_path / "auto" / "dump.lammpstrj", auto["timestep_s"])}
    for f in read_dump(tmp_path / "sparse" / "dump.lammpstrj", sparse["timestep_s"]):
        assert np.array_equal(f.temperature, a[f.step].temperature)


@pytest.mark.parametrize("steps,every,n", [(1000, 10, 1662), (1000, 10, 100_000), (1000, 10, 400_000), (990, 10, 300_000),
                                           (1000, 10, 1_000_000), (1001, 7, 250_000), (50, 1, 3_000_000)])
def test_auto_dump_interval_bounds_the_dump_size(steps, every, n):
    """"auto": every output while the frames (the first and the last counted) hold at most
    DUMP_ATOM_FRAMES particle-frames, else the fewest outputs apart that do; the first and last
    frames are written whatever the budget."""
    from slswf.stability import DUMP_ATOM_FRAMES, dump_frames, outputs_per_dump

    k = outputs_per_dump(_small(), 1e-5, steps, every, n)
    outputs = -(-steps // every)
    assert 1 <= k <= outputs
    if dump_frames(steps, k * every) * n > DUMP_ATOM_FRAMES:
        assert k == outputs  # only the first and the last are left
    elif k > 1:
        assert dump_frames(steps, (k - 1) * every) * n > DUMP_ATOM_FRAMES  # the fewest apart that fit
    assert outputs_per_dump(_small(), 1e-5, 1000, 10, 1662) == 1
    assert outputs_per_dump(make_scene(output={"dump_interval": 5e-4}), 1e-5, 1000, 10, 100) == 5
    # with an "auto" output interval an explicit dump interval is taken to the nearest output
    assert outputs_per_dump(make_scene(output={"dump_interval": 5.3e-4}), 1e-5, 1000, 10, 100) == 5


def test_check_table_names_the_dump_cadence_only_where_full_frames_are_spaced_out():
    from slswf.stability import Timestep, table

    base = dict(dt=1e-5, steps_per_output=10, steps=1000, limits=(), binding=None)
    assert table(Timestep(**base, outputs_per_dump=3)).endswith("1000 steps, output every 10, dump every 30")
    assert table(Timestep(**base, outputs_per_dump=1)).endswith("1000 steps, output every 10")
    assert table(Timestep(**base, outputs_per_dump=3, dumps=False)).endswith("1000 steps, output every 10")  # no full frames


def test_a_dump_interval_that_is_not_whole_outputs_is_refused_before_the_bed(tmp_path, monkeypatch):
    from slswf.core.errors import SceneError

    monkeypatch.setenv("SLSWF_CACHE", str(tmp_path / "cache"))  # no bed may be poured for it
    with pytest.raises(SceneError, match=r"output.dump_interval.*whole number of output intervals"):
        case.run(_small(dump_interval=2.5e-4), tmp_path / "c")
    assert not (tmp_path / "c").exists() and not (tmp_path / "cache").exists()


def test_melt_record_keeps_a_particle_that_a_full_frame_rounds_up_to_the_threshold(tmp_path):
    """A full frame writes 10 digits: 456.149999999 K reads back as 456.15, at the threshold. The
    record is cut 1e-9 below it, so the two sources count the same particles."""
    from slswf.effects import record_cut, record_threshold

    s = _small()
    th = record_threshold(s)
    temperature = np.array([th - 1e-9, th - 1e-4, th + 1.0, 300.0])
    ids, xyz, radius = np.arange(1, 5), np.zeros((4, 3)), np.full(4, 5e-5)
    with open(tmp_path / "melt", "w") as fh:
        write_melt_frame(fh, 0, ids, xyz, temperature, record_cut(s))
    with open(tmp_path / "full", "w") as fh:
        write_dump_frame(fh, 0, ids, radius, xyz, temperature)
    (rec,) = read_melt_record(tmp_path / "melt", 1e-5, 4)
    (full,) = read_dump(tmp_path / "full", 1e-5)
    assert (rec.frame(4).temperature >= th).tolist() == (full.temperature >= th).tolist() == [True, False, True, False]


def test_frames_near_reads_only_the_frames_asked_for(finished):
    s, out, summary = finished
    c = Case(out)
    steps = dump_steps(out / "dump.lammpstrj")
    assert steps == [f.step for f in read_dump(out / "dump.lammpstrj", summary["timestep_s"])]
    near = c.frames_near([0.0, 1e9])
    assert [f.step for f in near] == [steps[0], steps[-1]] and "frames" not in c.__dict__
    assert np.array_equal(near[1].temperature, c.frames[-1].temperature)


def test_continuous_bead_needs_one_connected_group_over_the_whole_track():
    from slswf.analysis import Case

    r = np.full(10, 50e-6)
    x = np.arange(10) * 99e-6  # touching (1 % overlap)
    xyz = np.stack([x, np.zeros(10), np.full(10, 50e-6)], axis=1)
    length = float(x[-1])
    assert Case._bead(xyz, r, x, length) == (1, True)
    gap = xyz.copy()
    gap[5:, 0] += 30e-6  # particles 4 and 5 no longer touch: two segments
    assert Case._bead(gap, r, gap[:, 0], length) == (2, False)
    assert Case._bead(xyz, r, x, 2 * length) == (1, False)  # the group ends before the track does
    lifted = xyz.copy()
    lifted[5, 2] += 200e-6  # a particle out of contact leaves a gap along the track too
    assert Case._bead(lifted, r, lifted[:, 0], length)[1] is False


def test_the_bead_is_judged_on_its_own_track(tmp_path):
    """A second, intact line elsewhere does not make a broken first track continuous."""
    from slswf import scene as scene_mod
    from slswf.analysis import Case

    r = 50e-6
    x = np.arange(12) * 99e-6
    first = np.stack([x, np.full(12, 0.2e-3), np.full(12, r)], axis=1)
    first[6:, 0] += 300e-6  # a 300 um gap in the first track
    second = np.stack([x, np.full(12, 0.6e-3), np.full(12, r)], axis=1)
    xyz = np.r_[first, second]
    folder = tmp_path / "c"
    folder.mkdir()
    s = scene_mod.load(None, ["laser.path=[[0.0, 0.2e-3], [1.0e-3, 0.2e-3], [1.0e-3, 0.6e-3], [0.0, 0.6e-3]]", "laser.radius=100e-6"])
    (folder / "scene.toml").write_text(s.to_toml())
    pd.DataFrame({"id": np.arange(1, 25), "x_m": xyz[:, 0], "y_m": xyz[:, 1], "z_m": xyz[:, 2], "radius_m": r, "exposed_area_m2": 0.0,
                  "final_temperature_K": 500.0, "peak_temperature_K": 500.0, "time_of_peak_s": 0.0, "time_fused_s": 0.0}).to_csv(folder / "particles.csv", index=False)
    pd.DataFrame({"time_s": [0.0, 1e-3], "stored_J": 0.0}).to_csv(folder / "ledger.csv", index=False)
    f = Case(folder).fused()
    assert f["particles"] == 24 and f["continuous"] is False and f["segments"] == 2


def test_summary_says_where_the_time_went(finished):
    s, out, summary = finished
    timing = json.loads((out / "summary.json").read_text())["timing"]
    assert set(timing) == {"bed_s", "prepare_s", "engine_s", "analysis_s", "figures_s"}
    assert all(isinstance(v, float) and v >= 0 for v in timing.values()), timing
    # engine_s is timed around the engine's whole call (its run, whose wall time is wall_time_s, and the
    # ledger and particles.csv it writes after): nested intervals, not a ratio of two timings (a ratio
    # failed in CI on a case whose run took 0.026 s and its files 0.13 s)
    assert summary["wall_time_s"] <= timing["engine_s"]
    assert timing["figures_s"] > 0  # figures are drawn by default


def test_figures_can_be_left_out(tmp_path):
    s = make_scene(bed={"length": 1.0e-3, "width": 0.6e-3, "thickness": 0.2e-3},
                   laser={"path": [[0.8e-3, 0.3e-3], [0.2e-3, 0.3e-3]], "radius": 100e-6}, numerics={"cooldown": 1e-3},
                   output={"figures": False})
    summary = case.run(s, tmp_path / "c")
    assert summary["status"] == "ok" and summary["figures"] == [] and not (tmp_path / "c" / "figures").exists()
    assert (tmp_path / "c" / "timeseries.csv").is_file()
    # a case run again into a folder with figures, now without: the emptied figures/ goes too
    d = s.to_dict()
    d["output"]["figures"] = True
    with_figures = from_dict(d)
    assert case.run(with_figures, tmp_path / "c")["figures"] and (tmp_path / "c" / "figures").is_dir()
    (tmp_path / "c" / "figures" / "mine.txt").write_text("a file of the user's")
    case.run(s, tmp_path / "c")
    assert [p.name for p in (tmp_path / "c" / "figures").iterdir()] == ["mine.txt"]  # theirs kept, ours gone
    (tmp_path / "c" / "figures" / "mine.txt").unlink()
    case.run(with_figures, tmp_path / "c")
    assert case.run(s, tmp_path / "c")["figures"] == [] and not (tmp_path / "c" / "figures").exists()


def test_ray_cast_sees_the_highest_sphere_over_each_pixel_across_chunks_and_ties():
    """Against every pixel centre tested against every sphere: the owner is the sphere met highest,
    of equal heights the larger index, whether the spheres fall in one chunk or in several; where
    no sphere covers a pixel, -1. The spheres stand on a lattice with equal heights in pairs
    (exact ties where their discs meet) and at random."""
    from slswf.core.geometry import Grid, ray_cast

    rng = np.random.default_rng(5)
    grid = Grid(h=5e-6, nx=160, ny=100)
    lattice = np.stack(np.meshgrid(np.arange(8), np.arange(5), indexing="ij"), axis=-1).reshape(-1, 2) * 95e-6 + 50e-6
    xyz = np.r_[np.c_[lattice, np.full(len(lattice), 50e-6)],
                np.c_[rng.uniform(0, 0.8e-3, 80), rng.uniform(0, 0.5e-3, 80), rng.uniform(0, 1.5e-4, 80)]]
    r = np.r_[np.full(len(lattice), 50e-6), rng.uniform(20e-6, 60e-6, 80)]
    px, py = np.meshgrid(grid.xc, grid.yc, indexing="ij")
    rho2 = (px.ravel()[:, None] - xyz[:, 0]) ** 2 + (py.ravel()[:, None] - xyz[:, 1]) ** 2
    hit = np.where(rho2 <= r**2, xyz[:, 2] + np.sqrt(np.maximum(r**2 - rho2, 0.0)), -np.inf)  # (pixels, spheres)
    top = hit.max(axis=1)
    tied = (hit == top[:, None]) & np.isfinite(top)[:, None]
    expected = np.where(np.isfinite(top), len(r) - 1 - np.argmax(tied[:, ::-1], axis=1), -1)
    assert (tied.sum(axis=1) > 1).sum() > 10  # the lattice's ties are there
    for chunk in (20000, 7, 1):
        np.testing.assert_array_equal(ray_cast(grid, xyz, r, chunk).ravel(), expected)
    # a chunk whose particles all lie off the grid sees nothing (the sort of the hits raised IndexError)
    off = np.r_[xyz, [[5e-3, 5e-3, 5e-5]]]
    np.testing.assert_array_equal(ray_cast(grid, off, np.r_[r, 50e-6], 1).ravel(), expected)


def test_disc_stamps_give_the_union_area_of_any_subset_and_by_time_the_owners_and_the_surface():
    from slswf.core.geometry import DiscStamps, Grid, disc_union_area

    rng = np.random.default_rng(3)
    grid = Grid(h=5e-6, nx=200, ny=120)
    xyz = np.column_stack([rng.uniform(0, 1e-3, 300), rng.uniform(0, 0.6e-3, 300), rng.uniform(0, 2e-4, 300)])
    r = rng.uniform(20e-6, 60e-6, 300)
    stamps = DiscStamps(grid, xyz, r)
    px, py = np.meshgrid(grid.xc, grid.yc, indexing="ij")
    rho2 = (px.ravel()[:, None] - xyz[:, 0]) ** 2 + (py.ravel()[:, None] - xyz[:, 1]) ** 2  # (pixels, particles)
    inside = rho2 <= r**2
    for frac in (0.0, 0.01, 0.05, 0.1, 0.5, 1.0):  # a few particles' pixels only, or a pass over all (above 1/8)
        chosen = rng.random(300) < frac
        assert stamps.area(chosen) == disc_union_area(grid, xyz[chosen], r[chosen])
        np.testing.assert_array_equal(stamps.mask(chosen).ravel(), inside[:, chosen].any(axis=1))
        assert sorted(stamps.pixels(chosen)) == sorted(stamps.pixel[chosen[stamps.particle]])
    # the areas fused by each time, in one pass: those of `area` at each threshold, to the bit
    times = np.where(rng.random(300) < 0.2, np.nan, rng.uniform(0.0, 1.0, 300))  # NaN: never fused
    at = sorted([-1.0, 0.0, *np.sort(times[np.isfinite(times)])[::17], 0.5, 1.0, 2.0])
    got = stamps.areas_by(times, at)
    assert [float(a).hex() for a in got] == [float(stamps.area(times <= t)).hex() for t in at]
    assert got[0] == 0.0 and got[-1] == stamps.area(np.isfinite(times)) and np.all(np.diff(got) >= 0)
    from slswf.core.geometry import ray_cast

    np.testing.assert_array_equal(stamps.owner(), ray_cast(grid, xyz, r))
    # the local surface by brute force: every pixel centre against every sphere
    hit = np.where(inside, xyz[:, 2] + np.sqrt(np.maximum(r**2 - rho2, 0.0)), -np.inf).max(axis=1)
    expected = np.array([hit[inside[:, i]].max() for i in range(len(r))])
    np.testing.assert_allclose(stamps.local_surface(), expected, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(stamps.mask(chosen).ravel(), inside[:, chosen].any(axis=1))


def test_csv_text_is_what_pandas_writes():
    """particles.csv is written by slswf.core.csvtext (3.5x faster on 1e5 particles): byte for byte
    pandas' to_csv(index=False, float_format="%.10g"), NaN empty, ints, booleans, tiny and huge floats."""
    import pandas as pd

    from slswf.core.csvtext import csv_text

    rng = np.random.default_rng(7)
    n = 500
    cols = {"id": np.arange(1, n + 1), "x_m": rng.normal(0, 1e-4, n), "big": rng.uniform(-1e12, 1e12, n),
            "tiny": rng.uniform(0, 1e-300, n) * rng.integers(0, 2, n), "t_s": np.where(rng.random(n) < 0.4, np.nan, rng.random(n)),
            "flag": rng.random(n) < 0.5, "layer": rng.integers(0, 4, n).astype(np.int32), "whole": np.round(rng.normal(0, 50, n))}
    frame = pd.DataFrame(cols)
    assert csv_text(frame) == frame.to_csv(index=False, float_format="%.10g")
    assert csv_text(cols) == frame.to_csv(index=False, float_format="%.10g")
    assert csv_text(frame.iloc[:0]) == frame.iloc[:0].to_csv(index=False, float_format="%.10g")
    # what the fast path does not do goes to pandas: one column with NaN, quoted names, nullable columns
    for odd in (frame[["t_s"]], frame.rename(columns={"x_m": 'x "m"'}), frame.assign(flag=frame["flag"].astype("boolean"))):
        assert csv_text(odd) == odd.to_csv(index=False, float_format="%.10g")
