"""Analysis reads a case folder, never a live engine (so a folder collected from a cluster reads
like a local one): the dumps (slswf's own reader; `open_dump` gives MDAnalysis' Universe), `particles.csv` (per-particle peaks tracked at
every step) and `ledger.csv` (cumulative energies), and gives `timeseries.csv` and the numbers of
`summary.json`. The enabled effects add their own columns and fields."""
from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass
from io import BytesIO, StringIO
from itertools import islice
from functools import cached_property
from pathlib import Path
from typing import BinaryIO, Callable, Collection, Iterator

import numpy as np
import pandas as pd
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from . import scene as scene_mod
from .casefolder import atomic_write
from .core.csvtext import csv_text
from .core.geometry import DiscStamps, Grid, disc_union_area, kept, touching_pairs, voronoi_solid_fraction  # noqa: F401 (Grid: the type of Case.grid)
from .core.scan import BeamPath
from .effects import LEDGER_TERMS, LOSSES, SIDE_TERMS, SOURCES, enabled, fusion_temperature
from .model import exposure_grid
from .tracks import track_of, track_table

TIMESERIES_COLUMNS = ["time_s", "laser_x_m", "laser_y_m", "max_temperature_K", "mean_temperature_K", "melt_particles", "melt_area_m2", "laser_absorbed_J",
                      "fused_particles", "fused_area_m2"]  # the last two: fused at any step up to time_s


@dataclass
class Frame:
    step: int
    time: float
    temperature: np.ndarray  # by particle index (id - 1)
    xyz: np.ndarray


def open_dump(path: Path):
    """A LAMMPS dump with a temperature column as an MDAnalysis Universe (its 'Å' are metres: MDAnalysis
    reads the SI numbers unchanged)."""
    with warnings.catch_warnings():
        # masses and dt are not in a dump, and we do not need them; MDAnalysis' progress bars
        # warn in a notebook without ipywidgets, and we do not use them
        warnings.simplefilter("ignore")
        import MDAnalysis as mda  # deferred on purpose: heavy, and only needed where dumps are read

        return mda.Universe(str(path), format="LAMMPSDUMP", additional_columns=["temperature"])


FRAME = ("id", "x", "y", "z", "temperature")  # the columns a full dump frame must hold


def _skip_lines(fh: BinaryIO, n: int) -> int:
    """Read past `n` lines of a binary file; the number of lines there were (fewer at the end of
    the file; a last line without a newline counts). Newlines are counted in C, in reads of about
    the lines' size (at most a megabyte): a line at a time in Python was most of the time of
    reading past the frames of a large bed."""
    left, partial = n, False
    while left:
        at, buf = fh.tell(), fh.read(min(1 << 20, max(1 << 12, 96 * left)))
        if not buf:
            left -= partial  # the file ends in a line without its newline: it counts
            break
        found = buf.count(b"\n")
        if found >= left:
            newlines = np.flatnonzero(np.frombuffer(buf, np.uint8) == ord("\n"))
            fh.seek(at + int(newlines[left - 1]) + 1)
            return n
        left -= found
        partial = not buf.endswith(b"\n")
    return n - left


