"""Slurm executor: a self-contained batch folder (one case folder per grid point, a manifest, one
job-array script a person can read and submit by hand), submission, status, collection and
resubmission of failed or missing cases. Scheduler commands sit behind `Scheduler`, which tests
replace."""
from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

from .. import __version__
from .. import bed as bed_mod
from .. import case as case_mod
from .. import scene as scene_mod
from .. import sweeps as sweep_mod
from .. import sweep_report
from ..casefolder import atomic_write, claim, read_summary, write_json
from ..core.errors import SceneError
from ..core.paths import FOLDER_NAME, check_path, inside
from ..deck import run_deck
from ..engines import build_bed, mpiexec_path

MANIFEST = "manifest.json"
_NAME = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
_TIME = re.compile(r"^(\d+-)?\d{1,3}(:\d{2}){0,2}$")  # minutes, MM:SS, HH:MM:SS, D-HH[:MM[:SS]]

# seconds before the time limit that Slurm signals a task to checkpoint: one output interval of
# a large case must fit (the checkpoint is written at the end of the segment under way); at most
# a quarter of a short limit, so that a task still gets most of its time
SIGNAL_LEAD_S = 120


def time_limit_s(text: str) -> int:
    """Seconds of a Slurm time (minutes, MM:SS, HH:MM:SS, D-HH[:MM[:SS]]), already validated."""
    days, _, rest = text.rpartition("-")
    parts = [int(p) for p in rest.split(":")]
    if days:
        h, m, sec = (parts + [0, 0])[:3]
    elif len(parts) == 1:
        h, m, sec = 0, parts[0], 0
    elif len(parts) == 2:
        h, m, sec = 0, *parts
    else:
        h, m, sec = parts
    return (int(days or 0) * 24 + h) * 3600 + m * 60 + sec


