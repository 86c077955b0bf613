"""Figures that compare the cases of a sweep at a glance (seed paper Figs. 9, 10, 12, 13)."""
from __future__ import annotations

import warnings
from concurrent.futures import Executor
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.patches import Rectangle

from .analysis import Case
from .casefolder import read_summary
from .effects import REGISTRY
from .core.figures import save, subplots
from .report import draw_fused_region, draw_scan_paths, mid_scan, top_view


def _ok_cases(out: Path, table: pd.DataFrame):
    for _, r in table.iterrows():
        if r["status"] == "ok":
            yield r, Case(out / r["case_dir"]), pd.read_csv(out / r["case_dir"] / "timeseries.csv"), read_summary(out / r["case_dir"])


def _label(r) -> str:
    """Power and speed, and the value of any other field the sweep varies (its --grid columns,
    named by scene path: laser.radius -> "radius 6e-05")."""
    grid = [f"{k.rsplit('.', 1)[-1]} {f'{v:g}' if isinstance(v, float) else v}" for k, v in r.items() if "." in str(k) and v == v]
    return ", ".join([f"{r['power_W']:g} W", f"{r['speed_m_s']:g} m/s", *grid])


DPI = {"fused_regions.png": 110, "temperature_fields.png": 110}

# a case's figure -> the sweep's figure that shows its main content for every case (temperature
# field at mid-scan; maximum temperature; melt-pool and fused area; fused region): a sweep's cases
# do not draw these (0.1-0.2 s each per case, as much as a Table 1 case's engine) unless asked to.
# What only the case's own show: the field at the end of the scan on the case's own colour scale,
# the mean temperature, when the beam leaves the path, the count of molten particles.
# The effects add theirs (Effect.sweep_figures; the laser: absorption_vs_depth.png, a curve per
# distinct profile).
SHOWN_FOR_EVERY_CASE = {"temperature_field.png": "temperature_fields.png", "temperature_vs_time.png": "max_temperature_vs_time.png",
                        "melt_pool_vs_time.png": "melt_pool_vs_time.png", "fused_region.png": "fused_regions.png",
                        **{case_fig: sweep_fig for e in REGISTRY.values() for case_fig, sweep_fig in e.sweep_figures.items()}}


# a panel per case: each about what the sweep's other figures cost together (0.4-0.6 s for the
# default sweep's six cases)
ALONE = ("temperature_fields.png", "fused_regions.png")


def figures(out: Path, table: pd.DataFrame, pool: Executor | None = None) -> list[Path]:
    """Draw the sweep's figures and save them in out/figures: each of ALONE and the others as
    separate jobs of `pool`, side by side, where a pool is given."""
    (out / "figures").mkdir(exist_ok=True)
    if pool is None:
        return save_figures(out, table)
    jobs = [pool.submit(save_figures, out, table, only={name}) for name in ALONE] + [pool.submit(save_figures, out, table, besides=set(ALONE))]
    return [path for job in jobs for path in job.result()]


def save_figures(out: Path, table: pd.DataFrame, only: set[str] | None = None, besides: frozenset[str] | set[str] = frozenset()) -> list[Path]:
    """Draw and save the figures `draw` gives for `only` and `besides`."""
    return [save(fig, out / "figures" / name, dpi=DPI.get(name, 130)) for name, fig in draw(out, table, only, besides).items()]


def draw(out: Path, table: pd.DataFrame, only: set[str] | None = None, besides: frozenset[str] | set[str] = frozenset()) -> dict:
    """The sweep's figures by file name: the temperature fields at mid-scan (with dumps), maximum
    temperature and melt pool against time, the fused regions, the enabled effects' own (the
    laser's absorption against depth), and (for more than one grid point) the power-speed map;
    only those in `only`, where given, and none in `besides`."""

    def want(name: str) -> bool:
        return (only is None or name in only) and name not in besides

    cases = list(_ok_cases(out, table))
    if not cases:
        return {}
    drawn = {}
    if want("max_temperature_vs_time.png") or want("melt_pool_vs_time.png"):
        drawn.update(_time_series(cases))
    drawn = {name: fig for name, fig in drawn.items() if want(name)}
    if want("temperature_fields.png"):
        fig = _temperature_fields(cases)
        if fig is not None:
            drawn["temperature_fields.png"] = fig
    if want("fused_regions.png"):
        drawn["fused_regions.png"] = _fused_regions(cases)
    for e in REGISTRY.values():  # the effects' own, from the cases they are enabled in
        if e.sweep_figures and any(want(name) for name in e.sweep_figures.values()):
            with_it = [(_label(r), case) for r, case, _, _ in cases if e.name in case.scene.effects.enabled]
            if with_it:
                drawn.update({name: fig for name, fig in e.draw_sweep_figures(with_it).items() if want(name)})
    ok = table[table["status"] == "ok"]
    if want("power_speed_map.png"):
        fig = _power_speed_map(ok)
        if fig is not None:
            drawn["power_speed_map.png"] = fig
    if want("track_overlap_vs_energy_density.png") and "track_overlap_fraction" in ok and len(ok):
        drawn["track_overlap_vs_energy_density.png"] = draw_process_window(ok)
    return drawn


