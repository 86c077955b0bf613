"""Accuracy against cost: the refinement ladder."""
from __future__ import annotations

import numpy as np
import pandas as pd
from click.testing import CliRunner

from slswf.cli import main
from slswf.converge import COLUMNS

SMALL = ["--set", "bed.length=0.8e-3", "--set", "bed.width=0.5e-3", "--set", "bed.thickness=0.2e-3",
         "--set", "laser.radius=100e-6", "--set", "laser.path=[[0.7e-3, 0.25e-3], [0.1e-3, 0.25e-3]]",
         "--set", "numerics.cooldown=3e-4", "--set", "laser.speed=1.0"]


def test_default_ladder_refines_the_time_step(tmp_path):
    res = CliRunner().invoke(main, ["converge", "--quiet", "--out", str(tmp_path), *SMALL])
    assert res.exit_code == 0, res.output + res.stderr
    t = pd.read_csv(tmp_path / "converge.csv")
    assert list(t.columns) == COLUMNS
    assert t["value"].is_monotonic_decreasing and len(t) == 5
    assert t["steps"].is_monotonic_increasing
    ref, base = t.iloc[-1], 446.15
    # errors are what the columns say, against the finest rung (converge.csv holds 8 digits)
    np.testing.assert_allclose(t["error_peak"], (t["peak_temperature_K"] - ref["peak_temperature_K"]).abs() / (ref["peak_temperature_K"] - base),
                               atol=1e-6)
    assert t["error_peak"].iloc[0] > 0  # the coarsest rung (0.9 x the limit) is resolved from the finest
    assert t["error_peak"].iloc[0] >= t["error_peak"].iloc[-2]  # coarsest no better than the next-finest
    # accuracy costs time: measured in steps here (the steps grow above); wall times of runs this
    # small are noise on a shared machine (benchmarks/accuracy_vs_cost.py measures them)
    assert (t["wall_time_s"] > 0).all()
    assert (tmp_path / "error_vs_cost.png").stat().st_size > 10_000


def test_ladder_over_any_field_and_bad_ladders(tmp_path):
    res = CliRunner().invoke(main, ["converge", "--quiet", "--out", str(tmp_path), "--vary", "numerics.output_interval=2e-4,1e-4", *SMALL])
    assert res.exit_code == 0, res.output + res.stderr
    assert list(pd.read_csv(tmp_path / "converge.csv")["value"]) == [2e-4, 1e-4]
    res = CliRunner().invoke(main, ["converge", "--quiet", "--out", str(tmp_path / "x"), "--vary", "numerics.timestep=1e-3,1e-5", *SMALL])
    assert res.exit_code == 2 and "numerics.timestep" in res.stderr
    res = CliRunner().invoke(main, ["converge", "--quiet", "--vary", "laser.power=3", *SMALL])
    assert res.exit_code == 2 and "at least two" in res.stderr
    res = CliRunner().invoke(main, ["converge", "--quiet", "--vary", "numerics.output_interval=auto,1e-4", *SMALL])
    assert res.exit_code == 2 and "numbers only" in res.stderr and "'auto' is not one" in res.stderr
