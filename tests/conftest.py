"""Shared fixtures: a private bed cache, tiny scenes and hand-made beds for exact-answer tests."""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest

from slswf.effects import REGISTRY

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session", autouse=True)
def bed_cache(tmp_path_factory):
    cache = tmp_path_factory.mktemp("bed-cache")
    old = os.environ.get("SLSWF_CACHE")
    os.environ["SLSWF_CACHE"] = str(cache)
    yield cache
    if old is None:
        os.environ.pop("SLSWF_CACHE", None)
    else:
        os.environ["SLSWF_CACHE"] = old


def make_scene(**tables):
    """A scene from the built-in one with whole tables or single fields replaced: make_scene(effects={...})."""
    from slswf import scene

    overrides = []
    for table, fields in tables.items():
        if isinstance(fields, dict):
            for k, v in fields.items():
                overrides.append(f"{table}.{k}={_toml(v)}")
        else:
            overrides.append(f"{table}={_toml(fields)}")
    return scene.load(None, overrides)


def _toml(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return repr(float(v)) if isinstance(v, float) else repr(v)


ONLY = {name: False for name in REGISTRY}  # every effect off; effects(...) turns some on


def effects(*names):
    return {**ONLY, **{n: True for n in names}}


def small_bed_fields(**kw):
    """A tiny bed (deposited, the default packing, unless `packing` is given): tens of particles, seconds to make."""
    base = {"length": 0.6e-3, "width": 0.6e-3, "thickness": 0.2e-3, "particle_radius": 50e-6}
    base.update(kw)
    return base


@pytest.fixture
def hand_bed(tmp_path):
    from slswf import bed

    def make(xyz, radius, density=1000.0):
        return bed.from_arrays(np.asarray(xyz, float), np.asarray(radius, float), density, folder=tmp_path / "bed")

    return make


def sphere_capacity(r, rho=1000.0, cp=1700.0):
    return rho * 4.0 / 3.0 * math.pi * r**3 * cp


def rerun_on_two_ranks(one: Path, two: Path) -> dict:
    """Copy the finished case folder `one` to `two` and run it again on 2 MPI ranks (the wheel's
    mpiexec); its summary."""
    import json
    import shutil
    import subprocess
    import sys

    from slswf.engines import mpiexec_path

    mpiexec = mpiexec_path()
    if mpiexec is None:
        pytest.skip("mpiexec of the mpich wheel not found")
    shutil.copytree(one, two)
    (two / "summary.json").unlink()
    proc = subprocess.run([str(mpiexec), "-n", "2", sys.executable, "-m", "slswf.hpc.task", str(two)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return json.loads((two / "summary.json").read_text())
