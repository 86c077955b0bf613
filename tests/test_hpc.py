"""HPC: batch script, status parsing and resubmission (golden files, a fake scheduler); a real
single-node Slurm end to end (scripts/slurm-up.sh, started by .ci/run); 2 MPI ranks against 1."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

from slswf.cli import main
from slswf.hpc import slurm

from .conftest import rerun_on_two_ranks

GOLDEN = Path(__file__).parent / "golden"
SMALL = ["--set", "bed.length=0.8e-3", "--set", "bed.width=0.5e-3", "--set", "bed.thickness=0.2e-3",
         "--set", "laser.radius=100e-6", "--set", "laser.path=[[0.7e-3, 0.25e-3], [0.1e-3, 0.25e-3]]",
         "--set", "numerics.cooldown=3e-4"]


def normalise(text: str, batch: Path) -> str:
    return text.replace(str(batch), "<BATCH>").replace(sys.executable, "<PYTHON>")


def check_golden(name: str, text: str):
    path = GOLDEN / name
    if os.environ.get("SLSWF_UPDATE_GOLDEN"):
        path.write_text(text)
    assert text == path.read_text()


def test_batch_script_golden(tmp_path):
    opts = slurm.SlurmOptions(partition="debug", time="00:30:00", account="sls-lab", ranks=1)
    check_golden("submit_array.sh", normalise(slurm.batch_script(tmp_path, "pa12-table1", [0, 1, 2, 3, 4, 5], opts), tmp_path))
    two = slurm.SlurmOptions(ranks=2)
    text = normalise(slurm.batch_script(tmp_path, "pa12-table1", [1, 4], two), tmp_path)
    assert "#SBATCH --array=1,4" in text and "#SBATCH --ntasks=2" in text and "mpiexec" in text and " -n 2 " in text
    assert "--partition" not in text and "--account" not in text
    # the command line itself: executable first, then module and arguments (cf. atomate2's bug)
    exec_line = [ln for ln in text.splitlines() if ln.startswith("exec ")][0].split()
    assert exec_line[1].endswith("mpiexec") and exec_line[4] == "<PYTHON>" and exec_line[5:7] == ["-m", "slswf.hpc.task"]


def test_options_are_validated_before_they_reach_a_script():
    from slswf.core.errors import SceneError

    for bad, field in ((dict(partition="debug; rm -rf /"), "--partition"), (dict(account="a b"), "--account"),
                       (dict(time="1h"), "--time"), (dict(ranks=0), "--ranks")):
        with pytest.raises(SceneError) as err:
            slurm.SlurmOptions(**bad).validate()
        assert err.value.field == field


def test_parsers():
    assert slurm.parse_sbatch("1234\n") == "1234"
    assert slurm.parse_sbatch("1234;cluster\n") == "1234"
    with pytest.raises(RuntimeError):
        slurm.parse_sbatch("sbatch: error: Batch job submission failed")
    out = (GOLDEN / "squeue_r.txt").read_text()
    assert slurm.parse_squeue(out) == {"17_0": "RUNNING", "17_1": "RUNNING", "17_2": "PENDING", "17_3": "PENDING"}
    assert slurm.array_spec([0, 1, 2]) == "0-2" and slurm.array_spec([3, 1]) == "1,3" and slurm.array_spec([5]) == "5"


class FakeSlurm:
    """Records commands; answers sbatch with increasing job ids and squeue from a dict."""

    def __init__(self):
        self.calls, self.next_id, self.queue = [], 100, ""

    def __call__(self, cmd, **kw):
        self.calls.append((cmd, kw.get("cwd")))
        if cmd[0] == "sbatch":
            self.next_id += 1
            return subprocess.CompletedProcess(cmd, 0, f"{self.next_id}\n", "")
        return subprocess.CompletedProcess(cmd, 0, self.queue, "")


def test_status_and_resubmit_with_a_fake_scheduler(tmp_path):
    fake = FakeSlurm()
    res = CliRunner().invoke(main, ["sweep", "--scheduler", "slurm", "--dry-run", "--quiet", "--out", str(tmp_path),
                                    "--power", "2,5", "--speed", "0.5,1", *SMALL])
    assert res.exit_code == 0, res.output + res.stderr
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert [c["index"] for c in manifest["cases"]] == [0, 1, 2, 3]
    for c in manifest["cases"]:
        assert {p.name for p in (tmp_path / c["folder"]).iterdir()} >= {"scene.toml", "in.lammps", "bed.data"}
    sched = slurm.Scheduler(fake)
    job = slurm.submit(tmp_path, scheduler=sched)
    assert job == "101" and fake.calls[-1] == (["sbatch", "--parsable", "submit.sh"], str(tmp_path))
    fake.queue = "101_0|RUNNING\n101_1|PENDING\n"
    (tmp_path / manifest["cases"][2]["folder"] / "summary.json").write_text(json.dumps({"status": "ok"}))
    (tmp_path / manifest["cases"][3]["folder"] / "summary.json").write_text(json.dumps({"status": "failed", "error": "boom"}))
    st = {r["index"]: r["state"] for r in slurm.status(tmp_path, sched)}
    assert st == {0: "RUNNING", 1: "PENDING", 2: "ok", 3: "failed"}
    fake.queue = ""  # 0 and 1 finished without a summary: missing
    job2, todo = slurm.resubmit(tmp_path, sched)
    assert todo == [0, 1, 3] and job2 == "102"
    script = (tmp_path / "resubmit-1.sh").read_text()
    check_golden("resubmit.sh", normalise(script, tmp_path))
    st = {r["index"]: r["job"] for r in slurm.status(tmp_path, sched)}
    assert st == {0: "102_0", 1: "102_1", 2: "101_2", 3: "102_3"}


def test_status_of_a_folder_that_is_no_batch(tmp_path):
    res = CliRunner().invoke(main, ["status", str(tmp_path)])
    assert res.exit_code == 2 and "not an slswf batch folder" in res.stderr


# --- real Slurm --------------------------------------------------------------------------------

def _slurm_ready() -> str | None:
    if shutil.which("sbatch") is None:
        return "sbatch not found: start a single-node Slurm with scripts/slurm-up.sh (.ci/run does)"
    res = subprocess.run(["sinfo", "-h", "-o", "%T"], capture_output=True, text=True)
    if res.returncode != 0 or not res.stdout.strip():
        return f"Slurm is installed but not answering: {res.stderr.strip()} (run scripts/slurm-up.sh)"
    return None


needs_slurm = pytest.mark.skipif(_slurm_ready() is not None, reason=_slurm_ready() or "")


def _wait(batch: Path, timeout: float = 600) -> list[dict]:
    t0 = time.time()
    while time.time() - t0 < timeout:
        rows = slurm.status(batch)
        if all(r["state"] in ("ok", "failed", "missing") for r in rows):
            return rows
        time.sleep(1)
    raise AssertionError(f"batch not done after {timeout} s: {rows}")


@needs_slurm
@pytest.mark.slow
def test_real_slurm_two_by_two_with_a_failing_case(tmp_path):
    batch = tmp_path / "batch"
    run = CliRunner().invoke
    res = run(main, ["sweep", "--scheduler", "slurm", "--dry-run", "--quiet", "--out", str(batch),
                     "--power", "2,5", "--speed", "0.5,1", *SMALL])
    assert res.exit_code == 0, res.output + res.stderr
    victim = batch / json.loads((batch / "manifest.json").read_text())["cases"][1]["folder"] / "bed.data"
    good = victim.read_bytes()
    victim.write_text("not a data file\n")  # this case must fail on the compute node
    t0 = time.time()
    res = run(main, ["submit", str(batch)])  # the dry-run batch's own submit.sh
    assert res.exit_code == 0 and "submitted job" in res.output, res.output
    rows = _wait(batch)
    t_first = time.time() - t0
    states = {r["index"]: r["state"] for r in rows}
    assert states == {0: "ok", 1: "failed", 2: "ok", 3: "ok"}, rows
    res = run(main, ["status", str(batch)])
    assert res.exit_code == 1 and "failed" in res.output and "cannot load the case folder" in res.output
    victim.write_bytes(good)
    t0 = time.time()
    res = run(main, ["resubmit", str(batch)])
    assert "cases 1" in res.output, res.output
    assert all(r["state"] == "ok" for r in _wait(batch))
    t_second = time.time() - t0
    res = run(main, ["collect", str(batch)])
    assert res.exit_code == 0, res.output
    table = pd.read_csv(batch / "sweep.csv")
    assert len(table) == 4 and (table["status"] == "ok").all()
    assert (batch / "figures" / "power_speed_map.png").exists()
    print(f"real Slurm: 4 cases in {t_first:.1f} s, resubmitted 1 in {t_second:.1f} s")


# --- MPI ranks -----------------------------------------------------------------------------------

@pytest.mark.slow
def test_two_ranks_give_the_result_of_one(tmp_path):
    res = CliRunner().invoke(main, ["run", "--quiet", "--out", str(tmp_path / "one"), *SMALL])
    assert res.exit_code == 0, res.output + res.stderr
    two = tmp_path / "two"
    rerun_on_two_ranks(tmp_path / "one", two)
    a = json.loads((tmp_path / "one" / "summary.json").read_text())
    b = json.loads((two / "summary.json").read_text())
    assert b["status"] == "ok" and b["ranks"] == 2 and a["ranks"] == 1
    assert b["peak_temperature_K"] == pytest.approx(a["peak_temperature_K"], rel=1e-9)
    assert b["fused"]["particles"] == a["fused"]["particles"]
    assert b["energy"]["stored_J"] == pytest.approx(a["energy"]["stored_J"], rel=1e-9)
    # the side records are each rank's share, summed over the ranks
    scale = a["energy"]["laser_absorbed_J"]
    for term in ("laser_transmitted_J", "laser_reflected_J", "laser_outside_J"):
        assert b["energy"][term] == pytest.approx(a["energy"][term], rel=1e-9, abs=1e-12 * scale), term
    assert b["energy"]["laser_reflected_J"] > 0
    ta, tb = pd.read_csv(tmp_path / "one" / "particles.csv"), pd.read_csv(two / "particles.csv")
    assert (tb["peak_temperature_K"] - ta["peak_temperature_K"]).abs().max() < 1e-9 * ta["peak_temperature_K"].max()


def test_a_frozen_bed_that_sinters_gives_on_two_ranks_the_result_of_one(tmp_path):
    """Sintering on a frozen bed: create_bonds between segments rebuilds LAMMPS' special lists,
    which drops every ghost atom, and a run without setup then left each rank without the ghost
    copies its contacts read ("not within this rank's reach" at the first output with a bond, on
    2 ranks). The run after an effect's command sets up again."""
    args = [*SMALL, "--set", "effects.sintering=true", "--set", "numerics.output_interval=2e-4"]
    res = CliRunner().invoke(main, ["run", "--quiet", "--out", str(tmp_path / "one"), *args])
    assert res.exit_code == 0, res.output + res.stderr
    a = json.loads((tmp_path / "one" / "summary.json").read_text())
    b = rerun_on_two_ranks(tmp_path / "one", tmp_path / "two")
    assert b["status"] == "ok" and b["ranks"] == 2, b.get("error")
    assert a["sintering"]["bonds"] > 0 and b["sintering"] == a["sintering"]
    assert b["peak_temperature_K"] == pytest.approx(a["peak_temperature_K"], rel=1e-9)
    assert b["energy"]["stored_J"] == pytest.approx(a["energy"]["stored_J"], rel=1e-9)


