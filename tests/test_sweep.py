"""Sweeps: one folder per grid point, sweep.csv, resume, failures recorded, parallel cases."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from slswf import report, sweep_report
from slswf.analysis import Case
from slswf import sweeps as sweep_mod
from slswf.cli import main

BASE = ["bed.length=0.8e-3", "bed.width=0.5e-3", "bed.thickness=0.2e-3", "laser.radius=100e-6",
        "laser.path=[[0.7e-3, 0.25e-3], [0.1e-3, 0.25e-3]]", "numerics.cooldown=5e-4"]


def run_sweep(out, power="2,5", speed="1", jobs=1, force=False, grids=()):
    points = sweep_mod.grid(power, speed, list(grids))
    scenes = sweep_mod.resolve(None, BASE, points)
    return sweep_mod.run(None, out, points, scenes, jobs=jobs, force=force, progress=False)


def test_sweep_table_and_trends(tmp_path):
    table = run_sweep(tmp_path, power="2,5", speed="0.5,1")
    assert list(table.columns[:12]) == sweep_mod.SWEEP_COLUMNS
    assert (table["status"] == "ok").all()
    assert len(table) == 4 and len({*table["case_dir"]}) == 4
    on_disk = pd.read_csv(tmp_path / "sweep.csv")
    assert list(on_disk.columns[:12]) == sweep_mod.SWEEP_COLUMNS
    pk = table.set_index(["power_W", "speed_m_s"])["peak_temperature_K"]
    assert pk[(5.0, 0.5)] > pk[(2.0, 0.5)] and pk[(5.0, 0.5)] > pk[(5.0, 1.0)]
    assert (table["energy_balance_error"] < 1e-2).all()
    figs = {p.name for p in (tmp_path / "figures").iterdir()}
    assert figs == {"temperature_fields.png", "max_temperature_vs_time.png", "melt_pool_vs_time.png", "fused_regions.png",
                    "absorption_vs_depth.png", "power_speed_map.png"}
    for name, fig in sweep_report.draw(tmp_path, table).items():  # drawn on fixed margins: nothing clipped or overlapping
        labels_inside_and_apart(fig, name)
    folder = tmp_path / table["case_dir"].iloc[0]
    # the sweep's figures show every figure of this scene's cases: the cases draw none (and make no
    # empty figures/ folder)
    assert not (folder / "figures").exists()
    assert pd.read_json(folder / "summary.json", typ="series")["figures"] == []
    for name, fig in report.draw(Case(folder), pd.read_csv(folder / "timeseries.csv")).items():  # the case's own figures, drawn on demand
        labels_inside_and_apart(fig, name)


def test_sweep_temperature_fields_share_one_colour_scale_at_mid_scan(tmp_path):
    """temperature_fields.png: a panel per case, the frame nearest each case's own mid-scan (its
    speed sets it), one colour bar from the bed's temperature to the hottest case's maximum."""
    table = run_sweep(tmp_path, power="2,5", speed="0.5,1")
    fig = sweep_report.draw(tmp_path, table, only={"temperature_fields.png"})["temperature_fields.png"]
    panels = [ax for ax in fig.axes if ax.images]
    assert len(panels) == 4
    hottest = 0.0
    for ax, (_, r) in zip(panels, table.iterrows()):
        c = Case(tmp_path / r["case_dir"])
        (frame,) = c.frames_near([0.5 * c.scene.laser.scan_time])
        assert f"t = {frame.time * 1e3:.2f} ms" in ax.get_title() and f"{r['power_W']:g} W, {r['speed_m_s']:g} m/s" in ax.get_title()
        hottest = max(hottest, float(frame.temperature.max()))
    bed_c = Case(tmp_path / table["case_dir"].iloc[0]).scene.bed.temperature - 273.15
    assert {ax.images[0].get_clim() for ax in panels} == {(bed_c, hottest - 273.15)}
    # the four cases share one bed and one path: one absorption profile, said so in the legend
    absorption = sweep_report.draw(tmp_path, table, only={"absorption_vs_depth.png"})["absorption_vs_depth.png"]
    legend = [t.get_text() for t in absorption.axes[0].get_legend().get_texts()]
    assert legend and all(t.endswith("the same for all 4 cases") for t in legend)


def test_sweep_figures_of_a_wide_bed_and_a_damaged_dump(tmp_path):
    """On a bed as wide as long the temperature fields stand side by side, nothing overlapping; a
    case whose dump cannot be read loses its panel (a warning), not the sweep's figures."""
    square = ["bed.length=0.6e-3", "bed.width=0.6e-3", "bed.thickness=0.2e-3", "laser.radius=100e-6",
              "laser.path=[[0.5e-3, 0.3e-3], [0.1e-3, 0.3e-3]]", "numerics.cooldown=5e-4"]
    points = sweep_mod.grid("2,5", "1", [])
    table = sweep_mod.run(None, tmp_path, points, sweep_mod.resolve(None, square, points), jobs=1, progress=False)
    fig = sweep_report.draw(tmp_path, table, only={"temperature_fields.png"})["temperature_fields.png"]
    panels = [ax for ax in fig.axes if ax.images]
    assert len(panels) == 2 and panels[0].get_position().y0 == pytest.approx(panels[1].get_position().y0)  # side by side
    labels_inside_and_apart(fig, "temperature_fields.png")
    dump = tmp_path / table["case_dir"].iloc[0] / "dump.lammpstrj"
    dump.write_bytes(dump.read_bytes()[:100])
    with pytest.warns(UserWarning, match=f"temperature_fields.png: {table['case_dir'].iloc[0]} left out: .*cut short"):
        drawn = sweep_report.draw(tmp_path, table)
    assert len([ax for ax in drawn["temperature_fields.png"].axes if ax.images]) == 1
    assert {"fused_regions.png", "max_temperature_vs_time.png", "absorption_vs_depth.png"} <= set(drawn)


