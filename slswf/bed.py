"""The powder bed's data and its cache. A bed is a folder with `bed.data` (LAMMPS data file:
id type diameter density x y z), `bed.json` (what it is and how it was made), and the deck and log
that made it. Beds are cached by their parameters and seed; the LAMMPS pour that makes one lives
with the LAMMPS engine (slswf/engines/lammps/pour.py)."""
from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import sys
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np
from scipy.spatial import cKDTree

from .casefolder import atomic_write, copy_file
from .core.errors import Interrupted, SceneError
from .core.geometry import Grid, ray_cast
from .core.packing import radial_distribution
from .core.signals import sigterm_raises
from .core.text import fmt
from .scene import Scene

BED_FILES = ("bed.data", "bed.json", "in.bed.lammps", "log.bed.lammps")  # a bed folder's files, copied into its cases
BED_ALGORITHM = 3  # bump when the pouring recipe changes: invalidates cached beds
DEPOSITION_ALGORITHM = 6  # bump when the deposition or its settle changes: invalidates cached deposited beds only


@dataclass
class BedData:
    xyz: np.ndarray  # (N, 3) m
    radius: np.ndarray  # (N,) m
    density: float
    info: dict = field(default_factory=dict)
    folder: Path | None = None

    @property
    def n(self) -> int:
        return len(self.radius)

    @property
    def mass(self) -> np.ndarray:
        return self.density * 4.0 / 3.0 * math.pi * self.radius**3

    def contacts(self) -> tuple[np.ndarray, np.ndarray]:
        """Pairs (i, j) in contact and their overlaps delta = r_i + r_j - d > 0."""
        tree = cKDTree(self.xyz)
        pairs = tree.query_pairs(2 * float(self.radius.max()), output_type="ndarray")
        if len(pairs) == 0:
            return np.zeros((0, 2), dtype=np.int64), np.zeros(0)
        d = np.linalg.norm(self.xyz[pairs[:, 0]] - self.xyz[pairs[:, 1]], axis=1)
        delta = self.radius[pairs[:, 0]] + self.radius[pairs[:, 1]] - d
        keep = delta > 0
        return pairs[keep], delta[keep]

    def plate_overlaps(self) -> np.ndarray:
        return np.maximum(self.radius - self.xyz[:, 2], 0.0)


def bed_key(scene: Scene) -> str:
    b = scene.bed
    spec = {
        "algorithm": BED_ALGORITHM,
        "length": b.length, "width": b.width, "thickness": b.thickness,
        "particle_radius": b.particle_radius, "distribution": b.radius_distribution,
        "r_min": b.r_min, "r_max": b.r_max, "sigma": b.radius_sigma,
        "density": scene.material.density, "seed": scene.seed, "packing": b.packing,
    }
    if b.packing == "deposited":
        spec["deposition"] = DEPOSITION_ALGORITHM
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:16]


def cache_root() -> Path:
    return Path(os.environ.get("SLSWF_CACHE", Path.home() / ".cache" / "slswf")) / "beds"


def estimate_particles(scene: Scene) -> float:
    """About how many particles the bed needs (the mean sphere volume of the radius distribution
    into 0.58 of the bed's volume), known before anything is allocated."""
    b = scene.bed
    r, lo, hi = b.particle_radius, b.r_min, b.r_max
    if b.radius_distribution == "uniform":
        r3 = (hi**4 - lo**4) / (4 * (hi - lo))
    elif b.radius_distribution == "lognormal":
        r3 = r**3 * math.exp(4.5 * b.radius_sigma**2)  # untruncated: an upper bound on the mean
        r3 = min(max(r3, lo**3), hi**3)
    else:
        r3 = r**3
    return 0.58 * b.length * b.width * b.thickness / (4.0 / 3.0 * math.pi * r3)


def check_size(scene: Scene) -> None:
    n = estimate_particles(scene)
    if n > 2 * scene.bed.max_particles:
        raise SceneError("bed.max_particles", f"the bed needs about {n:.3g} particles, above the limit {scene.bed.max_particles}; "
                                              "enlarge the particles, shrink the bed or raise the limit")