ON_RANK_1 = """
import os, runpy, signal, sys
from slswf.effects.convection import Convection
real = Convection.law
def law(self, model):
    rate, calls = real(self, model), [0]
    def wrapped(s):
        calls[0] += 1
        if {when} and os.environ.get("PMI_RANK") == "1":
            {do}
        return rate(s)
    return wrapped
Convection.law = law
sys.argv = ["slswf.hpc.task", sys.argv[1]]
{run}
"""
RUN_TASK = 'runpy.run_module("slswf.hpc.task", run_name="__main__")'
FAIL_ON_RANK_1 = ON_RANK_1.format(when="calls[0] > 5", do='raise ZeroDivisionError("a law\'s bug on rank 1")', run=RUN_TASK)
CTRL_C_ON_RANK_1 = ON_RANK_1.format(
    when="calls[0] == 6", do="os.kill(os.getpid(), signal.SIGINT)  # a Ctrl-C that reaches rank 1 only",
    run=f"""try:
    {RUN_TASK}
except KeyboardInterrupt:
    print(f"rank {{os.environ.get('PMI_RANK')}}: KeyboardInterrupt", flush=True)
    sys.exit(130)""")


def _on_two_ranks(tmp_path: Path, script: str) -> tuple[Path, subprocess.CompletedProcess]:
    """A case folder prepared by a one-rank run, run again on two ranks by `script` (python SCRIPT
    CASE_DIR under mpiexec): the folder and the finished process."""
    from slswf.engines import mpiexec_path

    if mpiexec_path() is None:
        pytest.skip("mpiexec of the mpich wheel not found")
    res = CliRunner().invoke(main, ["run", "--quiet", "--out", str(tmp_path / "one"), *SMALL])
    assert res.exit_code == 0, res.output + res.stderr
    two = tmp_path / "two"
    shutil.copytree(tmp_path / "one", two)
    (two / "summary.json").unlink()
    (tmp_path / "script.py").write_text(script)
    proc = subprocess.run([str(mpiexec_path()), "-n", "2", sys.executable, str(tmp_path / "script.py"), str(two)],
                          capture_output=True, text=True, timeout=300)
    return two, proc