def _dump_blocks(path: Path, need: tuple[str, ...], keep: Callable[[int], bool] | None = None, start: int = 0,
                 limit: int | None = None) -> Iterator[tuple[int, int, pd.DataFrame | None]]:
    """(step, byte offset of the frame, atoms sorted by id) per frame of a LAMMPS text dump holding
    the columns `need` (any order, any others), from byte `start` on and at most `limit` frames;
    (step, offset, None) for the frames `keep` turns down (read past, not parsed). Each kept
    frame's atom block goes through pandas' C parser."""
    with open(path, "rb") as fh:
        fh.seek(start)
        read = 0
        while limit is None or read < limit:
            at = fh.tell()
            line = fh.readline()
            if not line:
                return
            if not line.startswith(b"ITEM: TIMESTEP"):
                raise ValueError(f"{path}: not a LAMMPS text dump (expected 'ITEM: TIMESTEP', read {line.decode(errors='replace').strip()[:40]!r})")
            step = int(fh.readline())
            fh.readline()  # ITEM: NUMBER OF ATOMS
            n = int(fh.readline())
            if n < 0:
                raise ValueError(f"{path}: frame at step {step} says it holds {n} atoms")
            fh.readline()  # ITEM: BOX BOUNDS ...
            for _ in range(3):
                fh.readline()
            columns = fh.readline().decode().split()[2:]  # ITEM: ATOMS id type ...
            read += 1
            if keep is not None and not keep(step):
                if _skip_lines(fh, n) != n:
                    raise ValueError(f"{path}: frame at step {step} is cut short (a truncated file?)")
                yield step, at, None
                continue
            block = b"".join(islice(fh, n))
            data = pd.read_csv(BytesIO(block), sep=r"\s+", header=None, names=columns, engine="c") if n else pd.DataFrame(columns=columns)
            missing = [c for c in need if c not in columns]
            if missing:
                raise ValueError(f"{path}: frame at step {step} has no column {missing[0]!r} (columns: {' '.join(columns)})")
            if len(data) != n or data[list(need)].isna().to_numpy().any():
                raise ValueError(f"{path}: frame at step {step} has {len(data)} atoms of {n} or missing values (a truncated file?)")
            yield step, at, data.sort_values("id", kind="stable")


def _frame(step: int, dt: float, d: pd.DataFrame) -> Frame:
    return Frame(step, step * dt, d["temperature"].to_numpy(float), d[["x", "y", "z"]].to_numpy(float))


def read_dump(path: Path, dt: float, steps: Collection[int] | None = None) -> list[Frame]:
    """Frames of a LAMMPS text dump with id, x, y, z and temperature columns (any order, any others),
    sorted by atom id (only those at `steps`, where given): 6x faster than MDAnalysis' reader
    (0.12 s against 0.75 s a frame at 1e5 atoms), the same numbers (tested against it);
    `open_dump` gives MDAnalysis' Universe of the same file."""
    keep = None if steps is None else set(steps).__contains__
    return [_frame(step, dt, d) for step, _, d in _dump_blocks(path, FRAME, keep) if d is not None]


def dump_index(path: Path) -> list[tuple[int, int]]:
    """(step, byte offset) of each frame of a LAMMPS text dump, read past without parsing them."""
    return [(step, at) for step, at, _ in _dump_blocks(path, (), lambda step: False)]


def dump_steps(path: Path) -> list[int]:
    """The steps of a LAMMPS text dump's frames, read past without parsing them."""
    return [step for step, _ in dump_index(path)]


def read_dump_at(path: Path, dt: float, offset: int) -> Frame:
    """The one frame of a LAMMPS text dump that starts at byte `offset` (from `dump_index`)."""
    ((step, _, d),) = _dump_blocks(path, FRAME, start=offset, limit=1)
    return _frame(step, dt, d)


@dataclass
class MeltRecord:
    """One output of the melt record: the particles at or above the record threshold, by index."""
    step: int
    time: float
    rows: np.ndarray  # particle indices (id - 1), ascending
    temperature: np.ndarray
    xyz: np.ndarray

    def frame(self, n: int) -> Frame:
        """As a frame of all `n` particles: temperature -inf and position NaN for the others (made
        when asked: kept whole, the frames of a large bed would need outputs x n x 32 bytes)."""
        temperature, xyz = np.full(n, -np.inf), np.full((n, 3), np.nan)
        temperature[self.rows], xyz[self.rows] = self.temperature, self.xyz
        return Frame(self.step, self.time, temperature, xyz)


