"""Checkpoints: a case killed (kill -9) or signalled (SIGUSR1, as Slurm does before the time limit)
mid-way continues from its last checkpoint on a rerun and gives what an uninterrupted run gives,
on a frozen bed with latent heat and on a moving bed with sintering bonds; a checkpoint of
another scene is not continued; engines without checkpoints refuse the setting."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from slswf.cli import main
from slswf.deck import resume_deck
from slswf.engines.lammps.engine import truncate_dump

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SMALL = ["--set", "bed.length=0.8e-3", "--set", "bed.width=0.5e-3", "--set", "bed.thickness=0.2e-3",
         "--set", "laser.radius=100e-6", "--set", "laser.path=[[0.7e-3, 0.25e-3], [0.1e-3, 0.25e-3]]",
         "--set", "numerics.cooldown=1e-2"]
MELTING = [str(EXAMPLES / "pa12_melting.toml"), *SMALL]  # latent heat: the enthalpy is state too
EVERY_OUTPUT = ["--set", "numerics.checkpoint_interval=0"]


def slswf_process(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "slswf.cli", "run", "--quiet", *args],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def stop_at_segment(proc: subprocess.Popen, folder: Path, segment: int, sig: int, timeout: float = 300) -> int:
    """Send `sig` once the checkpoint of `segment` exists (or, without one, once the dump does)."""
    state = folder / "checkpoint" / "state.json"
    t0 = time.time()
    while proc.poll() is None and time.time() - t0 < timeout:
        try:
            if json.loads(state.read_text())["segment"] >= segment:
                break
        except (OSError, ValueError, KeyError):
            pass
        time.sleep(0.001)
    assert proc.poll() is None, f"the run ended before segment {segment}: {proc.stderr.read()}"
    os.kill(proc.pid, sig)
    proc.wait(timeout=120)
    return proc.returncode


def run_in_process(args: list[str], out: Path) -> dict:
    res = CliRunner().invoke(main, ["run", "--quiet", *args, "--out", str(out)])
    assert res.exit_code == 0, res.output + res.stderr
    return json.loads((out / "summary.json").read_text())


def assert_same_run(a: Path, b: Path, rel: float = 0.0) -> None:
    """Every per-particle, ledger and time-series value to `rel` (0: bit for bit as written), the
    dump frames, the summary."""
    for name in ("particles.csv", "ledger.csv", "timeseries.csv"):
        x, y = pd.read_csv(a / name), pd.read_csv(b / name)
        assert list(x.columns) == list(y.columns) and x.shape == y.shape, name
        xv, yv = x.to_numpy(float), y.to_numpy(float)
        assert np.array_equal(np.isnan(xv), np.isnan(yv)), name
        ok = ~np.isnan(xv)
        assert np.all(np.abs(xv[ok] - yv[ok]) <= rel * np.maximum(np.abs(xv[ok]), 1e-300)), name
    for name in ("dump.lammpstrj", "melt.lammpstrj"):
        assert (a / name).read_text() == (b / name).read_text(), name
    sa, sb = (json.loads((p / "summary.json").read_text()) for p in (a, b))
    assert sb["status"] == "ok", sb["error"]
    for k in ("peak_temperature_K", "time_of_peak_s", "fused", "energy", "melt"):
        if k in sa:
            assert sb[k] == (pytest.approx(sa[k], rel=rel) if rel else sa[k]), k


@pytest.mark.parametrize("dumps", [[], ["--set", "output.dump_interval=7e-4"]], ids=["dump-every-output", "dump-every-7th"])
def test_kill_9_mid_run_then_rerun_equals_an_uninterrupted_run(tmp_path, dumps):
    whole = tmp_path / "whole"
    run_in_process([*MELTING, *dumps], whole)
    cut = tmp_path / "cut"
    rc = stop_at_segment(slswf_process([*MELTING, *dumps, *EVERY_OUTPUT, "--out", str(cut)]), cut, 30, signal.SIGKILL)
    assert rc == -signal.SIGKILL
    assert not (cut / "summary.json").exists() and (cut / "checkpoint" / "restart.lammps").is_file()
    step = json.loads((cut / "checkpoint" / "state.json").read_text())["step"]
    res = CliRunner().invoke(main, ["run", "--quiet", *MELTING, *dumps, *EVERY_OUTPUT, "--out", str(cut)])
    assert res.exit_code == 0 and "continued from the checkpoint at step" in res.output, res.output + res.stderr
    info = json.loads((cut / "run.json").read_text())
    assert info["resumed_from_step"] >= step > 0
    assert_same_run(whole, cut)
    assert not (cut / "checkpoint").exists()  # a finished case keeps no checkpoint


def test_sigusr1_checkpoints_and_stops_and_a_rerun_continues(tmp_path):
    # a cooldown long enough (about 1300 steps) that the signal lands in the run: SMALL's run
    # takes under 0.1 s, about the time it took for the signal to follow its first dump frame
    longer = [*SMALL, "--set", "numerics.cooldown=6e-2"]
    whole = tmp_path / "whole"
    run_in_process(longer, whole)
    cut = tmp_path / "cut"
    proc = slswf_process([*longer, "--out", str(cut)])  # no interval: the signal alone asks for the checkpoint
    dump, t0 = cut / "dump.lammpstrj", time.time()
    while proc.poll() is None and time.time() - t0 < 300:  # the run is past its second output
        if dump.exists() and dump.read_bytes().count(b"ITEM: TIMESTEP") >= 2:
            break
        time.sleep(0.001)
    assert proc.poll() is None, f"the run ended before its second output: {proc.stderr.read()}"
    proc.send_signal(signal.SIGUSR1)
    proc.wait(timeout=120)
    summary = json.loads((cut / "summary.json").read_text())
    assert proc.returncode == 1 and summary["status"] == "failed", summary
    assert summary["error"].startswith("interrupted by SIGUSR1") and "continue from it" in summary["error"]
    assert summary["checkpoint"]["step"] > 0 and summary["checkpoint"]["folder"] == "checkpoint"
    run_in_process(longer, cut)
    assert json.loads((cut / "run.json").read_text())["resumed_from_step"] == summary["checkpoint"]["step"]
    assert_same_run(whole, cut)


def test_a_signal_after_the_engine_lets_the_case_finish_and_keeps_nothing_to_continue(tmp_path, monkeypatch):
    """SIGUSR1 during the analysis (figures): the case is written whole and ok, no checkpoint is
    left, and the caller is told to stop (slswf.Interrupted) with the folder."""
    import slswf
    from slswf import case as case_mod

    drawn = case_mod.case_figures

    def figures_then_signal(case, series, skip):
        os.kill(os.getpid(), signal.SIGUSR1)  # recorded, not fatal
        return drawn(case, series, skip)

    monkeypatch.setattr(case_mod, "case_figures", figures_then_signal)
    out = tmp_path / "c"
    with pytest.raises(slswf.Interrupted, match="after the case finished") as stop:
        slswf.run(slswf.load_scene(overrides=["numerics.checkpoint_interval=0", *[a for a in SMALL if a != "--set"]]), out,
                  progress=False)
    assert stop.value.folder == out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "ok" and not (out / "checkpoint").exists()
    assert (out / "figures" / "temperature_field.png").is_file()


def test_a_checkpoint_of_another_scene_is_not_continued(tmp_path):
    cut = tmp_path / "cut"
    stop_at_segment(slswf_process([*SMALL, *EVERY_OUTPUT, "--set", "laser.power=5", "--out", str(cut)]), cut, 20,
                    signal.SIGKILL)
    four = [*SMALL, *EVERY_OUTPUT, "--set", "laser.power=4"]  # a value of the deck
    run_in_process(four, cut)
    assert json.loads((cut / "run.json").read_text())["resumed_from_step"] is None
    run_in_process(four, tmp_path / "whole")
    assert_same_run(tmp_path / "whole", cut)
    # a value that is in no deck line (the fusion criterion) also starts the case again
    stop_at_segment(slswf_process([*SMALL, *EVERY_OUTPUT, "--out", str(cut)]), cut, 20, signal.SIGKILL)
    run_in_process([*SMALL, *EVERY_OUTPUT, "--set", "material.sintering_temperature=470"], cut)
    assert json.loads((cut / "run.json").read_text())["resumed_from_step"] is None


@pytest.mark.slow
def test_a_moving_bed_with_sintering_bonds_resumes_exactly(tmp_path):
    """Mechanics: positions, velocities, contact history and bonds come back from the LAMMPS
    restart; every segment of a moving bed starts with a full setup so that the uninterrupted
    run does what the resumed one does."""
    args = [*SMALL[:-2], "--set", "numerics.cooldown=2e-3", "--set", "effects.mechanics=true",
            "--set", "effects.sintering=true", "--set", "numerics.output_interval=2e-4"]
    whole = tmp_path / "whole"
    run_in_process(args, whole)
    assert len(pd.read_csv(whole / "bonds.csv")) > 0
    cut = tmp_path / "cut"
    stop_at_segment(slswf_process([*args, *EVERY_OUTPUT, "--out", str(cut)]), cut, 8, signal.SIGKILL)
    state = json.loads((cut / "checkpoint" / "state.json").read_text())
    run_in_process([*args, *EVERY_OUTPUT], cut)
    assert_same_run(whole, cut)
    bonds_a, bonds_b = pd.read_csv(whole / "bonds.csv"), pd.read_csv(cut / "bonds.csv")
    assert bonds_a.equals(bonds_b)
    assert (bonds_b["time_s"] <= state["time_s"]).any(), "no bond was formed before the checkpoint: a weak test"


@pytest.mark.parametrize("engine", ["reference", "liggghts"])
def test_engines_without_checkpoints_refuse_the_interval(tmp_path, engine):
    res = CliRunner().invoke(main, ["run", "--quiet", "--engine", engine, *SMALL, *EVERY_OUTPUT, "--out", str(tmp_path / "c")])
    assert res.exit_code == 2, res.output
    assert "numerics.checkpoint_interval" in res.stderr and "writes no checkpoints" in res.stderr
    assert not (tmp_path / "c").exists()


def test_truncate_dump_keeps_the_frames_before_the_step(tmp_path):
    frames = "".join(f"ITEM: TIMESTEP\n{s}\nITEM: NUMBER OF ATOMS\n1\nITEM: ATOMS id\n1\n" for s in (0, 10, 20, 30))
    dump = tmp_path / "dump.lammpstrj"
    dump.write_text(frames)
    truncate_dump(dump, 20)
    assert dump.read_text() == frames[:frames.index("ITEM: TIMESTEP\n20\n")]
    truncate_dump(dump, 99)  # nothing at or after: unchanged
    assert dump.read_text().count("ITEM: TIMESTEP") == 2


def test_resume_deck_reads_the_restart_and_sets_no_initial_temperature():
    deck = ("units           si\natom_style      sphere 1\nboundary        f f f\nread_data       bed.data\n"
            "fix             thermal all property/atom temperature heatflow ghost yes\nset             group all temperature 443\n"
            "dump_modify     field colname c_T[1] temperature sort id\n")
    out = resume_deck(deck, "checkpoint/restart.lammps")
    assert out.splitlines() == ["read_restart    checkpoint/restart.lammps",
                                "fix             thermal all property/atom temperature heatflow ghost yes",
                                "dump_modify     field colname c_T[1] temperature sort id append yes"]
    with pytest.raises(ValueError, match="does not recognise"):
        resume_deck("units si\n", "x")


def test_only_a_whole_checkpoint_of_this_run_is_continued(tmp_path):
    from slswf.engines import checkpoint

    state = {"key": "k", "segment": 3, "step": 30, "time_s": 3e-3, "rows": [], "wall_time_s": 1.0, "engine": {}, "works": []}
    d = tmp_path / checkpoint.FOLDER
    d.mkdir()
    (d / checkpoint.STATE).write_text(json.dumps(state))
    assert checkpoint.load(tmp_path, "k") is None  # no restart file beside it
    (d / checkpoint.RESTART).write_bytes(b"restart")
    assert checkpoint.load(tmp_path, "k")["step"] == 30 and checkpoint.load(tmp_path, "other") is None
    for bad in ("[]", "{", json.dumps({k: v for k, v in state.items() if k != "rows"})):
        (d / checkpoint.STATE).write_text(bad)
        assert checkpoint.load(tmp_path, "k") is None, bad
    checkpoint.remove(tmp_path)
    assert not d.exists()