def sample_radii(scene: Scene, rng: np.random.Generator, thickness: float | None = None) -> np.ndarray:
    """Radii of the bed's distribution that fill 0.58 of the bed (or of a layer `thickness` thick)."""
    b = scene.bed
    target = 0.58 * b.length * b.width * (b.thickness if thickness is None else thickness)  # solid volume of a random packing
    out: list[np.ndarray] = []
    vol = 0.0
    while vol < target:
        k = 4096
        if b.radius_distribution == "monodisperse":
            r = np.full(k, b.particle_radius)
        elif b.radius_distribution == "uniform":
            r = rng.uniform(b.r_min, b.r_max, k)
        else:  # lognormal with median particle_radius, truncated to [r_min, r_max]
            r = b.particle_radius * np.exp(rng.normal(0.0, b.radius_sigma, k))
            r = r[(r >= b.r_min) & (r <= b.r_max)]
            if not len(r):  # none of this batch in range (the scene keeps at least 0.1 % of the distribution)
                continue
        cum = vol + np.cumsum(4.0 / 3.0 * math.pi * r**3)
        stop = np.searchsorted(cum, target) + 1
        out.append(r[:stop])
        vol = float(cum[min(stop, len(cum)) - 1])
    radii = np.concatenate(out)
    if len(radii) > b.max_particles:
        raise SceneError("bed.max_particles", f"the bed needs {len(radii)} particles, above the limit {b.max_particles}; enlarge the particles, shrink the bed or raise the limit")
    return radii


# atom style -> (header note, Atoms line tag, extra header lines, per-atom columns before "type")
_DATA_STYLES = {
    "sphere": ("atom_style sphere: id type diameter density x y z", "Atoms # sphere", [], False),
    "bpm/sphere": ("atom_style bpm/sphere, for sintering bonds: id molecule type diameter density x y z",
                   "Atoms # bpm/sphere", ["1 bond types"], True),
    "granular": ("LIGGGHTS atom_style granular: id type diameter density x y z", "Atoms", [], False),
}


def data_box(length: float, width: float, xyz: np.ndarray, radius: np.ndarray) -> tuple[float, float, float]:
    """The box of a bed's data file: the bed's footprint, and head room of 4 radii above the top."""
    return length, width, float((xyz[:, 2] + radius).max() + 4 * radius.max())


def write_data(path: Path, xyz: np.ndarray, radius: np.ndarray, density: float, box: tuple[float, float, float],
               style: str = "sphere", types: np.ndarray | None = None, x_range: tuple[float, float] | None = None,
               ids: np.ndarray | None = None) -> None:
    """A LAMMPS (or LIGGGHTS) data file of the bed in the given atom style (atom type 1, or
    `types`; the box from x = 0 to box[0], or over `x_range`; atom IDs 1..N, or `ids`)."""
    note, atoms, extra, molecule = _DATA_STYLES[style]
    kinds = np.ones(len(radius), dtype=int) if types is None else np.asarray(types, dtype=int)
    tags = np.arange(1, len(radius) + 1) if ids is None else np.asarray(ids, dtype=np.int64)
    x0, x1 = x_range or (0.0, box[0])
    lines = [f"slswf bed ({note})", "", f"{len(radius)} atoms", f"{int(kinds.max())} atom types", *extra, "",
             f"{fmt(x0)} {fmt(x1)} xlo xhi", f"0.0 {fmt(box[1])} ylo yhi", f"0.0 {fmt(box[2])} zlo zhi", "", atoms, ""]
    lines += [f"{i} {f'{i} ' if molecule else ''}{t} {2 * r:.17g} {density:.17g} {x:.17g} {y:.17g} {z:.17g}"
              for i, r, (x, y, z), t in zip(tags.tolist(), radius, xyz, kinds)]
    atomic_write(path, "\n".join(lines) + "\n")