def test_a_sweep_case_keeps_the_figures_no_sweep_figure_shows(tmp_path):
    """A hatched scan's cross-section of its tracks is a case's own: a sweep's case still draws it."""
    hatch = ["laser.pattern=hatch", "laser.hatch_region=[[0.1e-3, 0.15e-3], [0.7e-3, 0.35e-3]]", "laser.hatch_spacing=0.2e-3"]
    points = sweep_mod.grid("3", "1", [])
    scenes = sweep_mod.resolve(None, [b for b in BASE if not b.startswith("laser.path")] + hatch, points)
    table = sweep_mod.run(None, tmp_path, points, scenes, jobs=1, progress=False)
    folder = tmp_path / table["case_dir"].iloc[0]
    assert {p.name for p in (folder / "figures").iterdir()} == {"tracks_cross_section.png"}


def _drawn_tick_labels(ax) -> list:
    """The tick labels matplotlib draws: those of ticks inside the axis' view (it keeps others)."""
    out = []
    for axis in (ax.xaxis, ax.yaxis):
        lo, hi = sorted(axis.get_view_interval())
        pad = 1e-9 * (hi - lo)
        out += [lab for tick in axis.get_major_ticks() if lo - pad <= tick.get_loc() <= hi + pad for lab in (tick.label1, tick.label2)]
    return out


def labels_inside_and_apart(fig, name: str) -> None:
    """Every title, axis label and tick label inside the figure, and no two of them overlapping."""
    fig.draw_without_rendering()
    renderer = fig._get_renderer()
    w, h = fig.bbox.width, fig.bbox.height
    texts = [t for ax in fig.axes for t in [ax.title, ax.xaxis.label, ax.yaxis.label, *_drawn_tick_labels(ax)]
             if t.get_visible() and t.get_text()]
    boxes = [t.get_window_extent(renderer) for t in texts]
    notes = [t for ax in fig.axes for t in ax.texts if t.get_visible() and t.get_text()]  # annotations: inside, may overlap
    for t, b in zip(texts + notes, boxes + [t.get_window_extent(renderer) for t in notes]):
        assert b.x0 >= -1 and b.y0 >= -1 and b.x1 <= w + 1 and b.y1 <= h + 1, (name, t.get_text(), b, w, h)
    for k, a in enumerate(boxes):
        for t, b in zip(texts[k + 1:], boxes[k + 1:]):
            apart = a.x1 <= b.x0 + 1 or b.x1 <= a.x0 + 1 or a.y1 <= b.y0 + 1 or b.y1 <= a.y0 + 1
            assert apart, (name, texts[k].get_text(), t.get_text())


