"""The Python API: what the command line does, for scripts and notebooks. The CLI is built on these
functions, so a case run here and one run by `slswf run` are the same folder.

    import slswf
    scene = slswf.load_scene(overrides={"laser.power": 4})   # the built-in Table 1 scene, 4 W
    case = slswf.run(scene, out="runs/p4")                   # a Case: the folder, read back
    case.summary["peak_temperature_C"], case.timeseries, case.plot.temperature_vs_time()
    sw = slswf.sweep(scene, power=[2, 4, 5], speed=[0.5, 1], out="sweeps/t1")
    sw.table, sw.cases[0].summary, sw.plot.power_speed_map()

Bad input raises `slswf.SceneError` (its `field` names the scene field) before any file is written,
as the CLI exits with status 2. Units are SI; a scene value may carry its unit ("150 um").
"""
from __future__ import annotations

import json
from collections.abc import Iterable, Iterator, Mapping, Sequence
from functools import cached_property
from pathlib import Path
from typing import Any, Union

import numpy as np
import pandas as pd

from . import analysis, report, sweep_report
from . import case as case_mod
from . import tracks as tracks_mod
from . import scene as scene_mod
from . import sweeps as sweep_mod
from .casefolder import SUMMARY, failed_summary, read_summary
from .core.errors import RunError, SceneError
from .core.figures import Figure
from .scene import Scene

Overrides = Union[Mapping[str, Any], Iterable[str], None]
SceneLike = Union[Scene, Mapping[str, Any], str, Path, None]


def _tables(source: SceneLike, overrides: Overrides) -> dict[str, Any]:
    """A scene's tables, as read and before defaults, with the overrides set."""
    if isinstance(source, Scene):
        raw = source.to_dict()
    elif isinstance(source, Mapping):
        raw = dict(source)
    elif source is None or isinstance(source, (str, Path)):
        raw = scene_mod.read(source)
    else:
        raise SceneError("scene", f"give a scene file, a dict of tables or a Scene, not {type(source).__name__}")
    if overrides is None:
        return raw
    if isinstance(overrides, Mapping):
        return scene_mod.set_values(raw, dict(overrides))
    if isinstance(overrides, str):
        overrides = [overrides]
    if not isinstance(overrides, Iterable) or not all(isinstance(o, str) for o in overrides):
        raise SceneError("overrides", 'give a dict {"laser.power": 4} or strings ["laser.power=4"]')
    return scene_mod.apply_overrides(raw, list(overrides))


def load_scene(path_or_dict: SceneLike = None, overrides: Overrides = None) -> Scene:
    """A validated scene: from a TOML file, a dict of tables (as in the file), a Scene, or None for
    the built-in seed-paper Table 1 scene. `overrides` sets fields by dotted path, as a dict
    ({"laser.power": 4, "laser.radius": "150 um"}) or as the CLI's --set strings
    (["laser.power=4"]). A bad value raises SceneError naming the field."""
    return scene_mod.from_dict(_tables(path_or_dict, overrides))


def run(scene: SceneLike = None, out: str | Path | None = None, *, overrides: Overrides = None, engine: str = "lammps",
        progress: bool = True, check: bool = True) -> Case:
    """Run one case into `out` [default: runs/<scene name>] and return it as a Case.

    A refusal (bad input, an unstable explicit time step, an effect the engine cannot run, an
    output folder that is not slswf's) raises SceneError before anything is written. A run that
    fails (a guard stopped it) leaves a failed summary.json and raises RunError, or with
    check=False returns the Case for you to look at (`case.ok` is False, `case.error` says why).
    A run stopped by SIGUSR1/SIGTERM raises slswf.Interrupted (a RunError) whatever `check`, once
    its folder is written; running it again into the same folder continues from its checkpoint."""
    s = load_scene(scene, overrides)
    folder = Path(out) if out is not None else Path("runs") / s.name
    prepared = case_mod.prepare(s, progress=progress, engine=engine) if s.layers.count == 1 else None  # a build prepares each layer
    summary = case_mod.run(s, folder, progress=progress, prepared=prepared, engine=engine)
    if summary.get("status") == "worker":  # an MPI rank other than 0: rank 0 holds the result
        return Case(folder, _summary=summary)
    result = Case(folder)
    if check and not result.ok:
        raise RunError(f"the case in {folder} failed: {result.error}")
    return result


