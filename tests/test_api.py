"""The Python API (README "Python API"): run, reopen, the same values as the files; sweeps; errors."""
from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure

import slswf
from slswf.analysis import read_dump

SMALL = {"bed.length": 1.0e-3, "bed.width": 0.6e-3, "bed.thickness": 0.2e-3, "laser.radius": "100 um",
         "laser.path": [[0.8e-3, 0.3e-3], [0.2e-3, 0.3e-3]], "numerics.cooldown": 1e-3}


@pytest.fixture(scope="module")
def ran(tmp_path_factory):
    out = tmp_path_factory.mktemp("api") / "c"
    return slswf.run(slswf.load_scene(overrides=SMALL), out, progress=False), out


def test_the_api_names_are_exported_lazily():
    import subprocess
    import sys

    code = "import sys, slswf; assert 'slswf.api' not in sys.modules and 'pandas' not in sys.modules; print(slswf.run.__module__)"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and res.stdout.strip() == "slswf.api", res.stderr
    assert set(slswf.__all__) >= {"load_scene", "run", "sweep", "Case", "Sweep", "SceneError", "RunError"}


def test_load_scene_takes_a_dict_of_fields_strings_a_file_or_tables(tmp_path):
    a = slswf.load_scene(overrides={"laser.power": 4, "laser.radius": "150 um"})
    assert (a.laser.power, a.laser.radius) == (4.0, 150e-6)
    assert slswf.load_scene(overrides=["laser.power=4", 'laser.radius="150 um"']) == a
    assert slswf.load_scene(a.to_dict()) == a and slswf.load_scene(a) == a
    (tmp_path / "s.toml").write_text(a.to_toml())
    assert slswf.load_scene(tmp_path / "s.toml") == a
    assert slswf.load_scene(overrides={"laser.power": np.float64(3.5)}).laser.power == 3.5
    assert slswf.load_scene() == slswf.load_scene(None, {})  # the built-in scene


@pytest.mark.parametrize("overrides, field", [({"laser.pwer": 4}, "laser.pwer"), ({"laser.power": -1}, "laser.power"),
                                              ({"laser.power": "4 kg"}, "laser.power")])
def test_bad_fields_raise_a_scene_error_naming_them(overrides, field):
    with pytest.raises(slswf.SceneError) as e:
        slswf.load_scene(overrides=overrides)
    assert e.value.field == field


def test_run_then_reopen_gives_the_values_on_disk(ran):
    case, out = ran
    again = slswf.Case(out)
    assert again.summary == case.summary == json.loads((out / "summary.json").read_text())
    assert again.ok and again.error is None and again.scene == slswf.load_scene(overrides=SMALL)
    for name, table in (("timeseries", again.timeseries), ("particles", again.particles), ("ledger", again.ledger)):
        pd.testing.assert_frame_equal(table, pd.read_csv(out / f"{name}.csv"))
    s = again.summary
    assert s["peak_temperature_K"] == pytest.approx(again.particles["peak_temperature_K"].max(), rel=1e-9)
    assert s["fused"]["particles"] == int((again.particles["time_fused_s"].notna()).sum())
    assert again.run_info["timestep_s"] == s["timestep_s"]
    assert "peak" in repr(again) and str(out) in repr(again)


def test_frames_are_the_dump_with_the_fused_flag(ran):
    case, out = ran
    frames = list(case.frames())
    dump = read_dump(out / "dump.lammpstrj", case.summary["timestep_s"])
    assert len(frames) == len(dump) > 2
    for df, f in zip(frames, dump):
        assert list(df.columns[:7]) == ["id", "x_m", "y_m", "z_m", "radius_m", "temperature_K", "fused"]
        np.testing.assert_array_equal(df["temperature_K"].to_numpy(), f.temperature)
        assert df.attrs["step"] == f.step and df.attrs["time_s"] == pytest.approx(f.time)
    counts = [int(df["fused"].sum()) for df in frames]
    assert counts == sorted(counts) and counts[0] == 0  # fused is for good, and nothing is fused at t = 0
    assert counts[-1] == case.summary["fused"]["particles"]
    u = case.universe()
    assert len(u.trajectory) == len(frames) and len(u.atoms) == case.summary["particles"]


def test_plots_return_the_figures_the_case_wrote(ran):
    case, out = ran
    written = sorted(p.stem for p in (out / "figures").glob("*.png"))
    assert sorted(case.plot.names()) == written and "absorption_vs_depth" in written  # the laser effect's own figure
    for name in case.plot.names():
        fig = getattr(case.plot, name)()
        assert isinstance(fig, Figure) and fig.axes
    with pytest.raises(AttributeError, match="no figure 'bogus'.*temperature_field"):
        case.plot.bogus()