def test_resume_skips_finished_and_reruns_missing(tmp_path):
    run_sweep(tmp_path)
    a, b = sorted(p for p in tmp_path.iterdir() if p.is_dir() and p.name.startswith("power"))
    stamp_a = (a / "summary.json").stat().st_mtime_ns
    (b / "summary.json").unlink()  # as if killed before it finished
    table = run_sweep(tmp_path)
    assert (a / "summary.json").stat().st_mtime_ns == stamp_a
    assert (b / "summary.json").exists() and (table["status"] == "ok").all()
    run_sweep(tmp_path, force=True)
    assert (a / "summary.json").stat().st_mtime_ns != stamp_a


def test_failed_case_is_recorded_and_the_sweep_goes_on(tmp_path, monkeypatch):
    from slswf import case

    real = case.run

    def flaky(scene, out, **kw):
        if scene.laser.power == 2.0:
            raise RuntimeError("injected failure")
        return real(scene, out, **kw)

    monkeypatch.setattr(case, "run", flaky)
    table = run_sweep(tmp_path)
    st = table.set_index("power_W")["status"]
    assert st[2.0] == "failed" and st[5.0] == "ok"
    assert "injected failure" in table.set_index("power_W")["error"][2.0]
    monkeypatch.setattr(case, "run", real)
    table = run_sweep(tmp_path)  # rerun completes only the failed one
    assert (table["status"] == "ok").all()


def test_general_grid_axis(tmp_path):
    table = run_sweep(tmp_path, power="4", speed=None, grids=("environment.convection_coefficient=5,20",))
    assert list(table["environment.convection_coefficient"]) == [5, 20]
    assert (table["status"] == "ok").all()


def test_unstable_step_at_one_point_refuses_the_sweep(tmp_path):
    res = CliRunner().invoke(main, ["sweep", "--quiet", "--out", str(tmp_path / "s"), "--power", "2",
                                    "--grid", "numerics.timestep=1e-5,1e-3", *sum((["--set", b] for b in BASE), [])])
    assert res.exit_code == 2 and "numerics.timestep" in res.stderr
    assert not (tmp_path / "s" / "sweep.csv").exists()


def test_parallel_sweep_over_two_processes(tmp_path):
    res = CliRunner().invoke(main, ["sweep", "--quiet", "--jobs", "2", "--out", str(tmp_path), "--power", "2,5",
                                    "--speed", "1", *sum((["--set", b] for b in BASE), [])])
    assert res.exit_code == 0, res.output + res.stderr
    assert (pd.read_csv(tmp_path / "sweep.csv")["status"] == "ok").all()
    # its figures drawn in the two workers, side by side: the same set a one-process sweep draws
    assert {p.name for p in (tmp_path / "figures").iterdir()} == {"temperature_fields.png", "max_temperature_vs_time.png", "melt_pool_vs_time.png",
                                                                  "fused_regions.png", "absorption_vs_depth.png", "power_speed_map.png"}
    for folder in ("power-2_speed-1", "power-5_speed-1"):  # the cases in the workers leave them out too
        assert not any((tmp_path / folder / "figures" / name).exists() for name in sweep_report.SHOWN_FOR_EVERY_CASE)


def test_a_sweep_asked_for_every_case_figure_draws_them_in_each_case(tmp_path):
    """--all-case-figures: in the cases it runs, and in those an earlier run without it finished
    (which it does not run again)."""
    args = ["sweep", "--quiet", "--jobs", "1", "--out", str(tmp_path), "--speed", "1", *sum((["--set", b] for b in BASE), [])]
    assert CliRunner().invoke(main, args + ["--power", "2"]).exit_code == 0
    first = tmp_path / "power-2_speed-1"
    assert not (first / "figures").exists()  # every one of its figures is shown by the sweep's
    log = (first / "log.lammps").stat().st_mtime_ns
    res = CliRunner().invoke(main, args + ["--power", "2,5", "--all-case-figures"])
    assert res.exit_code == 0, res.output + res.stderr
    every = set(report.CASE_FIGURES) | {"absorption_vs_depth.png"}
    for folder in (first, tmp_path / "power-5_speed-1"):
        assert {p.name for p in (folder / "figures").iterdir()} == every
        assert {f"figures/{n}" for n in every} == set(pd.read_json(folder / "summary.json", typ="series")["figures"])
    assert (first / "log.lammps").stat().st_mtime_ns == log  # finished: not run again