def sweep(scene: SceneLike = None, power: Sequence[float] | None = None, speed: Sequence[float] | None = None,
          grid: Mapping[str, Sequence[Any]] | None = None, out: str | Path | None = None, *, overrides: Overrides = None,
          jobs: int | None = None, force: bool = False, progress: bool = True, all_case_figures: bool = False) -> Sweep:
    """Run the grid power (W) x speed (m/s) x grid {"key.path": values} into `out` [default:
    sweeps/<scene name>], the cases in parallel over `jobs` processes [default: the cores]. The case
    folders leave out the case figures whose main content the sweep's own figures show for every
    case (sweep_report.SHOWN_FOR_EVERY_CASE: five with the default effects); all_case_figures=True draws them, in cases an
    earlier run finished too.

    Every grid point is validated before any case runs (SceneError). Rerunning into the same
    folder skips finished cases (force=True reruns them). A failed case is a row with status
    "failed" in `Sweep.table`, not an exception."""
    axes: list[tuple[str, list[Any]]] = []
    for key, values in (("laser.power", power), ("laser.speed", speed), *(grid or {}).items()):
        if values is not None:
            if isinstance(values, (str, bytes)) or not isinstance(values, Iterable):
                raise SceneError(key, f"give a list of values, not {values!r}")
            axes.append((key, scene_mod.plain(list(values))))
    points = sweep_mod.points(axes)
    raw = _tables(scene, overrides)
    scenes = sweep_mod.resolve_tables(raw, points)
    folder = Path(out) if out is not None else Path("sweeps") / scenes[0].name
    sweep_mod.run(None, folder, points, scenes, jobs=jobs, force=force, progress=progress, all_case_figures=all_case_figures)
    return Sweep(folder)


class Plots:
    """The figures of a case as matplotlib Figures (not saved; `fig.savefig(...)` to keep one):
    one method per figure of the case's figures/ folder, e.g. `case.plot.temperature_vs_time()`.
    `names()` lists those of this case (the enabled effects add theirs)."""

    def __init__(self, case: Case):
        self._case = case

    @property
    def _analysis(self) -> analysis.Case:
        return self._case._analysis

    def temperature_field(self) -> Figure:
        """Top view at mid-scan and at the end of the scan (needs the dump)."""
        fig = report.draw_temperature_field(self._analysis)
        if fig is None:
            raise FileNotFoundError(f"{self._case.folder} holds no dump.lammpstrj (output.dumps was false)")
        return fig

    def temperature_vs_time(self) -> Figure:
        return report.draw_temperature_vs_time(self._analysis, self._case.timeseries)

    def melt_pool_vs_time(self) -> Figure:
        return report.draw_melt_pool_vs_time(self._analysis, self._case.timeseries)

    def fused_region(self, ax: Any = None) -> Figure:
        """The fused region from above, on `ax` (e.g. one panel of your own figure) or on its own."""
        return report.draw_fused_region(self._analysis, ax=ax)

    def tracks_cross_section(self) -> Figure:
        """The fused particles seen along the tracks, by track (and layer): a scan of several tracks or layers."""
        fig = tracks_mod.draw_cross_section(self._analysis, self._analysis.tracks)
        if fig is None:
            raise ValueError(f"{self._case.folder} scanned one track: no cross-section across tracks")
        return fig

    def names(self) -> list[str]:
        """The figures of this case: the four of every case, the cross-section of a scan of several
        tracks or layers, and those of its enabled effects."""
        several = len(self._analysis.tracks) > 1
        return ([Path(n).stem for n in report.CASE_FIGURES] + ["tracks_cross_section"] * several
                + [Path(n).stem for e in self._analysis.effects for n in e.figure_names])

    def __getattr__(self, name: str):
        if name.startswith("_"):
            raise AttributeError(name)
        for e in self._analysis.effects:
            if name + ".png" in e.figure_names:
                return lambda: self._effect_figure(e, name + ".png")
        raise AttributeError(f"no figure {name!r} for this case (it has {', '.join(self.names())})")

    def _effect_figure(self, effect: Any, name: str) -> Figure:
        drawn = effect.draw_figures(self._analysis, self._case.timeseries)
        if name not in drawn:
            raise ValueError(f"the effect {effect.name!r} drew no {name} for this case (nothing to show)")
        return drawn[name]

    def __dir__(self) -> list[str]:
        return sorted(set(super().__dir__()) | set(self.names()))