def _dump_at_once(path: Path, need: tuple[str, ...]) -> list[tuple[int, dict[str, np.ndarray]]]:
    """(step, {column: values sorted by atom id}) per frame of a LAMMPS text dump whose frames hold
    the same columns, every atom line of every frame parsed in one pandas call: the melt record's
    frames are small and many, and a call per frame (_dump_blocks) was most of its reading. The same
    checks as _dump_blocks."""
    lines = Path(path).read_text().splitlines()
    frames: list[tuple[int, int, int]] = []  # (step, first atom line, atoms)
    columns: list[str] | None = None
    i = 0
    while i < len(lines):
        if not lines[i].startswith("ITEM: TIMESTEP"):
            raise ValueError(f"{path}: not a LAMMPS text dump (expected 'ITEM: TIMESTEP', read {lines[i].strip()[:40]!r})")
        try:
            step, n, cols = int(lines[i + 1]), int(lines[i + 3]), lines[i + 8].split()[2:]
        except (IndexError, ValueError):
            raise ValueError(f"{path}: the frame header at line {i + 1} is cut short (a truncated file?)") from None
        if columns is None:
            columns = cols
            missing = [c for c in need if c not in columns]
            if missing:
                raise ValueError(f"{path}: frame at step {step} has no column {missing[0]!r} (columns: {' '.join(columns)})")
        elif cols != columns:
            raise ValueError(f"{path}: frame at step {step} has columns {' '.join(cols)}, the first frame {' '.join(columns)}")
        if i + 9 + n > len(lines):
            raise ValueError(f"{path}: frame at step {step} is cut short (a truncated file?)")
        frames.append((step, i + 9, n))
        i += 9 + n
    total = sum(n for _, _, n in frames)
    if not total:
        return [(step, {c: np.zeros(0) for c in need}) for step, _, _ in frames]
    text = "\n".join(ln for _, start, n in frames for ln in lines[start:start + n])
    try:
        data = pd.read_csv(StringIO(text), sep=r"\s+", header=None, names=columns, engine="c")
        values = {c: data[c].to_numpy(float) for c in need}
    except (ValueError, pd.errors.ParserError):
        raise ValueError(f"{path}: an atom line holds what is not a number (a truncated or edited file?)") from None
    if len(data) != total or any(np.isnan(v).any() for v in values.values()):
        raise ValueError(f"{path}: {len(data)} atom lines of {total} or missing values (a truncated file?)")
    out, at = [], 0
    for step, _, n in frames:
        block = {c: v[at:at + n] for c, v in values.items()}
        order = np.argsort(block["id"], kind="stable") if "id" in block else slice(None)
        out.append((step, {c: v[order] for c, v in block.items()}))
        at += n
    return out


def read_melt_record(path: Path, dt: float, n: int) -> list[MeltRecord]:
    """The melt record (melt.lammpstrj: at every output the particles at or above the record
    threshold) of a bed of `n` particles."""
    records = []
    for step, d in _dump_at_once(path, ("id", "x", "y", "z", "temperature")):
        rows = d["id"].astype(np.int64) - 1
        bad = rows[(rows < 0) | (rows >= n)]
        if len(bad):
            raise ValueError(f"{path}: frame at step {step} names particle {int(bad[0]) + 1}, not one of the bed's 1..{n}")
        records.append(MeltRecord(step, step * dt, rows, d["temperature"], np.column_stack([d["x"], d["y"], d["z"]])))
    return records


