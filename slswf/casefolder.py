"""The case folder (README "Output contract"), atomic writes into it, and the rules that keep
slswf from writing where it should not: a folder is written into only when it is new, empty or
already one of ours (a marker file), by one process at a time (a lock), and files are replaced
by rename, never written through a symbolic link."""
from __future__ import annotations

import fcntl
import json
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from . import __version__
from .core.errors import SceneError

SUMMARY = "summary.json"
MARKER = ".slswf"  # holds what the folder is: "case", "sweep" or "batch"
LOCK = ".slswf.lock"


def claim(folder: Path, kind: str, field: str = "--out") -> Path:
    """Make `folder` an slswf folder of this kind, or refuse (SceneError): it must be new, empty,
    or marked as ours already (a folder that slswf 0.1 wrote, with scene.toml and summary.json or
    manifest.json, counts as ours)."""
    folder = Path(folder)
    if folder.is_symlink():
        raise SceneError(field, f"{folder} is a symbolic link: give the folder itself")
    if folder.exists() and not folder.is_dir():
        raise SceneError(field, f"{folder} exists and is not a folder")
    try:
        if folder.exists():
            have = [p.name for p in folder.iterdir() if p.name != LOCK]
            marked = (folder / MARKER).is_file() and not (folder / MARKER).is_symlink()
            legacy = (folder / "scene.toml").is_file() and ((folder / SUMMARY).is_file() or (folder / "manifest.json").is_file())
            if have and not (marked or legacy):
                raise SceneError(field, f"{folder} holds files slswf did not write: choose a new or empty folder")
        folder.mkdir(parents=True, exist_ok=True)
        if not (folder / MARKER).is_file():
            atomic_write(folder / MARKER, kind + "\n")
    except OSError as e:
        raise SceneError(field, f"cannot write into {folder}: {e.strerror}; choose a folder you may write to") from None
    return folder


@contextmanager
def exclusive(folder: Path, field: str = "--out") -> Iterator[None]:
    """Hold the folder's lock: a second slswf process writing into it is refused (SceneError)."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(folder / LOCK, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
    except OSError as e:
        raise SceneError(field, f"cannot write into {folder}: {e.strerror}; choose a folder you may write to") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise SceneError(field, f"another slswf process is writing into {folder}: wait for it to finish or choose another folder") from None
    try:
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def remove_ours(folder: Path, names: list[str], prune: bool = False) -> None:
    """Remove files of ours by name (links are removed, not followed); with `prune`, the folder too
    if that leaves it empty (a file of the user's in it keeps it)."""
    for name in names:
        p = Path(folder) / name
        if p.is_symlink() or p.is_file():
            p.unlink()
    if prune:
        try:
            Path(folder).rmdir()
        except OSError:  # not empty (or gone)
            pass


def remove_layer_folders(folder: Path, keep: int = 0) -> None:
    """Remove the layer folders (layer_<k>/, each a case folder of ours) a build left in `folder`,
    but layer_1 .. layer_<keep>."""
    for p in Path(folder).glob("layer_*"):
        if p.name[6:].isdigit() and int(p.name[6:]) > keep and p.is_dir() and not p.is_symlink() and (p / MARKER).is_file():
            shutil.rmtree(p)


def copy_file(src: Path, dest: Path) -> None:
    """Copy by writing a temporary file and renaming it over `dest` (never through a link)."""
    fd, tmp = tempfile.mkstemp(prefix=f".{Path(dest).name}.", dir=Path(dest).parent)
    os.close(fd)
    try:
        shutil.copyfile(src, tmp)
        os.replace(tmp, dest)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write(path: Path, data: str | bytes) -> None:
    """Write to a temporary name in the same folder, then rename: never a half-written file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def write_json(path: Path, obj: Any) -> None:
    atomic_write(path, json.dumps(obj, indent=2, sort_keys=False, default=_jsonable) + "\n")


def _jsonable(o: Any):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o)}")


def read_summary(case: Path) -> dict | None:
    try:
        return json.loads((Path(case) / SUMMARY).read_text())
    except (OSError, json.JSONDecodeError):
        return None


def failed_summary(error: str, **fields: Any) -> dict:
    base = {
        "status": "failed", "error": error, "engine": fields.pop("engine", "lammps"),
        "engine_version": fields.pop("engine_version", None), "slswf_version": __version__,
    }
    base.update(fields)
    return base


def merge_summary(into: dict, extra: dict) -> None:
    """Add an effect's summary fields; nested tables (e.g. energy) are extended, never replaced."""
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(into.get(k), dict):
            merge_summary(into[k], v)
        elif k in into:
            raise ValueError(f"an effect's summary field {k!r} would replace an existing one")
        else:
            into[k] = v