@pytest.mark.slow
def test_sweep_killed_mid_run_then_rerun_completes(tmp_path):
    """SIGKILL the sweep once its first case has finished; the rerun skips that case, redoes the
    rest and leaves a complete, uncorrupted table."""
    import os
    import shutil
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    slswf = shutil.which("slswf", path=str(Path(sys.executable).parent)) or "slswf"
    args = [slswf, "sweep", "--quiet", "--jobs", "1", "--out", str(tmp_path), "--power", "2,3,4,5", "--speed", "1",
            *sum((["--set", b] for b in BASE), [])]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    t0 = time.time()
    while time.time() - t0 < 300 and len(list(tmp_path.glob("*/summary.json"))) < 1:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done = {p.parent.name: p.stat().st_mtime_ns for p in tmp_path.glob("*/summary.json")}
    assert 1 <= len(done) < 4, "kill the sweep while it is running"
    assert not (tmp_path / "sweep.csv").exists() or len(pd.read_csv(tmp_path / "sweep.csv")) == 4
    res = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    table = pd.read_csv(tmp_path / "sweep.csv")
    assert len(table) == 4 and (table["status"] == "ok").all()
    for name, stamp in done.items():  # finished cases were not rerun
        assert (tmp_path / name / "summary.json").stat().st_mtime_ns == stamp


def test_a_parallel_sweeps_workers_start_before_its_bed_is_made(tmp_path, monkeypatch):
    """The workers' imports overlap making the bed: both worker processes exist when the bed is built,
    and they ignore Ctrl-C while idle (the sweep's process takes it)."""
    import multiprocessing
    import signal

    seen = []
    real = sweep_mod.build_bed

    def build_bed(s, progress=False):
        seen.append(len(multiprocessing.active_children()))
        return real(s, progress=progress)

    monkeypatch.setattr(sweep_mod, "build_bed", build_bed)
    table = run_sweep(tmp_path, jobs=2)
    assert (table["status"] == "ok").all() and seen == [2]
    from concurrent.futures import ProcessPoolExecutor
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"), initializer=sweep_mod._warm_worker) as pool:
        assert pool.submit(signal.getsignal, signal.SIGINT).result() == signal.SIG_IGN
        assert pool.submit(signal.getsignal, signal.SIGTERM).result() == signal.SIG_IGN


def test_a_case_in_a_worker_takes_ctrl_c_and_sigterm_again(tmp_path, monkeypatch):
    """Within a case a worker takes Ctrl-C (KeyboardInterrupt) as the sweep's own process does,
    and SIGTERM raises Interrupted (the case's run records it itself); after it, idle, it ignores
    both again (the pool's shutdown ends it)."""
    import os
    import signal

    from slswf.core.errors import Interrupted

    during = []

    def run(*a, **k):
        during.append(signal.getsignal(signal.SIGINT))
        if len(during) == 2:
            os.kill(os.getpid(), signal.SIGTERM)
        return {"status": "ok"}

    monkeypatch.setattr(sweep_mod.case, "run", run)
    monkeypatch.setattr(sweep_mod.bed_mod, "load", lambda folder: None)
    old = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    try:
        monkeypatch.setattr(sweep_mod.scene_mod, "from_dict", lambda d: None)
        assert sweep_mod._run_in_worker({}, str(tmp_path), str(tmp_path / "case")) == {"status": "ok"}
        assert during == [signal.default_int_handler] and signal.getsignal(signal.SIGINT) == signal.SIG_IGN
        assert signal.getsignal(signal.SIGTERM) == signal.SIG_IGN
        with pytest.raises(Interrupted, match="stopped by SIGTERM"):  # SIGTERM outside the case's own run
            sweep_mod._run_in_worker({}, str(tmp_path), str(tmp_path / "case"))
        assert signal.getsignal(signal.SIGTERM) == signal.SIG_IGN and not (tmp_path / "case" / "summary.json").exists()
    finally:
        signal.signal(signal.SIGINT, old[0])
        signal.signal(signal.SIGTERM, old[1])  # (ignored SIGTERM would be inherited by every later test's subprocess)


