"""Bad input: exit status 2, one message naming the field, nothing written."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from slswf.cli import main
from slswf.core.errors import SceneError

BAD = [
    (["--set", "laser.power=-1"], "laser.power"),
    (["--set", 'laser.power="five"'], "laser.power"),
    (["--set", "bed.particle_radius=0"], "bed.particle_radius"),
    (["--set", "laser.path=[[5e-3, 0.5e-3], [0.5e-3, 0.5e-3]]"], "laser.path[0]"),
    (["--set", "effects.latent_heat=true"], "effects.latent_heat"),
    (["--set", "material.colour=1"], "material.colour"),
    (["--set", "numerics.timestep=5e-4"], "numerics.timestep"),
    (["--set", "sintering.critical_force=-1"], "sintering.critical_force"),
    (["--set", 'name="x; shell rm -rf /"'], "name"),
    (["--set", "material.absorptivity=1.5"], "material.absorptivity"),
    (["--set", "numerics.frozen_contacts=true"], "numerics.frozen_contacts"),
    (["--set", "bed.particle_radius=1e-120"], "bed.particle_radius"),  # (r^3 underflowed: a ZeroDivisionError)
    (["--set", 'bed.radius_distribution="lognormal"', "--set", "bed.radius_sigma=2", "--set", "bed.radius_min=49.9999e-6",
      "--set", "bed.radius_max=50.0001e-6"], "bed.radius_sigma"),  # (no radius in range: an IndexError)
    # a column 2.2 largest radii wide, radii 1:100: the deposition leaves spheres overlapping (a RuntimeError)
    (["--set", "bed.length=0.1101e-3", "--set", "bed.width=0.125e-3", "--set", "bed.thickness=16e-3", "--set",
      'bed.radius_distribution="uniform"', "--set", "bed.radius_min=0.5e-6", "--set", "bed.radius_max=50e-6", "--set",
      "bed.particle_radius=25e-6", "--set", "laser.path=[[0.05e-3,0.02e-3],[0.05e-3,0.1e-3]]"], "bed.packing"),
]


@pytest.mark.parametrize("args,field", BAD)
def test_bad_input_exits_2_naming_the_field(tmp_path, args, field):
    out = tmp_path / "case"
    res = CliRunner().invoke(main, ["run", "--quiet", "--out", str(out), *args])
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"Error: {field}:"), res.stderr
    assert not out.exists()


def test_refusals_that_need_no_bed_pour_none(tmp_path, bed_cache):
    """An unstable explicit step (the beam's limit) and an effect the engine cannot run are refused
    before any bed is poured: fast, and nothing written, not even to the bed cache."""
    before = sorted(bed_cache.rglob("*"))
    for args, field in ((["--set", "numerics.timestep=5e-4"], "numerics.timestep"),
                        (["--engine", "reference", "--set", "effects.sintering=true"], "effects.sintering"),
                        (["--engine", "liggghts", "--set", "effects.mechanics=true"], "effects.mechanics")):
        res = CliRunner().invoke(main, ["run", "--quiet", "--out", str(tmp_path / "o"), "--set", "seed=987", *args])
        assert res.exit_code == 2, res.output
        assert res.stderr.startswith(f"Error: {field}:"), res.stderr
    assert sorted(bed_cache.rglob("*")) == before
    assert not (tmp_path / "o").exists()


def test_missing_property_of_an_enabled_effect(tmp_path):
    scene = tmp_path / "s.toml"
    scene.write_text('[material]\npreset = "none"\ndensity = 1000.0\nspecific_heat = 1700.0\nsintering_temperature = 456.0\nconductivity = 0.28\ncontact_radius_ratio = 0.4\nabsorptivity = 0.9\n')
    res = CliRunner().invoke(main, ["run", str(scene), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    assert "material.emissivity" in res.stderr and "radiation" in res.stderr
    assert not (tmp_path / "o").exists()


def test_unreadable_scene_and_bad_toml(tmp_path):
    res = CliRunner().invoke(main, ["check", str(tmp_path / "nope.toml")])
    assert res.exit_code == 2 and "scene" in res.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text("this is = = not toml")
    res = CliRunner().invoke(main, ["check", str(bad)])
    assert res.exit_code == 2 and "not valid TOML" in res.stderr


def test_sweep_bad_grid_value_writes_nothing(tmp_path):
    out = tmp_path / "sw"
    res = CliRunner().invoke(main, ["sweep", "--power", "2,-4", "--out", str(out), "--quiet"])
    assert res.exit_code == 2 and "laser.power" in res.stderr
    assert not out.exists()


@pytest.mark.parametrize("bad,field", [("output.dump_interval=2.5e-4", "output.dump_interval"),
                                       ("numerics.timestep=1e-3", "numerics.timestep")])
def test_sweep_refuses_what_the_scene_shows_before_any_bed(tmp_path, monkeypatch, bad, field):
    monkeypatch.setenv("SLSWF_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "sw"
    res = CliRunner().invoke(main, ["sweep", "--power", "2,4", "--set", bad, "--out", str(out), "--quiet"])
    assert res.exit_code == 2 and res.stderr.startswith(f"Error: {field}:"), res.stderr
    assert not (tmp_path / "cache").exists()  # no bed poured
    assert not any(p for p in out.rglob("*") if not p.name.startswith(".slswf"))  # no case folder, no sweep.csv


def test_units_at_the_edge():
    from slswf import scene

    s = scene.load(None, ['laser.radius="150 um"', 'bed.temperature="170 degC"', 'laser.speed="500 mm/s"'])
    assert s.laser.radius == pytest.approx(150e-6)
    assert s.bed.temperature == pytest.approx(443.15)
    assert s.laser.speed == pytest.approx(0.5)
    with pytest.raises(SceneError, match="laser.radius"):
        scene.load(None, ['laser.radius="150 K"'])


def test_help_explains_units():
    res = CliRunner().invoke(main, ["sweep", "--help"])
    assert "W" in res.output and "m/s" in res.output
    res = CliRunner().invoke(main, ["--help"])
    assert "Table 1" in res.output


def test_console_script_runs_without_ld_library_path(tmp_path):
    """`slswf` finds the mpich wheel's libmpi by itself."""
    env = {"PATH": str(Path(sys.executable).parent) + ":/usr/bin:/bin", "HOME": str(tmp_path)}
    code = "from slswf.engines.lammps.mpi import new_lammps; l = new_lammps(); print(l.version()); l.close()"
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip().isdigit()


def test_cli_engine_choices_are_the_engine_registry():
    """The command line names the engines itself (it imports nothing heavy to answer --help)."""
    from slswf.engines import ENGINES

    run = main.commands["run"]
    choice = next(p for p in run.params if p.name == "engine").type
    assert list(choice.choices) == list(ENGINES)
