"""Run one prepared case folder: `python -m slswf.hpc.task CASE_DIR` or, in a job array,
`python -m slswf.hpc.task --batch BATCH_DIR --index N`. Needs only the installed package: the
case folder holds the resolved scene and the bed. Under mpiexec/srun every rank runs this."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .. import bed as bed_mod
from .. import case
from .. import scene as scene_mod
from ..casefolder import failed_summary, write_json
from ..core.errors import Interrupted, SceneError
from .slurm import load_manifest
from ..engines import mpi_rank


def case_dir(batch: Path, index: int) -> Path:
    """The case folder of array task `index`, from the validated manifest (inside the batch)."""
    try:
        manifest = load_manifest(batch)
    except SceneError as e:
        raise SystemExit(f"{batch}: {e}") from None
    cases = {c["index"]: c for c in manifest["cases"]}
    if index not in cases:
        raise SystemExit(f"index {index} is not in {batch / 'manifest.json'}")
    return (Path(batch) / cases[index]["folder"]).resolve()


def run_case(folder: Path) -> dict:
    """Run the case; anything that stops it before the engine starts is recorded as failed too."""
    try:
        s = scene_mod.load(folder / "scene.toml")
        bed = bed_mod.load(folder)
    except Exception as e:
        summary = failed_summary(f"cannot load the case folder: {type(e).__name__}: {e}")
        if mpi_rank() == 0:
            write_json(folder / "summary.json", summary)
        return summary
    return case.run(s, folder, bed=bed)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m slswf.hpc.task")
    ap.add_argument("case", nargs="?", type=Path)
    ap.add_argument("--batch", type=Path)
    ap.add_argument("--index", type=int)
    a = ap.parse_args(argv)
    folder = case_dir(a.batch, a.index) if a.batch is not None else a.case
    if folder is None:
        ap.error("give CASE_DIR or --batch and --index")
    try:
        summary = run_case(Path(folder))
    except SceneError as e:  # the folder was refused (every rank stops, see slswf.case.run)
        print(f"{folder}: refused: {e}", file=sys.stderr)
        return 2
    except Interrupted as e:  # a signal (Slurm's time limit): the folder is written; resubmit continues
        print(f"{folder}: stopped: {e}", file=sys.stderr)
        return 1
    if summary.get("status") == "worker":
        return 1 if summary.get("error") else 0
    print(f"{folder}: {summary['status']}" + (f": {summary['error']}" if summary.get("error") else ""))
    return 0 if summary["status"] == "ok" else 1


if __name__ == "__main__":
    sys.exit(main())
