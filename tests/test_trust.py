"""Nothing wrong passes as ok: scripts cannot be injected, folders that are not ours are not
written, wrong results fail, bad input is refused (exit 2, one line naming the field) and never
ends in a traceback."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from slswf import case
from slswf.cli import main
from slswf.core.errors import RunError, SceneError

from .conftest import effects, make_scene

SMALL = ["--set", "bed.length=0.6e-3", "--set", "bed.width=0.4e-3", "--set", "bed.thickness=0.2e-3",
         "--set", "laser.radius=100e-6", "--set", "laser.path=[[0.5e-3, 0.2e-3], [0.1e-3, 0.2e-3]]", "--set", "numerics.cooldown=2e-4"]


def refused(res, field):
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.exit_code == 2, res.output + res.stderr
    assert len(lines) == 1 and lines[0].startswith(f"Error: {field}:"), res.stderr


def tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


# --- 1, 2: scripts and manifests -------------------------------------------------------------------

def test_a_newline_in_the_output_folder_is_refused(tmp_path):
    before = tree(tmp_path)
    res = CliRunner().invoke(main, ["sweep", "--power", "2", "--scheduler", "slurm", "--dry-run", "--quiet",
                                    "--out", str(tmp_path / "inj\ntouch pwned\n#"), *SMALL])
    refused(res, "--out")
    assert tree(tmp_path) == before


def test_no_path_in_a_script_comment(tmp_path):
    from slswf.hpc import slurm

    batch = tmp_path / "a batch with spaces"
    text = slurm.batch_script(batch, "x", [0, 1], slurm.SlurmOptions())
    assert not [ln for ln in text.splitlines() if ln.startswith("#") and str(batch) in ln]


@pytest.fixture
def batch(tmp_path):
    res = CliRunner().invoke(main, ["sweep", "--power", "2", "--scheduler", "slurm", "--dry-run", "--quiet",
                                    "--out", str(tmp_path / "b"), *SMALL])
    assert res.exit_code == 0, res.output + res.stderr
    return tmp_path / "b"


@pytest.mark.parametrize("edit,field", [
    (lambda m: m.update(name="x\ntouch pwned"), "manifest.json name"),
    (lambda m: m["slurm"].update(partition="debug\ntouch pwned"), "--partition"),
    (lambda m: m["cases"][0].update(folder="../outside"), "manifest.json cases"),
    (lambda m: m["cases"][0].update(folder="/tmp/elsewhere"), "manifest.json cases"),
])
def test_a_tampered_manifest_is_refused_on_every_read(batch, edit, field):
    path = batch / "manifest.json"
    m = json.loads(path.read_text())
    edit(m)
    path.write_text(json.dumps(m))
    for verb in ("status", "resubmit", "collect", "submit"):
        res = CliRunner().invoke(main, [verb, str(batch)])
        refused(res, field)
    assert not list(batch.glob("resubmit-*.sh"))
    proc = subprocess.run([sys.executable, "-m", "slswf.hpc.task", "--batch", str(batch), "--index", "0"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0 and field.split()[0] in proc.stderr + proc.stdout
    assert not (batch.parent / "outside").exists() and not Path("/tmp/elsewhere").exists()


# --- 3: folders that are not ours, links ---------------------------------------------------------

def test_run_refuses_a_folder_that_is_not_a_case_folder(tmp_path):
    mine = tmp_path / "documents"
    (mine / "figures").mkdir(parents=True)
    (mine / "thesis.tex").write_text("precious")
    (mine / "figures" / "plot.png").write_text("precious")
    res = CliRunner().invoke(main, ["run", "--quiet", "--out", str(mine), *SMALL])
    refused(res, "--out")
    assert (mine / "thesis.tex").read_text() == "precious" and (mine / "figures" / "plot.png").read_text() == "precious"
    assert tree(mine) == {"thesis.tex", "figures", "figures/plot.png"}


def test_rerun_replaces_links_and_keeps_files_it_did_not_write(tmp_path):
    out = tmp_path / "c"
    res = CliRunner().invoke(main, ["run", "--quiet", "--out", str(out), *SMALL])
    assert res.exit_code == 0, res.output + res.stderr
    target = tmp_path / "outside.txt"
    target.write_text("not yours")
    for name in ("bed.json", "scene.toml", "ledger.csv"):
        (out / name).unlink()
        (out / name).symlink_to(target)
    (out / "figures" / "my_notes.png").write_text("mine")
    res = CliRunner().invoke(main, ["run", "--quiet", "--out", str(out), *SMALL])
    assert res.exit_code == 0, res.output + res.stderr
    assert target.read_text() == "not yours"
    assert not (out / "bed.json").is_symlink() and json.loads((out / "bed.json").read_text())
    assert (out / "figures" / "my_notes.png").read_text() == "mine"


# --- 4, 5, 6: wrong results fail ---------------------------------------------------------------

def test_a_beam_narrower_than_the_pixels_is_refused(tmp_path):
    res = CliRunner().invoke(main, ["run", "--quiet", "--out", str(tmp_path / "o"), "--set", "laser.radius=2e-6"])
    refused(res, "laser.radius")
    assert not (tmp_path / "o").exists()


def test_a_narrow_beam_on_a_small_bed_is_resolved_and_exact(tmp_path):
    s = make_scene(bed={"length": 0.3e-3, "width": 0.3e-3, "thickness": 0.15e-3},
                   laser={"radius": 2e-6, "power": 0.05, "path": [[0.1e-3, 0.15e-3], [0.2e-3, 0.15e-3]], "speed": 0.1}, effects=effects("laser"),
                   numerics={"cooldown": 0.0, "output_interval": 1e-4})
    summary = case.run(s, tmp_path / "c")
    assert summary["status"] == "ok", summary.get("error")
    e = summary["energy"]
    assert e["laser_absorbed_J"] / s.material.absorptivity + e["laser_transmitted_J"] == pytest.approx(s.laser.power * s.laser.scan_time, rel=1e-9)


def test_a_ledger_that_does_not_close_fails_the_run():
    s = make_scene()
    from slswf.stability import Timestep

    ts = Timestep(1e-4, 1, 60, (), None)
    e = s.material.absorptivity * s.laser.power * s.laser.scan_time
    good = {"laser_absorbed_J": e, "convection_J": 0.1 * e, "radiation_J": 0.0, "plate_J": 0.0, "stored_J": 0.9 * e, "balance_error": 0.0}
    case.check_energy(good, s, ts, "lammps")
    case.check_energy({**good, "stored_J": (0.9 + 1e-9) * e}, s, ts, "lammps")  # round-off passes
    with pytest.raises(RunError, match="does not close"):
        case.check_energy({**good, "stored_J": (0.9 + 1e-3) * e}, s, ts, "lammps")
    case.check_energy({**good, "stored_J": (0.9 + 1e-4) * e}, s, ts, "liggghts")  # its ledger integrates running means
    with pytest.raises(RunError, match="does not close"):
        case.check_energy({**good, "stored_J": (0.9 + 1e-2) * e}, s, ts, "liggghts")
    with pytest.raises(RunError, match="more than the effect 'laser' can deliver"):
        case.check_energy({**good, "laser_absorbed_J": 1.01 * e, "stored_J": 0.91 * e}, s, ts, "lammps")


def test_temperatures_beyond_any_polymer_fail(hand_bed, tmp_path):
    b = hand_bed([[0.3e-3, 0.2e-3, 50e-6 * 0.99]], [50e-6])
    s = make_scene(bed={"length": 0.6e-3, "width": 0.4e-3, "thickness": 0.2e-3},
                   laser={"power": 1e6, "path": [[0.5e-3, 0.2e-3], [0.1e-3, 0.2e-3]], "radius": 100e-6},
                   effects=effects("laser", "conduction"), numerics={"cooldown": 1e-4})
    summary = case.run(s, tmp_path / "c", bed=b, prepared=case.prepare(s, bed=b))
    assert summary["status"] == "failed" and "numerics.max_temperature" in summary["error"]


def test_an_output_interval_longer_than_the_run_does_not_lengthen_it(tmp_path):
    base = {"bed": {"length": 0.6e-3, "width": 0.4e-3, "thickness": 0.2e-3},
            "laser": {"radius": 100e-6, "path": [[0.5e-3, 0.2e-3], [0.1e-3, 0.2e-3]]}}
    s = make_scene(**base, numerics={"cooldown": 2e-4, "output_interval": 0.05})
    summary = case.run(s, tmp_path / "c")
    assert summary["status"] == "ok", summary.get("error")
    huge = make_scene(**base, numerics={"cooldown": 2e-4, "output_interval": 1e10})  # once past LAMMPS' integers
    assert case.run(huge, tmp_path / "huge")["status"] == "ok"
    assert summary["simulated_time_s"] == pytest.approx(s.total_time, abs=summary["timestep_s"])
    ts = pd.read_csv(tmp_path / "c" / "timeseries.csv")
    assert ts["time_s"].iloc[-1] == pytest.approx(summary["simulated_time_s"]) and ts["melt_particles"].iloc[-1] >= 0
    # an interval that does not divide the run: a shorter last segment, the same end
    s2 = make_scene(**base, numerics={"cooldown": 2e-4, "output_interval": 3e-4})
    summary2 = case.run(s2, tmp_path / "c2")
    assert summary2["simulated_time_s"] == pytest.approx(s2.total_time, abs=summary2["timestep_s"])
    assert summary2["peak_temperature_K"] == pytest.approx(summary["peak_temperature_K"], rel=1e-9)


def test_auto_output_interval_is_a_hundred_outputs_never_every_step(tmp_path):
    """output_interval = "auto": the step is the stable one itself (not shortened to divide an
    interval), at most OUTPUTS_PER_RUN outputs, at least 2 steps apart even when the run has few
    steps; peaks and fused particles do not depend on the cadence (tracked every step)."""
    from slswf.stability import AUTO_SEGMENT_WALL_S, MIN_STEPS_PER_OUTPUT, OUTPUTS_PER_RUN, auto_steps_per_output, estimated_wall

    base = {"bed": {"length": 0.6e-3, "width": 0.4e-3, "thickness": 0.2e-3},
            "laser": {"radius": 100e-6, "path": [[0.5e-3, 0.2e-3], [0.1e-3, 0.2e-3]]}}
    s = make_scene(**base, numerics={"cooldown": 2e-4, "output_interval": "auto"})
    model, ts = case.prepare(s)
    assert ts.dt == pytest.approx(s.numerics.safety_factor * ts.binding.dt_max, rel=1e-12)
    assert ts.steps_per_output == auto_steps_per_output(s.total_time, ts.dt, model.bed.n) >= MIN_STEPS_PER_OUTPUT
    assert len(ts.segments()) <= 2 * OUTPUTS_PER_RUN + 1
    assert auto_steps_per_output(30 * ts.dt, ts.dt) == MIN_STEPS_PER_OUTPUT == 2  # a short run: still not every step
    assert auto_steps_per_output(1e4 * ts.dt, ts.dt) == 100  # 100 outputs, dividing the run
    assert auto_steps_per_output(10007 * ts.dt, ts.dt) == 101  # a prime run: no divisor near, 99 whole segments and one of 8 steps
    assert auto_steps_per_output(10010 * ts.dt, ts.dt) == 91  # the largest divisor of 10010 from 51 to 101: 110 whole segments
    # no segment longer than AUTO_SEGMENT_WALL_S by the cost estimate (checkpoints act between segments)
    n_big = 10**6
    k_big = auto_steps_per_output(1e7 * ts.dt, ts.dt, n_big)
    assert estimated_wall(k_big, 0, n_big) <= AUTO_SEGMENT_WALL_S < estimated_wall(2 * k_big + 2, 0, n_big)
    a = case.run(s, tmp_path / "auto", prepared=(model, ts))
    every = make_scene(**base, numerics={"cooldown": 2e-4, "timestep": ts.dt, "output_interval": ts.dt})
    b = case.run(every, tmp_path / "every", prepared=case.prepare(every, bed=model.bed))
    assert a["status"] == b["status"] == "ok" and a["timestep_s"] == b["timestep_s"]
    assert a["peak_temperature_K"] == pytest.approx(b["peak_temperature_K"], rel=1e-12)
    assert a["fused"]["particles"] == b["fused"]["particles"]
    rows = len(pd.read_csv(tmp_path / "auto" / "timeseries.csv"))
    assert rows == len(ts.segments()) + 1 < len(pd.read_csv(tmp_path / "every" / "timeseries.csv"))
    assert make_scene().numerics.output_interval == 1e-4  # the built-in scene keeps its own
    # a run of no length (no effect on, no cool-down) still gets one step, not a division by zero
    from slswf.model import Model
    from slswf.stability import choose

    idle = make_scene(**base, effects=effects(), numerics={"cooldown": 0.0, "output_interval": "auto"})
    assert choose(Model(idle, model.bed)).steps == 1


# --- 7, 8: sweeps -------------------------------------------------------------------------------

def test_sweep_folders_are_unique_and_exact():
    from slswf import sweeps as sweep

    pts = sweep.grid("4.0000001,4.0000002", "1", [])
    assert len({p.folder_name for p in pts}) == 2
    assert sweep.grid("2,4", "0.5,1", [])[0].folder_name == "power-2_speed-0.5"  # short where exact
    for bad, field in ((("2,2", "1"), "--power"), (("2", "1,1.0"), "--speed"), (("", "1"), "--power")):
        with pytest.raises(SceneError) as err:
            sweep.grid(*bad, [])
        assert err.value.field == field
    res = CliRunner().invoke(main, ["sweep", "--power", "2,2", "--quiet"])
    refused(res, "--power")


def test_one_writer_per_folder(tmp_path):
    from slswf.casefolder import exclusive

    out = tmp_path / "sw"
    with exclusive(out):
        res = CliRunner().invoke(main, ["sweep", "--power", "2", "--quiet", "--out", str(out), *SMALL])
        refused(res, "--out")
        assert "another slswf process" in res.stderr
    res = CliRunner().invoke(main, ["sweep", "--power", "2", "--quiet", "--out", str(out), *SMALL])
    assert res.exit_code == 0, res.output + res.stderr


def test_a_row_from_another_scene_is_not_reported_as_ok(tmp_path):
    out = tmp_path / "sw"
    res = CliRunner().invoke(main, ["sweep", "--power", "2", "--quiet", "--out", str(out), *SMALL])
    assert res.exit_code == 0
    from slswf import scene as scene_mod
    from slswf import sweeps as sweep

    pts = sweep.grid("2", None, [])
    other = sweep.resolve(None, [a for a in SMALL if a != "--set"] + ["environment.convection_coefficient=20"], pts)
    table = sweep.collect(out, pts, other)
    assert table["status"].tolist() == ["failed"] and "another scene" in table["error"].iloc[0]
    assert scene_mod  # the right scene still reads ok
    assert sweep.collect(out, pts, sweep.resolve(None, [a for a in SMALL if a != "--set"], pts))["status"].tolist() == ["ok"]


# --- 9: the bed cache ------------------------------------------------------------------------------

def test_a_corrupt_cached_bed_is_made_again(tmp_path, capfd):
    from slswf.engines.lammps.pour import build

    s = make_scene(bed={"length": 0.4e-3, "width": 0.4e-3, "thickness": 0.15e-3}, seed=4242,
                   laser={"path": [[0.1e-3, 0.2e-3], [0.3e-3, 0.2e-3]]})
    cache = tmp_path / "cache"
    b = build(s, cache=cache)
    xyz = b.xyz.copy()
    data = b.folder / "bed.data"
    data.write_text(data.read_text()[: len(data.read_text()) // 2])  # truncated
    again = build(s, cache=cache)
    assert "corrupt" in capfd.readouterr().err
    np.testing.assert_array_equal(again.xyz, xyz)
    (again.folder / "bed.json").write_text("{ not json")
    assert build(s, cache=cache).n == len(xyz)


# --- 10, 11, 12: input that must be refused --------------------------------------------------------

@pytest.mark.parametrize("args,field", [
    (["--set", "laser.power=true"], "laser.power"),
    (["--set", 'effects.laser="yes"'], "effects.laser"),
    (["--set", "numerics.timestep=0"], "numerics.timestep"),
    (["--set", "numerics.timestep=-1e-5"], "numerics.timestep"),
    (["--set", 'numerics.timestep="fast"'], "numerics.timestep"),
    (["--set", "bed.length=1e300"], "bed.max_particles"),
    (["--set", 'bed.radius_distribution="lognormal"', "--set", "bed.radius_min=50e-6", "--set", "bed.radius_max=50e-6"], "bed.radius_max"),
    (["--set", 'bed.radius_distribution="lognormal"', "--set", "bed.radius_sigma=0.3", "--set", "bed.particle_radius=200e-6"], "bed.particle_radius"),
])
def test_bad_values_are_refused_without_a_traceback(tmp_path, args, field):
    res = CliRunner().invoke(main, ["run", "--quiet", "--out", str(tmp_path / "o"), *args])
    refused(res, field)
    assert not (tmp_path / "o").exists()


def test_unreadable_scene_files(tmp_path):
    binary = tmp_path / "b.toml"
    binary.write_bytes(b"\xff\xfe\x00binary")
    for path in (binary, Path("/dev/zero")):
        res = CliRunner().invoke(main, ["check", str(path)])
        refused(res, "scene")


def test_unwritable_output_and_cache(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    res = CliRunner().invoke(main, ["run", "--quiet", "--out", str(blocker / "sub"), *SMALL])
    refused(res, "--out")
    monkeypatch.setenv("SLSWF_CACHE", str(blocker / "cache"))
    res = CliRunner().invoke(main, ["run", "--quiet", "--out", str(tmp_path / "o"), "--set", "seed=777", *SMALL])
    refused(res, "SLSWF_CACHE")


def test_too_many_steps_names_what_sets_the_step(tmp_path):
    res = CliRunner().invoke(main, ["run", "--quiet", "--out", str(tmp_path / "o"), *SMALL, "--set", "laser.power=1e9",
                                    "--set", "numerics.max_steps=1000"])
    refused(res, "numerics.max_steps")
    assert "radiation" in res.stderr or "laser" in res.stderr
    # an explicit output interval below the stable step sets the step; an explicit step is itself
    for extra, says in ((["--set", "numerics.output_interval=1e-12"], "1000000000 steps of 1e-12 s (the step is numerics.output_interval"),
                        (["--set", "numerics.timestep=1e-300"], "1e+297 steps of 1e-300 s (the step is numerics.timestep)")):
        res = CliRunner().invoke(main, ["run", "--quiet", "--out", str(tmp_path / "o"), *SMALL, *extra])
        refused(res, "numerics.max_steps")
        assert says in res.stderr, res.stderr


# --- the property: random scenes end in exit 0 (ledger closed), 1 (a failed run, said so) or 2 -----

FIELDS = {
    "laser.power": st.one_of(st.floats(-1, 50), st.just(True), st.just("5 W"), st.just("x")),
    "laser.radius": st.one_of(st.floats(1e-7, 5e-4), st.just(0), st.just('"80 um"')),
    "laser.speed": st.one_of(st.floats(-0.1, 5), st.just("0.5")),
    "bed.particle_radius": st.sampled_from([40e-6, 50e-6, 60e-6, -1, 0]),  # a few beds, poured once each
    "bed.temperature": st.one_of(st.floats(-10, 700), st.just('"173 degC"')),
    "numerics.timestep": st.one_of(st.just('"auto"'), st.floats(-1e-4, 1e-3), st.just("true")),
    "numerics.output_interval": st.one_of(st.floats(1e-5, 1), st.just(0)),
    "material.absorptivity": st.floats(-0.5, 1.5),
    "environment.convection_coefficient": st.one_of(st.floats(-10, 1e5), st.just('"10 W/(m2 K)"')),
    "effects.radiation": st.one_of(st.booleans(), st.just('"yes"'), st.just(1)),
    "effects.melting": st.booleans(),
    "bogus.field": st.just(1),
}


@pytest.mark.slow
@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture], derandomize=True)
@given(st.dictionaries(st.sampled_from(sorted(FIELDS)), st.integers(), max_size=3).flatmap(
    lambda d: st.fixed_dictionaries({k: FIELDS[k] for k in d})))
def test_property_random_scenes_never_end_in_a_traceback(tmp_path_factory, values):
    root = tmp_path_factory.mktemp("prop")
    out = root / "case"
    sets = []
    for k, v in values.items():
        text = v if isinstance(v, str) else ("true" if v is True else "false" if v is False else repr(v))
        sets += ["--set", f"{k}={text}"]
    res = CliRunner().invoke(main, ["run", "--quiet", "--out", str(out), *SMALL, *sets])
    assert res.exit_code in (0, 1, 2), (values, res.exception)
    assert res.exception is None or isinstance(res.exception, SystemExit), (values, repr(res.exception))
    assert {p.name for p in root.iterdir()} <= {"case"}  # nothing outside the output folder
    if res.exit_code == 2:
        assert len([ln for ln in res.stderr.splitlines() if ln.strip()]) == 1 and not out.exists()
    else:
        summary = json.loads((out / "summary.json").read_text())
        assert not (out / "traceback.txt").exists(), (out / "traceback.txt").read_text()
        if res.exit_code == 0:
            assert summary["status"] == "ok" and summary["energy"]["balance_error"] < 1e-6
        else:
            assert summary["status"] == "failed" and summary["error"]


def test_a_run_where_nothing_happens_is_ok_and_closes(tmp_path):
    """No source, everything at the preheat: round-off of a few 1e-21 J is not a broken ledger."""
    s = make_scene(bed={"length": 0.6e-3, "width": 0.4e-3, "thickness": 0.2e-3}, laser={"path": [[0.5e-3, 0.2e-3], [0.1e-3, 0.2e-3]]},
                   effects=effects("conduction", "convection", "radiation", "plate"), numerics={"cooldown": 1e-3})
    summary = case.run(s, tmp_path / "c")
    assert summary["status"] == "ok", summary.get("error")
    assert summary["energy"]["balance_error"] < 1e-6


def test_a_vanishing_source_does_not_read_as_an_open_ledger(tmp_path):
    """Found by the property test: absorptivity 5e-18 absorbs 1e-19 J, below the round-off of the
    particles' heat content; the run is ok and its balance error must say the ledger closes."""
    res = CliRunner().invoke(main, ["run", "--quiet", "--out", str(tmp_path / "c"), *SMALL,
                                    "--set", "material.absorptivity=5.108421048501679e-18"])
    assert res.exit_code == 0, res.output + res.stderr
    summary = json.loads((tmp_path / "c" / "summary.json").read_text())
    assert summary["status"] == "ok" and summary["energy"]["balance_error"] < 1e-6, summary["energy"]


@pytest.mark.xfail(strict=True, reason="known, open: a bed at 1 K heated by the 446 K plate closes its ledger to 1.1e-6 of "
                                       "what moved, not 1e-6 (the same on commit 96cae77); found by the property test above")
def test_a_cold_bed_heated_by_its_surroundings_closes_its_ledger(tmp_path):
    """The example the random property test found (hypothesis seed 146171051666928745041443838180652937947):
    no laser to speak of (absorptivity 1.4e-263), a bed at 1 K warmed by the plate, convection and
    radiation. The ledger should close to round-off like every other scene's."""
    res = CliRunner().invoke(main, ["run", "--quiet", "--out", str(tmp_path / "case"), *SMALL, "--set", "effects.melting=false",
                                    "--set", "bed.temperature=1.0", "--set", "material.absorptivity=1.4206811936479635e-263",
                                    # the bed and contacts it was found on (the scene's before the deposited default)
                                    "--set", 'bed.packing="poured"', "--set", "material.contact_radius_ratio=0.4"])
    assert res.exit_code == 0, res.output + res.stderr
    summary = json.loads((tmp_path / "case" / "summary.json").read_text())
    assert summary["energy"]["balance_error"] < 1e-6, summary["energy"]