def signal_lead_s(time_limit: str) -> int:
    return max(1, min(SIGNAL_LEAD_S, time_limit_s(time_limit) // 4))


@dataclass(frozen=True)
class SlurmOptions:
    partition: str | None = None
    time: str = "01:00:00"
    account: str | None = None
    ranks: int = 1

    def validate(self) -> "SlurmOptions":
        for field, value in (("--partition", self.partition), ("--account", self.account)):
            if value is not None and not _NAME.match(value):
                raise SceneError(field, f"{value!r} is not a Slurm name (letters, digits, _ . -)")
        if not _TIME.match(self.time):
            raise SceneError("--time", f"{self.time!r} is not a Slurm time (e.g. 30, 01:00:00, 1-00:00:00)")
        if self.ranks < 1:
            raise SceneError("--ranks", "must be at least 1")
        return self


Runner = Callable[..., subprocess.CompletedProcess]


class Scheduler:
    """The two Slurm commands slswf uses; `run` is replaceable (tests pass a fake)."""

    def __init__(self, run: Runner = subprocess.run):
        self._run = run

    def sbatch(self, script: Path, cwd: Path) -> str:
        res = self._run(["sbatch", "--parsable", script.name], cwd=str(cwd), capture_output=True, text=True)
        if res.returncode != 0:
            raise RuntimeError(f"sbatch failed: {res.stderr.strip() or res.stdout.strip()}")
        return parse_sbatch(res.stdout)

    def states(self, job_ids: list[str]) -> dict[str, str]:
        """{'<job>_<index>': STATE} for array tasks the scheduler still knows as pending or running."""
        if not job_ids:
            return {}
        res = self._run(["squeue", "-h", "-r", "-j", ",".join(job_ids), "-o", "%i|%T"], capture_output=True, text=True)
        if res.returncode != 0:  # finished jobs drop out of squeue; an unknown id is not an error for us
            return {}
        return parse_squeue(res.stdout)


def parse_sbatch(out: str) -> str:
    """`sbatch --parsable` prints 'JOBID' or 'JOBID;CLUSTER'."""
    first = out.strip().splitlines()[-1] if out.strip() else ""
    job = first.split(";")[0]
    if not job.isdigit():
        raise RuntimeError(f"cannot read a job id from sbatch output {out!r}")
    return job


def parse_squeue(out: str) -> dict[str, str]:
    states = {}
    for line in out.splitlines():
        if "|" not in line:
            continue
        jid, state = line.strip().split("|", 1)
        states[jid.strip()] = state.strip()
    return states


def array_spec(indices: list[int]) -> str:
    """'0-5' for a full range, else '1,4,7'."""
    idx = sorted(indices)
    if idx == list(range(idx[0], idx[-1] + 1)) and len(idx) > 1:
        return f"{idx[0]}-{idx[-1]}"
    return ",".join(str(i) for i in idx)


def batch_script(batch: Path, name: str, indices: list[int], opts: SlurmOptions, python: str | None = None) -> str:
    """The job-array script. One array task runs one case folder of the batch."""
    python = python or sys.executable
    q = shlex.quote
    lines = [
        "#!/bin/bash",
        f"#SBATCH --job-name=slswf-{name}",
        f"#SBATCH --array={array_spec(indices)}",
        "#SBATCH --output=logs/%A_%a.out",
        f"#SBATCH --ntasks={opts.ranks}",
        "#SBATCH --cpus-per-task=1",
        f"#SBATCH --time={opts.time}",
        f"#SBATCH --signal=B:USR1@{signal_lead_s(opts.time)}",
    ]
    if opts.partition:
        lines.append(f"#SBATCH --partition={opts.partition}")
    if opts.account:
        lines.append(f"#SBATCH --account={opts.account}")
    launcher = f"{q(str(mpiexec_path() or 'mpiexec'))} -n {opts.ranks} " if opts.ranks > 1 else ""
    lines += [
        "#",
        "# slswf batch: array task N runs the case folder listed at index N in manifest.json; each",
        "# case folder holds its resolved scene, deck and bed. Submit by hand from this folder with",
        f"# `sbatch submit.sh`. Slurm sends SIGUSR1 {signal_lead_s(opts.time)} s before the time limit: the case then",
        "# writes a checkpoint and stops, and `slswf resubmit` continues it from there.",
        "set -euo pipefail",
        f"cd {q(str(batch))}",
        f"exec {launcher}{q(python)} -m slswf.hpc.task --batch {q(str(batch))} --index \"$SLURM_ARRAY_TASK_ID\"",
        "",
    ]
    return "\n".join(lines)


def write_batch(scene_path, overrides: list[str], points: list[sweep_mod.Point], scenes: list[scene_mod.Scene], out: Path,
                opts: SlurmOptions, progress: bool = False) -> Path:
    """Prepare every case folder (scene, bed, deck), the manifest and submit.sh. Validates all first."""
    opts.validate()
    if opts.ranks > 1 and any(s.layers.count > 1 for s in scenes):
        raise SceneError("--ranks", "a build of several layers runs on one MPI rank: submit it with --ranks 1")
    beds: dict[str, bed_mod.BedData] = {}
    prepared = []
    for s in scenes:
        key = bed_mod.bed_key(s)
        if key not in beds:
            beds[key] = build_bed(s, progress=progress)
        prepared.append(case_mod.prepare(s, bed=beds[key]))  # refuses an unstable step before writing
    out = claim(check_path(out, "--out"), "batch").resolve()
    (out / "logs").mkdir(parents=True, exist_ok=True)
    cases = []
    for i, (p, s, (model, ts)) in enumerate(zip(points, scenes, prepared)):
        folder = claim(out / p.folder_name, "case")
        atomic_write(folder / "scene.toml", s.to_toml())
        bed_mod.copy_into(model.bed, folder)
        atomic_write(folder / "in.lammps", run_deck(model, ts, __version__))
        cases.append({"index": i, "folder": p.folder_name, "values": dict(p.values)})
    manifest = {
        "slswf_batch": 1, "name": scenes[0].name, "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "scene": str(scene_path) if scene_path else "built-in", "overrides": overrides,
        "slurm": opts.__dict__, "cases": cases, "jobs": [],
    }
    write_json(out / MANIFEST, manifest)
    atomic_write(out / "submit.sh", batch_script(out, scenes[0].name, [c["index"] for c in cases], opts))
    return out


def load_manifest(batch: Path) -> dict:
    """The batch's manifest, validated with the rules the command line applies (it may have been
    edited by hand: its name and Slurm options reach scripts, its folders are written into)."""
    batch = Path(batch)
    path = batch / MANIFEST
    try:
        manifest = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        raise SceneError("DIR", f"{batch} is not an slswf batch folder (no readable {MANIFEST})") from None
    try:
        if not isinstance(manifest, dict) or manifest.get("slswf_batch") != 1:
            raise SceneError("manifest.json", "not an slswf batch manifest (slswf_batch = 1)")
        if not isinstance(manifest.get("name"), str) or not _NAME.match(manifest["name"]):
            raise SceneError("manifest.json name", f"{manifest.get('name')!r} is not a scene name (letters, digits, _ . -)")
        slurm = manifest.get("slurm")
        if not isinstance(slurm, dict) or set(slurm) - {"partition", "time", "account", "ranks"}:
            raise SceneError("manifest.json slurm", "must hold partition, time, account and ranks only")
        SlurmOptions(**slurm).validate()
        cases = manifest.get("cases")
        if not isinstance(cases, list) or not cases:
            raise SceneError("manifest.json cases", "must be a non-empty list")
        for c in cases:
            if not isinstance(c, dict) or not isinstance(c.get("index"), int) or not isinstance(c.get("folder"), str) \
                    or not re.match(FOLDER_NAME, c["folder"]):
                raise SceneError("manifest.json cases", f"{c!r}: each case needs an integer index and a plain folder name")
            inside(Path(c["folder"]), batch, "manifest.json cases")
        for j in manifest.get("jobs", []):
            if not isinstance(j, dict) or not str(j.get("job_id", "")).isdigit() or not re.match(r"^[A-Za-z0-9_.-]+\.sh$", str(j.get("script", ""))):
                raise SceneError("manifest.json jobs", f"{j!r} is not a job record of slswf")
    except TypeError as e:
        raise SceneError("manifest.json", f"malformed: {e}") from None
    return manifest


def submit(batch: Path, script: str = "submit.sh", indices: list[int] | None = None, scheduler: Scheduler | None = None) -> str:
    batch = Path(batch).resolve()
    scheduler = scheduler or Scheduler()
    manifest = load_manifest(batch)
    job = scheduler.sbatch(batch / script, batch)
    manifest["jobs"].append({"job_id": job, "script": script,
                             "indices": indices if indices is not None else [c["index"] for c in manifest["cases"]]})
    write_json(batch / MANIFEST, manifest)
    return job


def status(batch: Path, scheduler: Scheduler | None = None) -> list[dict]:
    """Per case: ok / failed (from its summary.json), PENDING / RUNNING (from the scheduler), or missing."""
    batch = Path(batch).resolve()
    scheduler = scheduler or Scheduler()
    manifest = load_manifest(batch)
    live = scheduler.states([j["job_id"] for j in manifest["jobs"]])
    latest: dict[int, str] = {}
    for j in manifest["jobs"]:
        for i in j["indices"]:
            latest[i] = j["job_id"]
    rows = []
    for c in manifest["cases"]:
        job = latest.get(c["index"])
        task = f"{job}_{c['index']}" if job else None
        s = read_summary(batch / c["folder"])
        if task and task in live:
            state = live[task]
        elif s and s.get("status") in ("ok", "failed"):
            state = s["status"]
        else:
            state = "missing"
        rows.append({"index": c["index"], "case": c["folder"], "state": state, "job": task or "-",
                     "error": (s or {}).get("error") if state == "failed" else None})
    return rows


def resubmit(batch: Path, scheduler: Scheduler | None = None) -> tuple[str | None, list[int]]:
    """A new array over the failed or missing cases only. Returns (job id, indices)."""
    batch = Path(batch).resolve()
    scheduler = scheduler or Scheduler()
    todo = [r["index"] for r in status(batch, scheduler) if r["state"] in ("failed", "missing")]
    if not todo:
        return None, []
    manifest = load_manifest(batch)
    opts = SlurmOptions(**manifest["slurm"])
    k = len(manifest["jobs"])
    script = f"resubmit-{k}.sh"
    atomic_write(batch / script, batch_script(batch, manifest["name"], todo, opts))
    return submit(batch, script, todo, scheduler), todo


def collect(batch: Path):
    """The same sweep.csv and figures as a local sweep, from the case folders."""
    batch = Path(batch).resolve()
    manifest = load_manifest(batch)
    points = [sweep_mod.Point(tuple(c["values"].items())) for c in manifest["cases"]]
    scenes = [scene_mod.load(batch / c["folder"] / "scene.toml") for c in manifest["cases"]]
    table = sweep_mod.collect(batch, points, scenes)
    sweep_report.figures(batch, table)
    return table
