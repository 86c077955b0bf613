"""Figures of a case folder: what a person would rather look at than read."""
from __future__ import annotations

import os

from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.animation import FuncAnimation, PillowWriter

from .analysis import Case
from .core.figures import save, subplots
from .core.scan import BeamPath
from .effects import REGISTRY
from .tracks import draw_cross_section

MM = 1e3


def _extent(case: Case) -> tuple[float, float, float, float]:
    g = case.grid
    return (0, g.nx * g.h * MM, 0, g.ny * g.h * MM)


def _top_image(case: Case, temperature: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The top view of `temperature` (°C per pixel, NaN where the plate shows) and where it is
    at or above T_s."""
    own = case.owner
    seen = own >= 0
    img = np.full(own.shape, np.nan)
    img[seen] = temperature[own[seen]] - 273.15
    hot = np.where(seen, temperature[np.maximum(own, 0)], np.nan) >= case.ts_sinter
    return img, hot


def _hot_contour(ax, case: Case, hot: np.ndarray) -> None:
    if hot.any():
        ax.contour(hot.T.astype(float), levels=[0.5], colors="cyan", linewidths=0.8, extent=_extent(case), origin="lower")


def top_view(ax, case: Case, temperature: np.ndarray, vmin: float, vmax: float, title: str):
    """`temperature` seen from above on `ax` (vmin..vmax K, cyan where T >= T_s); the image, for a
    colour bar."""
    img, hot = _top_image(case, temperature)
    im = ax.imshow(img.T, origin="lower", extent=_extent(case), cmap="inferno", vmin=vmin - 273.15, vmax=vmax - 273.15,
                   interpolation="nearest")
    _hot_contour(ax, case, hot)
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_aspect("equal")
    return im


def mid_scan(case: Case) -> float:
    """Half the beam's scan time (s); half the run without a beam."""
    return 0.5 * (case.scene.laser.scan_time if case.scene.effects.laser else case.simulated_time)


def draw_scan_paths(ax, case: Case) -> None:
    """The beam's tracks on a top view, white dashed."""
    for track in case.scene.laser.tracks:
        p = np.asarray(track) * MM
        ax.plot(p[:, 0], p[:, 1], "w--", lw=0.6)


def draw_temperature_field(case: Case):
    """Top view at mid-scan and at the end of the scan (like the seed paper's Fig. 9); None
    without dumps."""
    frames = case.frames_near([mid_scan(case), 2 * mid_scan(case)])
    if not frames:
        return None
    vmin = case.scene.bed.temperature
    vmax = max(float(f.temperature.max()) for f in frames)
    b = case.scene.bed
    fig, axes = (subplots(2, 1, figsize=(7, 5.2), margins=(0.6, 0.2, 0.5, 0.3), gaps=(0.0, 0.75)) if b.width < 0.6 * b.length
                 else subplots(1, 2, figsize=(9, 4.4), margins=(0.6, 0.2, 0.5, 0.4), gaps=(0.75, 0.0)))
    for ax, f in zip(axes, frames):
        im = top_view(ax, case, f.temperature, vmin, max(vmax, vmin + 1), f"t = {f.time * 1e3:.2f} ms, max {f.temperature.max() - 273.15:.0f} °C (cyan: T ≥ T_s)")
        draw_scan_paths(ax, case)
    fig.colorbar(im, ax=axes, label="temperature (°C)", shrink=0.8)
    return fig


def temperature_movie(case: Case, path: Path, fps: int = 10) -> Path | None:
    """`output.movie`: the temperature field from above at every dump frame, an animated GIF (one
    colour scale for the whole run; cyan: at or above T_s; white cross: the beam). The image is
    updated in place, frame by frame, on a layout fixed after the first frame. The top view is the
    one of the end of the run (which particle shows where): on a moving bed, as in
    temperature_field.png, positions are the final ones. Written under a temporary name, then
    renamed."""
    if not case.frames:
        return None
    vmin = case.scene.bed.temperature
    vmax = max(max(float(f.temperature.max()) for f in case.frames), vmin + 1)
    beam = BeamPath(case.scene.laser) if case.scene.effects.laser else None
    fig, ax = subplots(figsize=(7, 2.9))
    first = case.frames[0]
    im = top_view(ax, case, first.temperature, vmin, vmax, "")
    fig.colorbar(im, ax=ax, label="temperature (°C)", shrink=0.8)
    marker, = ax.plot([], [], "w+", ms=9)

    def show(f) -> None:
        img, hot = _top_image(case, f.temperature)
        im.set_data(img.T)
        for c in ax.collections[:]:  # the previous frame's contour
            c.remove()
        _hot_contour(ax, case, hot)
        ax.set_title(f"t = {f.time * 1e3:.2f} ms, max {f.temperature.max() - 273.15:.0f} °C", fontsize=9)
        on = beam is not None and beam.is_on(f.time)
        x, y = beam.position(f.time) * MM if on else (None, None)
        marker.set_data(([x], [y]) if on else ([], []))

    show(first)
    fig.canvas.draw()  # lay out once (constrained), then keep that layout for every frame
    fig.set_layout_engine("none")
    part = path.with_name(f".{path.stem}.part{path.suffix}")  # the writer takes the format from the suffix
    try:
        FuncAnimation(fig, show, frames=case.frames, cache_frame_data=False).save(part, writer=PillowWriter(fps=fps))
        os.replace(part, path)
    finally:
        part.unlink(missing_ok=True)
    return path


def draw_temperature_vs_time(case: Case, ts: pd.DataFrame):
    """Maximum and mean temperature against time (the seed paper's Fig. 10)."""
    fig, ax = subplots(figsize=(6, 3.8), margins=(0.7, 0.15, 0.5, 0.3))
    t = ts["time_s"] * 1e3
    ax.plot(t, ts["max_temperature_K"] - 273.15, label="maximum")
    ax.plot(t, ts["mean_temperature_K"] - 273.15, label="mean")
    ax.axhline(case.ts_sinter - 273.15, color="grey", ls=":", label="sintering temperature")
    if case.scene.effects.laser:
        ax.axvline(case.scene.laser.scan_time * 1e3, color="k", ls="--", lw=0.6, label="beam leaves the path")
    ax.set_xlabel("time (ms)")
    ax.set_ylabel("temperature (°C)")
    ax.set_title(f"{case.scene.name}: {case.scene.laser.power:g} W, {case.scene.laser.speed:g} m/s", fontsize=9)
    ax.legend(fontsize=8)
    return fig


def draw_melt_pool_vs_time(case: Case, ts: pd.DataFrame):
    """Melt-pool size against time (the seed paper's Fig. 12)."""
    fig, ax = subplots(figsize=(6, 3.8), margins=(0.7, 0.7, 0.5, 0.3))
    t = ts["time_s"] * 1e3
    ax.plot(t, ts["melt_area_m2"] * 1e6, label="melt pool (T ≥ T_s now)")
    ax.plot(t, ts["fused_area_m2"] * 1e6, "k--", lw=1, label="fused so far (T_s reached at any step)")
    ax.legend(fontsize=8, loc="upper left")
    ax.set_xlabel("time (ms)")
    ax.set_ylabel("projected area (mm²)")
    ax2 = ax.twinx()
    ax2.plot(t, ts["melt_particles"], color="C1", alpha=0.6, lw=0.8)
    ax2.set_ylabel("particles at or above T_s", color="C1")
    ax.set_title("melt-pool size", fontsize=9)
    return fig


def draw_fused_region(case: Case, ax=None, fused: dict | None = None):
    """Fused region (fused at any step) seen from above, with its boundary (Fig. 13), on `ax` or
    a figure of its own; `fused` is the case's summary.json `fused` where the caller has it (a
    sweep: the title's figures are then not computed again)."""
    if ax is None:
        b = case.scene.bed  # as tall as the bed's top view needs beside its colour bar: a square bed too fills the width
        _, ax = subplots(figsize=(7, min(6.0, max(2.8, 5.2 * b.width / b.length + 0.85))), margins=(0.6, 0.2, 0.5, 0.35))
    img = case.fused_image()
    extent = _extent(case)
    pk = case.particles["peak_temperature_K"].to_numpy()
    own = case.owner
    peak_img = np.where(own >= 0, pk[np.maximum(own, 0)], np.nan) - 273.15
    im = ax.imshow(peak_img.T, origin="lower", extent=extent, cmap="magma", interpolation="nearest")
    ax.figure.colorbar(im, ax=ax, label="peak temperature (°C)", shrink=0.8)
    if img.any():
        ax.contour(img.T.astype(float), levels=[0.5], colors="red", linewidths=1.2, extent=extent, origin="lower")
    f = case.fused() if fused is None else fused
    title = f"{case.scene.laser.power:g} W, {case.scene.laser.speed:g} m/s: fused {f['particles']} particles, {f['area_m2'] * 1e6:.3f} mm²"
    if f["particles"]:
        title += ", a continuous bead" if f["continuous"] else f" in {f['segments']} separate groups"
    title += " (peak T seen from above)"
    for e in case.effects:  # the effects' own overlays (sintering: its bonds)
        note = e.draw_fused_region(case, ax)
        if note:
            title += f"; {note}"
    ax.set_title(title, fontsize=8)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_aspect("equal")
    return ax.figure


CASE_FIGURES = ["temperature_field.png", "temperature_vs_time.png", "melt_pool_vs_time.png", "fused_region.png"]
FIGURES = CASE_FIGURES + ["tracks_cross_section.png", "temperature_field.gif"] + [f for e in REGISTRY.values() for f in e.figure_names]  # all a case may hold


def draw(case: Case, ts: pd.DataFrame, skip: frozenset[str] = frozenset()) -> dict:
    """A case's figures by file name (matplotlib Figures): the four of every case and those of its
    enabled effects, less those named in `skip` (not drawn at all)."""
    every = {"temperature_field.png": lambda: draw_temperature_field(case), "temperature_vs_time.png": lambda: draw_temperature_vs_time(case, ts),
             "melt_pool_vs_time.png": lambda: draw_melt_pool_vs_time(case, ts), "fused_region.png": lambda: draw_fused_region(case)}
    drawn = {name: make() for name, make in every.items() if name not in skip}
    if len(case.scene.laser.tracks) > 1 and "tracks_cross_section.png" not in skip:
        drawn["tracks_cross_section.png"] = draw_cross_section(case, case.tracks)
    for e in case.effects:
        if not set(e.figure_names) <= skip:
            drawn.update({name: fig for name, fig in e.draw_figures(case, ts).items() if name not in skip})
    return {name: fig for name, fig in drawn.items() if fig is not None}


def save_figures(case: Case, ts: pd.DataFrame, skip: frozenset[str] = frozenset()) -> list[Path]:
    """The case's PNG figures but those named in `skip`, saved in its figures/ folder (none with
    output.figures = false)."""
    if not case.scene.output.figures:
        return []
    drawn = draw(case, ts, skip)
    out = case.folder / "figures"
    if drawn:  # a sweep's case may leave every figure to the sweep's own: no empty folder then
        out.mkdir(exist_ok=True)
    return [save(fig, out / name) for name, fig in drawn.items()]


def case_figures(case: Case, ts: pd.DataFrame, skip: frozenset[str] = frozenset()) -> list[Path]:
    """The case's figures (none with output.figures = false; none named in `skip`) and its movie
    (output.movie)."""
    figs = save_figures(case, ts, skip)
    if case.scene.output.movie:
        (case.folder / "figures").mkdir(exist_ok=True)
        movie = temperature_movie(case, case.folder / "figures" / "temperature_field.gif")
        if movie is not None:
            figs.append(movie)
    return figs