def test_an_error_in_a_law_on_one_rank_fails_the_case_on_every_rank(tmp_path):
    """A law that raises on rank 1 only: both ranks stop at the same step (neither waits for the
    other for ever) and the case fails, named, instead of finishing with rank 1's heat skipped."""
    two, proc = _on_two_ranks(tmp_path, FAIL_ON_RANK_1)
    summary = json.loads((two / "summary.json").read_text())
    assert summary["status"] == "failed", summary
    assert "per-step callback failed" in summary["error"], summary["error"]
    assert "MPI rank 1: slswf's per-step callback failed" in proc.stderr and "ZeroDivisionError: a law's bug on rank 1" in proc.stderr


def test_a_ctrl_c_on_one_rank_stops_every_rank_as_an_interrupt(tmp_path):
    """A SIGINT that reaches rank 1 only: both ranks stop at the same step and raise KeyboardInterrupt
    (rank 0 does not report a failure of rank 1's callback), and nothing waits for ever."""
    two, proc = _on_two_ranks(tmp_path, CTRL_C_ON_RANK_1)
    assert "rank 0: KeyboardInterrupt" in proc.stdout and "rank 1: KeyboardInterrupt" in proc.stdout, proc.stdout + proc.stderr
    assert "callback failed" not in proc.stderr and "Exception ignored" not in proc.stderr, proc.stderr
    assert not (two / "summary.json").exists()  # stopped, not finished or failed: a rerun runs it