class Case:
    """A case folder, read back: `slswf.Case("runs/x")` opens one written by `slswf run`, a sweep or
    a Slurm batch. Tables are read when first asked for and kept."""

    def __init__(self, folder: str | Path, *, _summary: dict | None = None):
        self.folder = Path(folder)
        if _summary is None and not (self.folder / SUMMARY).is_file():
            raise FileNotFoundError(f"{self.folder} holds no {SUMMARY}: not a case folder (or the run has not finished)")
        self._given = _summary

    def __repr__(self) -> str:
        s = self.summary
        if not self.ok:
            return f"<slswf.Case {str(self.folder)!r}: failed: {s.get('error')}>"
        return (f"<slswf.Case {str(self.folder)!r}: {s['particles']} particles, peak {s['peak_temperature_C']:.1f} C, "
                f"{s['fused']['particles']} fused>")

    @cached_property
    def summary(self) -> dict[str, Any]:
        """summary.json as a dict (the output contract: docs/architecture.md, README)."""
        if self._given is not None:
            return self._given
        s = read_summary(self.folder)
        if s is None:
            raise ValueError(f"{self.folder / SUMMARY} is not readable JSON")
        return s

    @property
    def ok(self) -> bool:
        return self.summary.get("status") == "ok"

    @property
    def error(self) -> str | None:
        return self.summary.get("error")

    @cached_property
    def scene(self) -> Scene:
        """The resolved scene the case ran (scene.toml)."""
        return scene_mod.load(self.folder / "scene.toml")

    def _table(self, name: str) -> pd.DataFrame:
        path = self.folder / name
        if not path.is_file():
            raise FileNotFoundError(f"{path} does not exist: the case {'failed: ' + str(self.error) if not self.ok else 'is incomplete'}")
        return pd.read_csv(path)

    @cached_property
    def timeseries(self) -> pd.DataFrame:
        """timeseries.csv: one row per output interval (time_s, max_temperature_K, melt_area_m2, ...)."""
        return self._table("timeseries.csv")

    @cached_property
    def particles(self) -> pd.DataFrame:
        """particles.csv: one row per particle (position, radius, peak and final temperature, when fused)."""
        return self._table("particles.csv")

    @cached_property
    def ledger(self) -> pd.DataFrame:
        """ledger.csv: the cumulative energies (J) at every output interval."""
        return self._table("ledger.csv")

    @cached_property
    def run_info(self) -> dict[str, Any]:
        """run.json: the engine's record (time step, time-step limits, wall time)."""
        return json.loads((self.folder / "run.json").read_text())

    @cached_property
    def _analysis(self) -> analysis.Case:
        if not self.ok:
            raise RunError(f"the case in {self.folder} failed: {self.error}")
        return analysis.Case(self.folder)

    def frames(self) -> Iterator[pd.DataFrame]:
        """The dump frames, one DataFrame per frame (a row per particle: id, x_m, y_m, z_m,
        radius_m, temperature_K, fused so far, and the enabled effects' fields such as
        melt_fraction); the frame's time and step are in `df.attrs`."""
        a = self._analysis
        for f in a.frames:
            df = pd.DataFrame(a.frame_fields(f))
            df.attrs.update(time_s=f.time, step=f.step)
            yield df

    def universe(self):
        """The dump as an MDAnalysis Universe (positions in Å as MDAnalysis reads LAMMPS' SI
        numbers unchanged: 1 'Å' here is 1 m; the temperature is `ts.data["temperature"]`)."""
        dump = self.folder / "dump.lammpstrj"
        if not dump.is_file():
            raise FileNotFoundError(f"{dump} does not exist (output.dumps was false)")
        return analysis.open_dump(dump)

    @property
    def plot(self) -> Plots:
        return Plots(self)