class Case:
    """A finished run's folder, read back."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.scene = scene_mod.load(self.folder / "scene.toml")
        self.particles = pd.read_csv(self.folder / "particles.csv")
        self.ledger = pd.read_csv(self.folder / "ledger.csv")

    @cached_property
    def dt(self) -> float:
        return json.loads((self.folder / "run.json").read_text())["timestep_s"]

    @cached_property
    def effects(self):
        return enabled(self.scene)

    @cached_property
    def bed_info(self) -> dict:
        """The case's bed.json (its statistics), or {} where the folder has none."""
        try:
            return json.loads((self.folder / "bed.json").read_text())
        except (OSError, ValueError):
            return {}

    @property
    def simulated_time(self) -> float:
        return float(self.ledger["time_s"].iloc[-1])

    @cached_property
    def frames(self) -> list[Frame]:
        dump = self.folder / "dump.lammpstrj"
        return read_dump(dump, self.dt) if dump.exists() else []

    def frames_near(self, times: list[float]) -> list[Frame]:
        """The full dump frame nearest each time (only those are read; [] without a dump)."""
        if "frames" in self.__dict__:  # read already
            have = self.frames
            return [min(have, key=lambda f: abs(f.time - t)) for t in times] if have else []
        dump = self.folder / "dump.lammpstrj"
        index = dump_index(dump) if dump.exists() else []
        if not index:
            return []
        want = [min(index, key=lambda frame: abs(frame[0] * self.dt - t)) for t in times]
        read = {at: read_dump_at(dump, self.dt, at) for _, at in dict.fromkeys(want)}  # one pass to find them, a seek to each
        return [read[at] for _, at in want]

    @cached_property
    def melt_records(self) -> list[MeltRecord]:
        """The melt record (every output: the particles at or above record_threshold), or [] where
        the folder has none (older case folders)."""
        record = self.folder / "melt.lammpstrj"
        return read_melt_record(record, self.dt, len(self.particles)) if record.exists() else []

    @property
    def radius(self) -> np.ndarray:
        return self.particles["radius_m"].to_numpy()

    @property
    def xyz(self) -> np.ndarray:
        return self.particles[["x_m", "y_m", "z_m"]].to_numpy()

    @cached_property
    def grid(self) -> Grid:
        return exposure_grid(self.scene, float(self.radius.min()))

    @cached_property
    def stamps(self) -> DiscStamps:
        """The discs of the particles at their final positions, for union areas of subsets."""
        xyz, r = self.xyz, self.radius
        return kept("stamps", self.grid, xyz, r, lambda: DiscStamps(self.grid, xyz, r))

    @cached_property
    def track_assignment(self):
        """The scan and the track that fused each particle (slswf/tracks.py track_of): computed once
        for particles.csv, tracks.csv and the cross-section."""
        return track_of(self)

    @cached_property
    def tracks(self) -> pd.DataFrame:
        """tracks.csv: each track of the scan, what it fused and how it joined the one before
        (slswf/tracks.py)."""
        return track_table(self)

    @cached_property
    def owner(self) -> np.ndarray:
        return self.stamps.owner()

    @property
    def ts_sinter(self) -> float:
        """The melt-pool threshold of the figures and melt_* columns: the sintering temperature."""
        return self.scene.material.sintering_temperature

    @cached_property
    def t_fuse(self) -> float:
        """The temperature at which a particle counts as fused (slswf.effects.fusion_temperature)."""
        return fusion_temperature(self.scene)

    def fused_mask(self) -> np.ndarray:
        return self.particles["peak_temperature_K"].to_numpy() >= self.t_fuse

    def add_effect_columns(self) -> None:
        """Append the layer and track that fused each particle (fused_by_layer, fused_by_track, from
        1; 0: not fused) and the enabled effects' per-particle columns to particles.csv."""
        beam, k = self.track_assignment
        n = len(beam.tracks)
        extra: dict[str, np.ndarray] = {"fused_by_layer": np.where(k >= 0, k // n + 1, 0), "fused_by_track": np.where(k >= 0, k % n + 1, 0)}
        for e in self.effects:
            extra.update(e.particle_columns(self))
        if extra:
            for k, v in extra.items():
                self.particles[k] = v
            atomic_write(self.folder / "particles.csv", csv_text(self.particles))

    def timeseries(self) -> pd.DataFrame:
        path = BeamPath(self.scene.laser)
        # each output from the melt record (only the particles at or above the threshold), an output
        # it lacks from the full frames (a folder without the record)
        records = {r.step: r for r in self.melt_records}
        n = len(self.particles)
        times = [float(x) for x in self.ledger["time_s"]]
        steps = [round(t / self.dt) for t in times]  # the output of each ledger row
        full = {f.step: f for f in self.frames} if any(s not in records for s in steps) else {}
        t_fused = self.particles["time_fused_s"].to_numpy()
        frozen = not any(e.moves_atoms for e in self.effects)  # every frame at the final positions
        # fused so far at each output: at any step up to it (NaN, never fused, compares False)
        fused_areas = self.stamps.areas_by(t_fused, [t + 1e-12 for t in times])
        rows = []
        for step, t, area_fused, (_, led) in zip(steps, times, fused_areas, self.ledger.iterrows()):
            f = records[step].frame(n) if step in records else full.get(step)
            bx, by = path.position(t) if self.scene.effects.laser else (math.nan, math.nan)
            if f is not None:
                melt = f.temperature >= self.ts_sinter
                area = self.stamps.area(melt) if frozen else disc_union_area(self.grid, f.xyz[melt], self.radius[melt])
                n_melt = int(melt.sum())
            else:
                n_melt, area = -1, math.nan
            rows.append({
                "time_s": t, "laser_x_m": float(bx), "laser_y_m": float(by),
                "max_temperature_K": float(led["max_temperature_K"]), "mean_temperature_K": float(led["mean_temperature_K"]),
                "melt_particles": n_melt, "melt_area_m2": area, "laser_absorbed_J": float(led["laser_absorbed_J"]),
                "fused_particles": int((t_fused <= t + 1e-12).sum()), "fused_area_m2": float(area_fused),
                **{k: v for e in self.effects for k, v in e.frame_columns(self, f).items()},
            })
        return pd.DataFrame(rows, columns=TIMESERIES_COLUMNS + [c for e in self.effects for c in e.timeseries_columns()])

    def frame_fields(self, frame: Frame) -> dict[str, np.ndarray]:
        """The per-particle fields of one dump frame, by particle index: position, radius,
        temperature, fused so far (at any step up to the frame) and the enabled effects' fields."""
        fused = self.particles["time_fused_s"].to_numpy() <= frame.time + 1e-12  # NaN (never fused) compares False
        fields = {"id": self.particles["id"].to_numpy(), "x_m": frame.xyz[:, 0], "y_m": frame.xyz[:, 1], "z_m": frame.xyz[:, 2],
                  "radius_m": self.radius, "temperature_K": frame.temperature, "fused": fused}
        for e in self.effects:
            fields.update(e.frame_fields(self, frame))
        return fields

    def fused(self) -> dict:
        """summary.json `fused` of the folder's particles (computed once: the summary and the
        fused-region figure both ask; a copy each time)."""
        if "_fused" not in self.__dict__:
            self.__dict__["_fused"] = self._fused()
        return dict(self.__dict__["_fused"])

    def _fused(self) -> dict:
        m = self.fused_mask()
        xyz, r = self.xyz[m], self.radius[m]
        out = {"particles": int(m.sum()), "area_m2": 0.0, "width_m": 0.0, "depth_m": 0.0, "length_m": 0.0,
               "taken_at_s": float(self.ledger["time_s"].iloc[-1]), "segments": 0, "continuous": False,
               "relative_density": None, "relative_density_particles": 0}
        if not m.any():
            return out
        # solid fraction of the fused region: the fused particles' volume over their Voronoi cells'
        out["relative_density"], out["relative_density_particles"] = voronoi_solid_fraction(self.xyz, self.radius, m)
        p = np.asarray(self.scene.laser.tracks[0], float)
        u = (p[1] - p[0]) / np.linalg.norm(p[1] - p[0])  # along the first track's first segment
        n = np.array([-u[1], u[0]])
        along, across = xyz[:, :2] @ u, xyz[:, :2] @ n
        # the bead along the first segment: its fused particles within a beam radius of the track
        band = np.abs(across - p[0] @ n) <= self.scene.laser.radius + r
        segments, continuous = self._bead(xyz[band], r[band], along[band] - p[0] @ u, float(np.linalg.norm(p[1] - p[0])))
        out.update({
            "area_m2": self.stamps.area(m),
            "length_m": float((along + r).max() - (along - r).min()),
            "width_m": float((across + r).max() - (across - r).min()),
            "depth_m": float((xyz[:, 2] + r).max() - (xyz[:, 2] - r).min()),
            "segments": segments, "continuous": continuous,
        })
        return out

    @staticmethod
    def _bead(xyz: np.ndarray, r: np.ndarray, along: np.ndarray, length: float) -> tuple[int, bool]:
        """(segments, continuous): the track's fused particles' groups connected through contacts, and
        whether one group covers the first path segment end to end without a gap (its particles'
        extents along the track, [s - r, s + r], cover [0, length]): a continuous bead."""
        n = len(r)
        if n == 0:
            return 0, False
        pairs = touching_pairs(xyz, r)
        g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])) if len(pairs) else ([], ([], [])), shape=(n, n))
        count, label = connected_components(g, directed=False)
        for k in range(count):
            member = label == k
            lo, hi = np.clip(along[member] - r[member], 0, length), np.clip(along[member] + r[member], 0, length)
            keep = hi > lo
            lo, hi = lo[keep], hi[keep]
            if not len(lo) or lo.min() > 0 or hi.max() < length:
                continue
            order = np.argsort(lo)
            reach = np.maximum.accumulate(hi[order])
            if not (lo[order][1:] > reach[:-1]).any():  # no interval starts beyond all before it end
                return count, True
        return count, False

    def fused_image(self) -> np.ndarray:
        m = self.fused_mask()
        return self.stamps.mask(m)

    def energy(self) -> dict:
        """Cumulative energies at the end (J; losses positive) and how well the ledger closes:
        balance_error = |stored - (sources - losses)| / sources, or over the round-off of the
        particles' heat content (1e-9 of it, as the energy check takes it) where that is larger:
        a source of 1e-19 J must not read as a ledger 100 % open."""
        last = self.ledger.iloc[-1]
        value = {t: float(last[t]) if t in last else 0.0 for t in (*LEDGER_TERMS, *SIDE_TERMS)}
        sources = sum(value[t] for t in SOURCES)
        losses = sum(value[t] for t in LOSSES)
        stored = float(last["stored_J"])
        # without a source, relative to what moved; never below the round-off of the particles'
        # temperatures (1e-9 of their heat content): a closed ledger reads 0, not 1
        m = self.scene.material
        content = float(np.sum(m.density * 4.0 / 3.0 * np.pi * self.radius**3 * m.specific_heat) * self.scene.bed.temperature)
        scale = max(sources if sources > 0 else max(abs(stored), abs(losses)), 1e-9 * content, 1e-300)
        return {**{t: value[t] for t in LEDGER_TERMS}, "stored_J": stored,
                "balance_error": abs(stored - (sources - losses)) / scale, **{t: value[t] for t in SIDE_TERMS}}

    def degraded(self) -> int | None:
        """Particles whose peak exceeded the material's degradation temperature (None: not given)."""
        t = self.scene.material.degradation_temperature
        if t is None:
            return None
        return int((self.particles["peak_temperature_K"].to_numpy() > t).sum())

    def warnings(self) -> list[str]:
        out = []
        n, t = self.degraded(), self.scene.material.degradation_temperature
        if n:
            out.append(f"{n} particles exceeded the degradation temperature {t:.2f} K ({t - 273.15:.0f} C) of the material: "
                       f"the polymer would decompose there (peak {self.peak()[0]:.1f} K); lower the power or raise the speed")
        return out

    def peak(self) -> tuple[float, float]:
        pk = self.particles["peak_temperature_K"].to_numpy()
        i = int(np.argmax(pk))
        return float(pk[i]), float(self.particles["time_of_peak_s"].iloc[i])