@needs_slurm
@pytest.mark.slow
def test_real_slurm_case_on_two_ranks(tmp_path):
    batch = tmp_path / "b2"
    res = CliRunner().invoke(main, ["sweep", "--scheduler", "slurm", "--ranks", "2", "--quiet", "--out", str(batch),
                                    "--power", "5", "--speed", "1", *SMALL])
    assert res.exit_code == 0 and "submitted job" in res.output, res.output + res.stderr
    rows = _wait(batch)
    assert [r["state"] for r in rows] == ["ok"], rows
    summary = json.loads((batch / rows[0]["case"] / "summary.json").read_text())
    assert summary["ranks"] == 2


@needs_slurm
@pytest.mark.slow
def test_real_slurm_time_limit_signal_checkpoints_and_resubmit_continues(tmp_path):
    """The batch script asks Slurm for SIGUSR1 ahead of the time limit (--signal=B:USR1@...);
    here the same signal is sent with scancel: the case checkpoints and stops, `slswf resubmit`
    continues it, and the result is the uninterrupted run's."""
    from .test_checkpoint import assert_same_run

    args = [*SMALL[:-2], "--set", "numerics.cooldown=0.1"]  # long enough to be signalled mid-way
    batch = tmp_path / "batch"
    run = CliRunner().invoke
    res = run(main, ["sweep", "--scheduler", "slurm", "--quiet", "--out", str(batch), "--power", "5", "--speed", "1", *args])
    assert res.exit_code == 0 and "submitted job" in res.output, res.output + res.stderr
    manifest = json.loads((batch / "manifest.json").read_text())
    job, case = manifest["jobs"][0]["job_id"], batch / manifest["cases"][0]["folder"]
    t0 = time.time()
    while not (case / "dump.lammpstrj").exists():
        assert time.time() - t0 < 300, slurm.status(batch)
        time.sleep(0.01)
    subprocess.run(["scancel", "--batch", "--signal=USR1", f"{job}_0"], check=True)
    rows = _wait(batch)
    assert rows[0]["state"] == "failed" and rows[0]["error"].startswith("interrupted by SIGUSR1"), rows
    step = json.loads((case / "summary.json").read_text())["checkpoint"]["step"]
    res = run(main, ["resubmit", str(batch)])
    assert res.exit_code == 0 and "cases 0" in res.output, res.output
    assert [r["state"] for r in _wait(batch)] == ["ok"]
    assert json.loads((case / "run.json").read_text())["resumed_from_step"] == step > 0
    whole = tmp_path / "whole"
    res = run(main, ["run", "--quiet", *args, "--set", "laser.power=5", "--set", "laser.speed=1", "--out", str(whole)])
    assert res.exit_code == 0, res.output + res.stderr
    assert_same_run(whole, case)