def read_data(path: Path) -> tuple[np.ndarray, np.ndarray, float, tuple[float, float, float]]:
    text = path.read_text().splitlines()
    box = []
    for ln in text:
        if ln.endswith(("xlo xhi", "ylo yhi", "zlo zhi")):
            box.append(float(ln.split()[1]))
    start = next(i for i, ln in enumerate(text) if ln.startswith("Atoms")) + 2
    rows = np.array([ln.split() for ln in text[start:] if ln.strip()], dtype=float)
    rows = rows[np.argsort(rows[:, 0])]
    return rows[:, 4:7].copy(), rows[:, 2] / 2.0, float(rows[0, 3]), (box[0], box[1], box[2])


def statistics(bed: BedData, scene: Scene) -> dict:
    pairs, delta = bed.contacts()
    n = bed.n
    z = 2.0 * len(pairs) / n
    grid = Grid.for_bed(scene.bed.length, scene.bed.width, float(bed.radius.min()))
    owner = ray_cast(grid, bed.xyz, bed.radius)
    # surface height: mean height where the vertical rays hit the bed
    seen = owner >= 0
    # packing fraction below the mean top of the surface particles (minus one radius for the rough top)
    surf = np.unique(owner[seen])
    h_top = float(np.mean(bed.xyz[surf, 2]))
    inside = bed.xyz[:, 2] < h_top
    vol = float(np.sum(4.0 / 3.0 * math.pi * bed.radius[inside] ** 3))
    phi = vol / (scene.bed.length * scene.bed.width * h_top)
    return {
        "particles": n,
        "packing_fraction": phi,
        "mean_coordination": z,
        "contacts": int(len(pairs)),
        "rattlers": int(n - len(np.unique(pairs))) if len(pairs) else n,
        "mean_overlap_over_radius": float(np.mean(delta / bed.radius[pairs[:, 0]])) if len(pairs) else 0.0,
        "height_m": float((bed.xyz[:, 2] + bed.radius).max()),
        "surface_height_m": h_top,
        "surface_particles": int(len(surf)),
    }


def radial_distribution_below_surface(xyz: np.ndarray, radius: np.ndarray, surface: float) -> dict[str, list[float]]:
    """g(r) of the centres below the mean surface (those the packing fraction counts), in the box
    their centres span (slswf/core/packing.py). Kept in bed.json, not in the statistics that
    summary.json repeats: it is a curve, not a number."""
    below = xyz[:, 2] < surface
    if below.sum() < 2:
        return {"r_over_diameter": [], "g": []}
    lo = xyz[below].min(axis=0)
    hi = np.array([xyz[below, 0].max(), xyz[below, 1].max(), surface])
    return radial_distribution(xyz[below], radius[below], (lo, hi))


class CorruptBed(ValueError):
    """A bed folder whose files cannot be read or do not match their checksum."""


def cached(scene: Scene, cache: Path | None = None) -> BedData | None:
    """The scene's bed from the cache, or None. A corrupt entry (truncated or edited files) is
    removed, with a warning on stderr, and the bed is then made again."""
    folder = (cache or cache_root()) / bed_key(scene)
    if not folder.exists():
        return None
    try:
        return load(folder)
    except CorruptBed as e:
        print(f"warning: the cached bed {folder} is corrupt ({e}); making it again", file=sys.stderr)
        shutil.rmtree(folder, ignore_errors=True)
        return None


def new_work_folder(cache: Path | None = None) -> Path:
    """A private folder inside the cache where a new bed is made."""
    root = cache or cache_root()
    try:
        root.mkdir(parents=True, exist_ok=True)
        return Path(tempfile.mkdtemp(prefix="bed-", dir=root))
    except OSError as e:
        raise SceneError("SLSWF_CACHE", f"cannot write the bed cache {root}: {e.strerror}; set SLSWF_CACHE to a folder "
                                        "you may write to") from None


