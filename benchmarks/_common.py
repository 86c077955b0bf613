"""Helpers shared by the benchmark scripts."""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent / "out"


def run_with_step(scene, dt: float, out: Path, bed=None) -> dict:
    """Run a case at an explicit step, bypassing the stability refusal (to measure what an unsafe
    step costs in accuracy). Never do this outside a benchmark."""
    from slswf import case, stability
    from slswf.stability import Timestep

    model, ts = case.prepare(scene.model_copy(update={"numerics": scene.numerics.model_copy(update={"timestep": "auto"})}), bed=bed)
    interval = scene.numerics.output_interval
    n_out = stability.auto_steps_per_output(scene.total_time, dt) if interval == "auto" else max(1, round(interval / dt))
    steps = n_out * math.ceil(scene.total_time / (n_out * dt) - 1e-9)
    forced = Timestep(dt=dt, steps_per_output=n_out, steps=steps, limits=ts.limits, binding=ts.binding)
    return case.run(scene, out, prepared=(model, forced))


def lattice_bed(n_target: int, r: float = 50e-6, layers: int = 5, density: float = 1000.0, folder: Path | None = None):
    """A square-lattice bed of about n_target spheres, `layers` deep, 1 % overlaps, on the plate."""
    from slswf import bed as bed_mod

    d = 2 * r * 0.99
    side = max(2, int(round(math.sqrt(n_target / layers))))
    ix, iy, iz = np.meshgrid(np.arange(side), np.arange(side), np.arange(layers), indexing="ij")
    xyz = np.stack([(ix.ravel() + 0.5) * d, (iy.ravel() + 0.5) * d, r * 0.99 + iz.ravel() * d], axis=1)
    b = bed_mod.from_arrays(xyz, np.full(len(xyz), r), density, folder=folder)
    b.info = {"pour": {"kn": 0.3, "kt": 0.3 * 2 / 7, "restitution": 0.3, "friction": 0.5, "kr": 0.3 * 2 / 7, "rolling_friction": 0.1},
              "stats": {"particles": b.n, "packing_fraction": math.pi / 6}}
    return b, side * d


def run_copy_under_mpiexec(prepared: Path, into: Path, ranks: int, script: list[str], after: tuple[str, ...] = ()) -> None:
    """Run a fresh copy of the case folder `prepared` (its summary.json left out) in `into` as
    `mpiexec -n ranks python *script into *after`; RuntimeError with the end of its stderr if it
    fails."""
    import shutil
    import subprocess

    from slswf.engines import mpiexec_path

    shutil.rmtree(into, ignore_errors=True)
    shutil.copytree(prepared, into)
    (into / "summary.json").unlink()
    proc = subprocess.run([str(mpiexec_path()), "-n", str(ranks), sys.executable, *script, str(into), *after], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr[-2000:])


def table(rows: list[dict], cols: list[str]) -> str:
    import pandas as pd

    return pd.DataFrame(rows)[cols].to_string(index=False)


def echo(*a):
    print(*a, flush=True, file=sys.stdout)


def variant_parser(doc: str):
    """The arguments of a benchmark of scene variants: --set (for every variant) and --repeats."""
    import argparse

    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--set", dest="overrides", action="append", default=[], help="scene override for every variant")
    ap.add_argument("--repeats", type=int, default=3)
    return ap


def run_variants(variants: list[tuple[str, list[str]]], overrides: list[str], repeats: int, prefix: str):
    """Each variant of the built-in scene (label, its overrides) run `repeats` times, interleaved
    (the machine's load hits every variant alike), in this process after a warm-up run (the first
    LAMMPS instance of a process pays its loading). Returns ({label: [wall_time_s, ...]},
    {label: its last summary})."""
    from slswf import case, scene

    OUT.mkdir(exist_ok=True)
    case.run(scene.load(None, overrides), OUT / f"{prefix}-warmup")
    walls: dict[str, list[float]] = {}
    last: dict[str, dict] = {}
    for _ in range(repeats):
        for label, ov in variants:
            summ = case.run(scene.load(None, overrides + ov), OUT / f"{prefix}-{label.replace(' ', '_')}")
            assert summ["status"] == "ok", summ["error"]
            walls.setdefault(label, []).append(summ["wall_time_s"])
            last[label] = summ
    return walls, last


def loop_ms_per_step(folder: Path, skip: int = 1) -> float:
    """ms per step inside LAMMPS' run loops (the callback included, setup excluded) from a case's
    log.lammps, leaving out its first `skip` run segments (the callback's one-off set-up work)."""
    import re

    loops = [(float(m.group(1)), int(m.group(2))) for m in
             re.finditer(r"Loop time of ([0-9.eE+-]+) on \d+ procs for (\d+) steps", (Path(folder) / "log.lammps").read_text())]
    loops = loops[skip:]
    if not loops:
        raise ValueError(f"{folder}/log.lammps: no run segments after the first {skip}")
    return 1e3 * sum(t for t, _ in loops) / sum(n for _, n in loops)