class SweepPlots:
    """A sweep's comparison figures as matplotlib Figures: temperature_fields() (with dumps),
    max_temperature_vs_time(), melt_pool_vs_time(), fused_regions(), absorption_vs_depth() (the
    laser on), power_speed_map() (more than one grid point), track_overlap_vs_energy_density()
    (hatched scans)."""

    def __init__(self, sweep: Sweep):
        self._sweep = sweep

    def _draw(self, name: str) -> Figure:
        drawn = sweep_report.draw(self._sweep.folder, self._sweep.table, only={name})  # only the one asked for
        if name not in drawn:
            have = sweep_report.draw(self._sweep.folder, self._sweep.table)
            raise ValueError(f"this sweep has no {name} (it has {', '.join(Path(n).stem for n in have) or 'no finished case'})")
        return drawn[name]

    def temperature_fields(self) -> Figure:
        """Each case's temperature field from above at mid-scan, on one colour scale."""
        return self._draw("temperature_fields.png")

    def max_temperature_vs_time(self) -> Figure:
        return self._draw("max_temperature_vs_time.png")

    def melt_pool_vs_time(self) -> Figure:
        return self._draw("melt_pool_vs_time.png")

    def fused_regions(self) -> Figure:
        return self._draw("fused_regions.png")

    def absorption_vs_depth(self) -> Figure:
        """The absorbed energy's running share against depth, a curve per case (the laser on)."""
        return self._draw("absorption_vs_depth.png")

    def power_speed_map(self) -> Figure:
        return self._draw("power_speed_map.png")

    def track_overlap_vs_energy_density(self) -> Figure:
        """A sweep of hatched scans: the track overlap against the area energy density."""
        return self._draw("track_overlap_vs_energy_density.png")


class Sweep:
    """A sweep folder, read back: `slswf.Sweep("sweeps/x")` opens one written by `slswf sweep` or
    collected from a Slurm batch (`slswf collect`)."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        if not (self.folder / "sweep.csv").is_file():
            raise FileNotFoundError(f"{self.folder} holds no sweep.csv: not a finished sweep (or a Slurm batch not collected yet)")

    def __repr__(self) -> str:
        t = self.table
        return f"<slswf.Sweep {str(self.folder)!r}: {len(t)} cases, {int((t['status'] == 'ok').sum())} ok>"

    @cached_property
    def table(self) -> pd.DataFrame:
        """sweep.csv: one row per grid point (power_W, speed_m_s, status, peak_temperature_C, ...)."""
        return pd.read_csv(self.folder / "sweep.csv")

    @property
    def cases(self) -> list[Case]:
        """Every case of the table, in its order (failed ones too: look at `.ok`)."""
        return [self._case(d) for d in self.table["case_dir"]]

    def _case(self, name: str) -> Case:
        """A case folder of the sweep; one without summary.json (killed, or not run yet) as failed."""
        folder = self.folder / name
        if (folder / SUMMARY).is_file():
            return Case(folder)
        return Case(folder, _summary=failed_summary("no summary.json: the case did not finish"))

    def case(self, **values: float) -> Case:
        """The case of one grid point: sw.case(power_W=4, speed_m_s=0.5)."""
        t = self.table
        for k, v in values.items():
            if k not in t.columns:
                raise KeyError(f"sweep.csv has no column {k!r}")
            col = t[k]
            t = t[np.isclose(col, v, rtol=1e-9, atol=0)] if pd.api.types.is_numeric_dtype(col) else t[col == v]
        if len(t) != 1:
            raise KeyError(f"{len(t)} cases match {values}")
        return self._case(t["case_dir"].iloc[0])

    @property
    def plot(self) -> SweepPlots:
        return SweepPlots(self)