@contextmanager
def work_folder(cache: Path | None = None) -> Iterator[Path]:
    """new_work_folder, removed again unless the bed made in it was moved into the cache: on an
    error, a Ctrl-C, or SIGTERM (a batch system's time limit, `kill`), which raises Interrupted
    while the folder is made and used, where SIGTERM would kill the process (its default action,
    which left the folder behind, megabytes at a large bed). A SIGTERM whose exception was lost
    (raised in a finalizer) stops the making at its end; a second one while the folder is removed
    is ignored."""
    made: list[Path] = []

    def message(_: str) -> str:
        if made and not made[0].exists():  # moved into the cache: the bed is whole
            return "stopped by SIGTERM just after a bed was made; it is in the cache, and the next run uses it"
        return "stopped by SIGTERM while a bed was being made; nothing of it was kept: run again to make it"

    with sigterm_raises(message) as term:
        try:
            made.append(new_work_folder(cache))
            yield made[0]
            if term.received:  # its exception was raised where Python ignores it
                raise Interrupted(message("SIGTERM"))
        finally:
            term.ignore()  # a second SIGTERM while the folder is removed: ignored
            if made and made[0].exists():  # not moved into the cache: the making failed or stopped
                shutil.rmtree(made[0], ignore_errors=True)


def checksum(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def store(scene: Scene, work: Path, info: dict, cache: Path | None = None) -> BedData:
    """Finish a bed made in `work` (its bed.data written): statistics, bed.json, then one atomic
    rename into the cache, so that a half-made bed is never found."""
    folder = (cache or cache_root()) / bed_key(scene)
    xyz, radius, density, _ = read_data(work / "bed.data")
    info["stats"] = statistics(BedData(xyz=xyz, radius=radius, density=density), scene)
    info["radial_distribution"] = radial_distribution_below_surface(xyz, radius, info["stats"]["surface_height_m"])
    info["key"] = folder.name
    info["scene_bed"] = scene.bed.model_dump(mode="json")
    info["seed"] = scene.seed
    info["data_sha256"] = checksum(work / "bed.data")
    atomic_write(work / "bed.json", json.dumps(info, indent=2))
    try:
        work.rename(folder)
    except OSError:  # another process finished first
        shutil.rmtree(work, ignore_errors=True)
    return load(folder)


def load(folder: Path) -> BedData:
    """A bed folder (the cache's or a case's); CorruptBed if its files are unreadable or bed.data
    does not match the checksum bed.json records."""
    folder = Path(folder)
    try:
        info = json.loads((folder / "bed.json").read_text())
        if not isinstance(info, dict):
            raise ValueError("bed.json is not a table")
        if "data_sha256" in info and checksum(folder / "bed.data") != info["data_sha256"]:
            raise CorruptBed("bed.data does not match the checksum in bed.json")
        xyz, radius, density, _ = read_data(folder / "bed.data")
    except CorruptBed:
        raise
    except (OSError, ValueError, KeyError, IndexError, StopIteration, UnicodeDecodeError) as e:
        raise CorruptBed(f"{type(e).__name__}: {e}") from None
    if len(radius) == 0 or not np.all(np.isfinite(xyz)) or not np.all(radius > 0):
        raise CorruptBed("bed.data holds no valid particles")
    return BedData(xyz=xyz, radius=radius, density=density, info=info, folder=folder)


def copy_into(bed: BedData, dest: Path) -> None:
    """Put the bed's files in a case folder so that the case runs from its own folder."""
    assert bed.folder is not None
    if Path(bed.folder).resolve() == Path(dest).resolve():
        return
    for name in BED_FILES:
        src = bed.folder / name
        if src.exists():
            copy_file(src, dest / name)


def from_arrays(xyz: np.ndarray, radius: np.ndarray, density: float, folder: Path | None = None) -> BedData:
    """A hand-made bed (tests: two spheres, a single particle on the plate)."""
    bed = BedData(xyz=np.asarray(xyz, float), radius=np.asarray(radius, float), density=density)
    bed.info = {"pour": None, "stats": {"particles": bed.n}}
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
        box = data_box(float((bed.xyz[:, 0] + bed.radius).max()), float((bed.xyz[:, 1] + bed.radius).max()), bed.xyz, bed.radius)
        write_data(folder / "bed.data", bed.xyz, bed.radius, density, box)
        (folder / "bed.json").write_text(json.dumps(bed.info))
        bed.folder = folder
    return bed