def test_a_failed_run_raises_or_is_returned(tmp_path):
    bad = {**SMALL, "numerics.max_temperature": 800}  # the beam heats this bed to about 1000 K
    with pytest.raises(slswf.RunError, match="max_temperature"):
        slswf.run(slswf.load_scene(overrides=bad), tmp_path / "f", progress=False)
    case = slswf.Case(tmp_path / "f")
    assert not case.ok and "max_temperature" in case.error and "failed" in repr(case)
    with pytest.raises(FileNotFoundError, match="failed"):
        case.timeseries
    with pytest.raises(slswf.RunError):
        case.plot.temperature_vs_time()
    assert not slswf.run(slswf.load_scene(overrides=bad), tmp_path / "f", progress=False, check=False).ok


def test_opening_what_is_not_a_case_or_sweep_says_so(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a case folder"):
        slswf.Case(tmp_path)
    with pytest.raises(FileNotFoundError, match="not a finished sweep"):
        slswf.Sweep(tmp_path)


def test_a_refused_run_writes_nothing(tmp_path):
    with pytest.raises(slswf.SceneError) as e:
        slswf.run(overrides={**SMALL, "numerics.timestep": 1.0}, out=tmp_path / "x", progress=False)
    assert e.value.field == "numerics.timestep" and not (tmp_path / "x").exists()


def test_sweep_round_trip(tmp_path):
    sw = slswf.sweep(overrides=SMALL, power=[2, 5], speed=np.array([1.0]), out=tmp_path / "s", progress=False)
    pd.testing.assert_frame_equal(sw.table, pd.read_csv(tmp_path / "s" / "sweep.csv"))
    assert [c.folder.name for c in sw.cases] == ["power-2_speed-1", "power-5_speed-1"]
    hot = sw.case(power_W=5, speed_m_s=1)
    row = sw.table.set_index("power_W").loc[5.0]
    assert hot.summary["peak_temperature_K"] == pytest.approx(row["peak_temperature_K"], rel=1e-7)
    assert hot.summary["fused"]["particles"] == row["fused_particles"]
    assert isinstance(sw.plot.fused_regions(), Figure) and isinstance(sw.plot.power_speed_map(), Figure)
    assert isinstance(sw.plot.temperature_fields(), Figure) and isinstance(sw.plot.absorption_vs_depth(), Figure)
    assert slswf.Sweep(tmp_path / "s").table.equals(sw.table) and "2 ok" in repr(sw)
    with pytest.raises(slswf.SceneError) as e:
        slswf.sweep(overrides=SMALL, power=[2, 2], out=tmp_path / "t", progress=False)
    assert e.value.field == "--power" and not (tmp_path / "t").exists()
    with pytest.raises(slswf.SceneError):
        slswf.sweep(overrides=SMALL, grid={"laser.radius": "100 um"}, out=tmp_path / "t", progress=False)


@pytest.mark.parametrize("how", ["path", "module"])
def test_a_script_without_a_main_guard_sweeps_on_two_processes(tmp_path, how):
    """Spawned workers would import the script again (by its path, or by its name under -m) and run
    it once more per worker."""
    import subprocess
    import sys

    (tmp_path / "study.py").write_text(
        "import slswf\n"
        "print('the script ran')\n"
        f"sw = slswf.sweep(overrides={SMALL!r}, power=[2, 5], out='sw', jobs=2, progress=False)\n"
        "print(list(sw.table['status']))\n")
    cmd = [sys.executable, "study.py"] if how == "path" else [sys.executable, "-m", "study"]
    res = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert res.stdout.count("the script ran") == 1 and "['ok', 'ok']" in res.stdout, res.stdout + res.stderr


def test_numpy_values_and_bad_override_types():
    path = np.array([[0.8e-3, 0.3e-3], [0.2e-3, 0.3e-3]])
    s = slswf.load_scene(overrides={**SMALL, "laser.path": path, "laser.power": np.float32(4.5)})
    assert s.laser.path == [(0.8e-3, 0.3e-3), (0.2e-3, 0.3e-3)] and s.laser.power == 4.5
    for bad in (5, [4]):
        with pytest.raises(slswf.SceneError) as err:
            slswf.load_scene(overrides=bad)
        assert err.value.field == "overrides"


def test_a_sweep_lists_a_case_that_never_finished_as_failed(tmp_path):
    (tmp_path / "done").mkdir()
    (tmp_path / "done" / "summary.json").write_text(json.dumps({"status": "ok", "error": None}))
    (tmp_path / "killed").mkdir()  # no summary.json: the run was killed
    pd.DataFrame({"power_W": [2.0, 5.0], "speed_m_s": [0.5, 0.5], "status": ["ok", "failed"],
                  "case_dir": ["done", "killed"]}).to_csv(tmp_path / "sweep.csv", index=False)
    done, killed = slswf.Sweep(tmp_path).cases
    assert done.ok and not killed.ok and "did not finish" in killed.error
    assert slswf.Sweep(tmp_path).case(power_W=5.0000000001, speed_m_s=0.5).folder == tmp_path / "killed"