def _time_series(cases: list) -> dict:
    # fixed margins, not constrained layout: every sweep draws these (see core/figures.subplots)
    fig1, ax1 = subplots(figsize=(6.5, 4), margins=(0.7, 0.15, 0.5, 0.3))
    fig2, ax2 = subplots(figsize=(6.5, 4), margins=(0.7, 0.15, 0.5, 0.3))
    for r, case, ts, _ in cases:
        ax1.plot(ts["time_s"] * 1e3, ts["max_temperature_K"] - 273.15, label=_label(r))
        line, = ax2.plot(ts["time_s"] * 1e3, ts["melt_area_m2"] * 1e6, label=_label(r))
        ax2.plot(ts["time_s"] * 1e3, ts["fused_area_m2"] * 1e6, ls="--", lw=0.8, color=line.get_color())
    ts_c = cases[0][1].ts_sinter - 273.15
    ax1.axhline(ts_c, color="grey", ls=":", label="sintering temperature")
    ax1.set(xlabel="time (ms)", ylabel="maximum temperature (°C)", title="maximum temperature (cf. seed paper Fig. 10)")
    ax1.title.set_fontsize(10)
    ax2.set(xlabel="time (ms)", ylabel="melt-pool area, T ≥ T_s now (mm²)", title="melt pool (solid) and fused so far (dashed) (cf. Fig. 12)")
    ax2.title.set_fontsize(10)
    for ax in (ax1, ax2):
        ax.legend(fontsize=7)
    return {"max_temperature_vs_time.png": fig1, "melt_pool_vs_time.png": fig2}


def _fused_regions(cases: list):
    n = len(cases)
    fig, axes = subplots(n, 1, figsize=(7, 2.3 * n), margins=(0.6, 0.2, 0.5, 0.3), gaps=(0.0, 0.8), squeeze=False)
    for ax, (r, case, _, summary) in zip(axes[:, 0], cases):
        draw_fused_region(case, ax=ax, fused=(summary or {}).get("fused"))
    return fig


def _temperature_fields(cases: list):
    """The temperature field from above at mid-scan, a panel per case on one colour scale (the bed's
    temperature to the hottest case's maximum), so that the cases' melt pools compare at a glance
    (cf. seed paper Fig. 9); cyan: T >= T_s. Panels stacked for a long bed, up to three across for
    a wide one. A case whose dump cannot be read is left out, with a warning; None where no case
    has a dump."""
    shown = []
    for r, case, _, _ in cases:
        try:
            shown += [(r, case, frame) for frame in case.frames_near([mid_scan(case)])]
        except (OSError, ValueError) as e:  # a damaged dump costs its panel, not the sweep's figures
            warnings.warn(f"temperature_fields.png: {r['case_dir']} left out: {e}", stacklevel=2)
    if not shown:
        return None
    vmin = min(case.scene.bed.temperature for _, case, _ in shown)
    vmax = max(max(float(f.temperature.max()) for _, _, f in shown), vmin + 1)
    n = len(shown)
    b = shown[0][1].scene.bed
    aspect = max(b.width / b.length, 0.15)
    cols = 1 if aspect < 0.6 else min(n, 3)
    rows = -(-n // cols)
    image_w = 5.2 if cols == 1 else 2.6  # inches of bed across a panel
    fig, axes = subplots(rows, cols, figsize=(cols * (image_w + 0.8) + 1.3, rows * (image_w * aspect + 1.05) + 0.2),
                         margins=(0.6, 1.5, 0.5, 0.45), gaps=(0.8, 1.05), squeeze=False)
    for ax, (r, case, f) in zip(axes.flat, shown):
        im = top_view(ax, case, f.temperature, vmin, vmax, f"{_label(r)}\nt = {f.time * 1e3:.2f} ms, max {f.temperature.max() - 273.15:.0f} °C")
        ax.title.set_fontsize(8)
        draw_scan_paths(ax, case)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    # the bar in the right margin (not taken from the panels: fixed margins keep every panel's size)
    top, bottom = fig.subplotpars.top, fig.subplotpars.bottom
    w, h = fig.get_size_inches()
    bar = fig.add_axes((1 - 1.1 / w, bottom + 0.1 * (top - bottom), 0.18 / w, 0.8 * (top - bottom)))
    fig.colorbar(im, cax=bar, label="temperature (°C); cyan: T ≥ T_s")
    return fig


def _power_speed_map(ok: pd.DataFrame):
    """Peak temperature and fused area over the grid's powers and speeds; None for one point."""
    powers, speeds = sorted(ok["power_W"].unique()), sorted(ok["speed_m_s"].unique())
    if len(powers) * len(speeds) > 1:
        fig, axes = subplots(1, 2, figsize=(9, 3.6), margins=(0.75, 0.15, 0.5, 0.35), gaps=(1.0, 0.0))
        for ax, col, label, scale in ((axes[0], "peak_temperature_C", "peak temperature (°C)", 1.0),
                                      (axes[1], "fused_area_m2", "fused area (mm²)", 1e6)):
            z = np.full((len(speeds), len(powers)), np.nan)
            for _, r in ok.iterrows():
                z[speeds.index(r["speed_m_s"]), powers.index(r["power_W"])] = r[col] * scale
            im = ax.imshow(z, origin="lower", cmap="viridis", aspect="auto")
            for (i, j), v in np.ndenumerate(z):
                if np.isfinite(v):
                    ax.text(j, i, f"{v:.3g}", ha="center", va="center", color="w", fontsize=9,
                            bbox={"facecolor": "black", "alpha": 0.35, "lw": 0, "pad": 1.5})
            for _, r in ok.iterrows():  # cases that heat particles above the degradation temperature
                if (r.get("degraded_particles") or 0) > 0:
                    i, j = speeds.index(r["speed_m_s"]), powers.index(r["power_W"])
                    ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, hatch="//", edgecolor="red", lw=1.5))
                    ax.text(j, i - 0.32, f"degrades: {int(r['degraded_particles'])}", ha="center", va="center", color="red", fontsize=7,
                            bbox={"facecolor": "white", "alpha": 0.8, "lw": 0, "pad": 1.0})
            ax.set_xticks(range(len(powers)), [f"{p:g}" for p in powers])
            ax.set_yticks(range(len(speeds)), [f"{s:g}" for s in speeds])
            ax.set(xlabel="laser power (W)", ylabel="scan speed (m/s)", title=label)
            fig.colorbar(im, ax=ax)
        return fig
    return None