def test_the_checkpoint_signal_comes_ahead_of_the_time_limit_by_at_most_a_quarter_of_it():
    assert [slurm.time_limit_s(t) for t in ("30", "05:30", "01:00:00", "1-00", "1-02:03", "2-01:02:03")] == \
        [1800, 330, 3600, 86400, 93780, 176523]
    assert [slurm.signal_lead_s(t) for t in ("1", "05:30", "30", "1-00")] == [15, 82, 120, 120]
    assert "#SBATCH --signal=B:USR1@15" in slurm.batch_script(Path("/b"), "x", [0], slurm.SlurmOptions(time="1"))


def test_two_ranks_killed_mid_run_resume_to_the_result_of_one(tmp_path):
    """On two ranks the beam's side records are each rank's share: a checkpoint holds their totals
    and a resumed run carries them on once (rank 0), not once per rank. Killed (kill -9) after
    its 12th checkpoint and run again on two ranks, the case gives one rank's uninterrupted result."""
    import signal
    import tomllib

    import tomli_w

    from slswf.engines import mpiexec_path

    if mpiexec_path() is None:
        pytest.skip("mpiexec of the mpich wheel not found")
    small = [*SMALL[:-1], "numerics.cooldown=1e-2"]
    res = CliRunner().invoke(main, ["run", "--quiet", "--out", str(tmp_path / "one"), *small])
    assert res.exit_code == 0, res.output + res.stderr
    two = tmp_path / "two"
    shutil.copytree(tmp_path / "one", two)
    (two / "summary.json").unlink()
    scene = tomllib.loads((two / "scene.toml").read_text())
    scene.setdefault("numerics", {})["checkpoint_interval"] = 0.0  # a checkpoint at every output
    (two / "scene.toml").write_text(tomli_w.dumps(scene))
    cmd = [str(mpiexec_path()), "-n", "2", sys.executable, "-m", "slswf.hpc.task", str(two)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    state, t0 = two / "checkpoint" / "state.json", time.time()
    while proc.poll() is None and time.time() - t0 < 300:
        try:
            if json.loads(state.read_text())["segment"] >= 12:
                break
        except (OSError, ValueError, KeyError):
            pass
        time.sleep(0.001)
    assert proc.poll() is None, "the run ended before its 12th checkpoint"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=60)
    assert not (two / "summary.json").exists()
    rerun = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert rerun.returncode == 0, rerun.stdout + rerun.stderr
    a = json.loads((tmp_path / "one" / "summary.json").read_text())
    b = json.loads((two / "summary.json").read_text())
    assert b["status"] == "ok" and b["ranks"] == 2 and json.loads((two / "run.json").read_text())["resumed_from_step"] > 0
    scale = a["energy"]["laser_absorbed_J"]
    for term in ("laser_absorbed_J", "laser_transmitted_J", "laser_reflected_J", "laser_outside_J", "stored_J"):
        assert b["energy"][term] == pytest.approx(a["energy"][term], rel=1e-9, abs=1e-12 * scale), term
    assert b["peak_temperature_K"] == pytest.approx(a["peak_temperature_K"], rel=1e-9)