def _parallel_sweep_running(out, power: str, speed: str):
    """(the command's arguments, its process): a two-process sweep of cases of several seconds,
    started in a session of its own and let run until both workers are in a LAMMPS run."""
    import shutil
    import subprocess
    import sys
    import time
    from pathlib import Path

    slswf = shutil.which("slswf", path=str(Path(sys.executable).parent)) or "slswf"
    base = [b for b in BASE if not b.startswith("numerics.cooldown")] + ["numerics.cooldown=0.05"]
    args = [slswf, "sweep", "--quiet", "--jobs", "2", "--out", str(out), "--power", power, "--speed", speed,
            *sum((["--set", b] for b in base), [])]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    t0 = time.time()
    while time.time() - t0 < 300 and not list(out.glob("*/log.lammps")):
        time.sleep(0.05)
    time.sleep(1.0)  # both workers in a LAMMPS run
    return args, proc


def _assert_no_process_left(proc) -> None:
    """Nothing left in the stopped sweep's process group (multiprocessing's resource tracker exits
    a moment after the sweep)."""
    import subprocess
    import time

    t0 = time.time()
    while (alive := subprocess.run(["pgrep", "-g", str(proc.pid)], capture_output=True, text=True).stdout.split()) and time.time() - t0 < 10:
        time.sleep(0.1)
    assert not alive, f"processes left in the sweep's group: {alive}"


@pytest.mark.slow
def test_ctrl_c_stops_a_parallel_sweep(tmp_path):
    """Ctrl-C (SIGINT to the terminal's process group) on a two-process sweep: no further case
    starts, the running ones stop, and the command exits promptly, no worker left behind."""
    import os
    import signal
    import time

    _, proc = _parallel_sweep_running(tmp_path, "2,3,4,5", "0.5,1")
    os.killpg(proc.pid, signal.SIGINT)
    t1 = time.time()
    _, err = proc.communicate(timeout=120)
    assert proc.returncode != 0 and time.time() - t1 < 60, err.decode()[-2000:]
    assert "Traceback" not in err.decode(), err.decode()[-2000:]
    assert len(list(tmp_path.glob("*/summary.json"))) < 8
    _assert_no_process_left(proc)


@pytest.mark.slow
def test_sigterm_stops_a_parallel_sweep_and_its_workers(tmp_path):
    """SIGTERM to a two-process sweep's own process (a time limit, `kill`): as Ctrl-C, no further
    case starts, the running ones write their checkpoints and stop, the command exits 1 saying so,
    and no worker is left (by SIGTERM's default action the sweep died and its workers ran on, found
    by an adversarial run); the same command then finishes every case."""
    import signal
    import subprocess

    args, proc = _parallel_sweep_running(tmp_path, "2,3,4", "1")
    proc.send_signal(signal.SIGTERM)  # the sweep's own process only
    _, err = proc.communicate(timeout=120)
    err = err.decode()
    assert proc.returncode == 1 and "sweep stopped by a signal" in err and "Traceback" not in err, err[-2000:]
    _assert_no_process_left(proc)
    res = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    assert (pd.read_csv(tmp_path / "sweep.csv")["status"] == "ok").all()


def test_sweep_help_names_every_case_figure_a_sweep_leaves_out():
    text = " ".join(CliRunner().invoke(main, ["sweep", "--help"]).output.split())
    assert all(name in text for name in sweep_report.SHOWN_FOR_EVERY_CASE)


def test_sweep_labels_name_the_other_fields_a_sweep_varies():
    row = pd.Series({"power_W": 3.0, "speed_m_s": 1.0, "status": "ok", "laser.radius": 6e-05, "material.name": "PA12", "laser.hatch_spacing": float("nan")})
    assert sweep_report._label(row) == "3 W, 1 m/s, radius 6e-05, name PA12"  # NaN: a field this point does not have


def test_the_sweep_absorption_figure_draws_a_curve_per_distinct_profile(monkeypatch):
    """Cases whose absorbed energies share a profile (one bed, one path: power and speed scale it)
    are one curve; another profile is another curve."""
    from slswf.effects import laser

    depth = np.array([50e-6, 60e-6, 120e-6])
    profiles = {"a": (depth, np.array([1.0, 2.0, 1.0]), 60e-6), "b": (depth, np.array([3.0, 6.0, 3.0]), 60e-6),
                "c": (depth, np.array([4.0, 1.0, 1.0]), 50e-6)}
    monkeypatch.setattr(laser, "absorption_profile", lambda case: profiles[case])
    fig = laser.absorption_sweep_figure([("2 W", "a"), ("5 W", "b"), ("3 W, radius 6e-05", "c")])
    legend = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert legend == ["2 W and 1 more: penetration 60 um", "3 W, radius 6e-05: penetration 50 um", "1 - 1/e"]