def draw_process_window(ok: pd.DataFrame):
    """The hatch's process window: the fused width adjacent tracks share against the area energy
    density P/(v h_s), filled where every track joined the one before, open where some did not,
    ringed red where particles passed the degradation temperature."""
    fig, ax = subplots(figsize=(6.5, 4), margins=(0.75, 0.15, 0.5, 0.3))
    e = ok["area_energy_density_J_m2"].to_numpy(float) / 1e4
    ov = ok["track_overlap_fraction"].to_numpy(float)
    said = ok["tracks_joined"].astype(str).str.lower()
    joined, apart = said.eq("true").to_numpy(), said.eq("false").to_numpy()  # neither: one track per layer
    ax.scatter(e[joined], np.nan_to_num(ov[joined]), s=45, c="C0", label="every track joined the one before")
    ax.scatter(e[apart], np.nan_to_num(ov[apart]), s=45, facecolors="none", edgecolors="C1", lw=1.5, label="a track did not join")
    single = ~(joined | apart)
    if single.any():
        ax.scatter(e[single], np.zeros(int(single.sum())), s=30, c="0.6", marker="s", label="one track: no overlap")
    bad = (ok["degraded_particles"].fillna(0).to_numpy(float) > 0)
    if bad.any():
        ax.scatter(e[bad], np.nan_to_num(ov[bad]), s=140, facecolors="none", edgecolors="red", lw=1.2, label="degrades (above T_deg)")
    middle = 0.5 * (np.nanmin(e) + np.nanmax(e)) if len(e) else 0.0
    for k, ((_, r), x, y) in enumerate(zip(ok.iterrows(), e, np.nan_to_num(ov))):
        h = r.get("laser.hatch_spacing")
        text = f"{r['power_W']:g} W, {r['speed_m_s']:g} m/s" + (f", h {h * 1e6:.0f} um" if h is not None and h == h else "")
        left = x > middle  # labels of the right half run leftwards: the last point's would leave the figure
        ax.annotate(text, (x, y), textcoords="offset points", xytext=(-4 if left else 4, 4 + 9 * (k % 3)),  # staggered: points share y = 0
                    ha="right" if left else "left", fontsize=6)
    if "interlayer_bonded_min" in ok:  # builds: where some layer did not bond to the one below
        loose = ok["interlayer_bonded_min"].fillna(0).to_numpy(float) == 0
        if loose.any():
            ax.scatter(e[loose], np.nan_to_num(ov[loose]), s=80, marker="x", c="k", label="a layer not bonded to the one below")
    ax.axhline(0.0, color="grey", lw=0.6)
    ax.set(xlabel="area energy density P/(v h_s) (J/cm²)", ylabel="fused width shared with the previous track (fraction)",
           title="hatch process window: track overlap against energy density")
    ax.legend(fontsize=7)
    return fig
