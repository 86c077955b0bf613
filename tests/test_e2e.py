"""End to end: the README's commands through the installed console script."""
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

SLSWF = shutil.which("slswf", path=str(Path(sys.executable).parent)) or "slswf"


def _env(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "LD_LIBRARY_PATH"}
    return env


@pytest.mark.slow
def test_run_default_scene_under_a_minute(tmp_path):
    t = time.perf_counter()
    res = subprocess.run([SLSWF, "run", "--quiet", "--out", str(tmp_path / "case")], env=_env(tmp_path),
                         capture_output=True, text=True, timeout=600)
    wall = time.perf_counter() - t
    assert res.returncode == 0, res.stderr
    s = json.loads((tmp_path / "case" / "summary.json").read_text())
    assert s["status"] == "ok" and s["particles"] > 1000
    assert s["wall_time_s"] < 60
    assert 600 < s["peak_temperature_K"] < 900  # seed paper: about 458 C = 731 K
    assert s["energy"]["balance_error"] < 1e-2
    print(f"slswf run: {wall:.1f} s including bed; {res.stdout}")


@pytest.mark.slow
def test_readme_main_command(tmp_path):
    res = subprocess.run([SLSWF, "sweep", "--power", "2,4,5", "--speed", "0.5,1", "--quiet"], cwd=tmp_path,
                         env=_env(tmp_path), capture_output=True, text=True, timeout=1200)
    assert res.returncode == 0, res.stderr
    table = pd.read_csv(tmp_path / "sweeps" / "pa12-table1" / "sweep.csv")
    assert len(table) == 6 and (table["status"] == "ok").all()
    pk = table.set_index(["power_W", "speed_m_s"])["peak_temperature_K"]
    fa = table.set_index(["power_W", "speed_m_s"])["fused_area_m2"]
    for v in (0.5, 1.0):
        assert pk[(2.0, v)] < pk[(4.0, v)] < pk[(5.0, v)]
        assert fa[(2.0, v)] < fa[(4.0, v)] < fa[(5.0, v)]
    for p in (2.0, 4.0, 5.0):
        assert pk[(p, 1.0)] < pk[(p, 0.5)] and fa[(p, 1.0)] < fa[(p, 0.5)]


@pytest.mark.slow
def test_deck_and_check_commands(tmp_path):
    res = subprocess.run([SLSWF, "deck"], env=_env(tmp_path), capture_output=True, text=True, timeout=600)
    assert res.returncode == 0 and "pair_style      zero" in res.stdout and "fix             slswf all external" in res.stdout
    res = subprocess.run([SLSWF, "check"], env=_env(tmp_path), capture_output=True, text=True, timeout=600)
    assert res.returncode == 0 and "chosen time step" in res.stdout and "laser" in res.stdout
