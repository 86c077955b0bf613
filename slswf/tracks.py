"""Per track of a scan: what each hatch line fused, how wide, and whether it joined the one before
(tracks.csv, the summary's fused.tracks, fused.track_overlap_fraction, fused.tracks_joined).

A fused particle belongs to the track that fused it: within the layer during which it was first
at the fusion temperature, of the tracks started by then, the one whose line passes nearest to it
(the latest started is not always it: a particle under a line can reach that temperature by
conduction after the beam has gone on to the next line). The tracks' fused bands partition the
fused particles. Across a track (perpendicular to its first segment), its band's half-width w_k
is taken on the side away from the track before it (track 1: away from track 2), where no
earlier track fused anything (on a line along the bed's edge, with nothing beyond it, on its
other side). The track's fused width is 2 w_k (a melt zone symmetric about the line), and the
width it shares with the previous track, d apart, is w_(k-1) + w_k - d when positive (at most
the narrower width): overlap_fraction = that over 2 w_k, at most 1. The side facing the previous
track, preheated by it, fuses somewhat wider than this symmetric estimate, so the overlap is a
lower bound. joined_previous: a particle of the band touches one of the previous track's band
(the fused region is one body across the two lines)."""
from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
from matplotlib.collections import EllipseCollection

from .core.figures import subplots
from .core.geometry import touching_pairs
from .core.scan import BeamPath

TRACK_COLUMNS = ["layer", "track", "t_on_s", "t_off_s", "x0_m", "y0_m", "x1_m", "y1_m", "peak_temperature_K", "fused_particles",
                 "width_m", "overlap_fraction", "joined_previous"]


def _frame(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors along and across a track's first segment."""
    u = (p[1] - p[0]) / np.linalg.norm(p[1] - p[0])
    return u, np.array([-u[1], u[0]])


def distance_to(track: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Distance in the top plane from each point to a polyline."""
    best = np.full(len(xy), np.inf)
    for a, b in zip(track[:-1], track[1:]):
        d = b - a
        s = np.clip(((xy - a) @ d) / float(d @ d), 0.0, 1.0)
        best = np.minimum(best, np.hypot(*(xy - a - s[:, None] * d).T))
    return best


def stages(case) -> list[float]:
    """Start times of the case's layers (s): [0] for one layer; a build's run.json lists them."""
    try:
        layers = json.loads((case.folder / "run.json").read_text()).get("layers")
    except (OSError, ValueError):
        layers = None
    return [float(x["t_start_s"]) for x in layers] if layers else [0.0]


def layer_index(starts: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Index of the layer each time belongs to (NaN times: -1)."""
    t = np.asarray(t, float)
    return np.where(np.isnan(t), -1, _local(starts, np.nan_to_num(t))[0])


def _local(starts: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(layer index, time since that layer's start) of each time."""
    # a layer's run ends at the next one's start: that instant (its last step) is the earlier layer's
    s = np.clip(np.searchsorted(starts, t, side="left") - 1, 0, len(starts) - 1)
    return s, t - starts[s]


def track_of(case) -> tuple[BeamPath, np.ndarray]:
    """The scan and the track that fused each particle (-1: never fused), numbered over all layers
    (layer s, track j: s x tracks per layer + j). Within the layer during which it was first at the
    fusion temperature, of the tracks started by then, the one whose line passes nearest to it (a
    particle under a line may reach that temperature by conduction after the beam has moved on to
    the next line)."""
    beam = BeamPath(case.scene.laser)
    n = len(beam.tracks)
    starts = np.asarray(stages(case))
    t_fused = case.particles["time_fused_s"].to_numpy()
    fused = ~np.isnan(t_fused)
    layer, local = _local(starts, t_fused[fused])
    latest = np.clip(beam.track_at(local), 0, n - 1)
    xy = case.xyz[fused, :2]
    dist = np.stack([distance_to(t, xy) for t in beam.tracks], axis=1)
    dist[np.arange(n)[None, :] > latest[:, None]] = np.inf  # not started yet
    k = np.full(len(t_fused), -1)
    k[fused] = layer * n + np.argmin(dist, axis=1) if len(xy) else []
    return beam, k


def track_table(case) -> pd.DataFrame:
    """tracks.csv: one row per track of the scan, layer by layer."""
    beam, k = case.track_assignment
    starts = np.asarray(stages(case))
    xyz, r = case.xyz, case.radius
    peak = case.particles["peak_temperature_K"].to_numpy()
    layer_of_peak, local_peak = _local(starts, case.particles["time_of_peak_s"].to_numpy())
    n = len(beam.tracks)
    peak_track = layer_of_peak * n + np.clip(beam.track_at(local_peak), 0, n - 1)
    _, nrm = _frame(beam.tracks[0])
    across = xyz[:, :2] @ nrm
    centre = np.array([float(t[0] @ nrm) for t in beam.tracks])  # each line's offset across (straight, parallel tracks)
    half = np.full(n * len(starts), math.nan)
    for g in range(len(half)):
        j = g % n
        band = k == g
        if not band.any():
            continue
        if n == 1:
            half[g] = 0.5 * float((across[band] + r[band]).max() - (across[band] - r[band]).min())
            continue
        other = centre[j - 1] if j else centre[1]
        away = 1.0 if centre[j] >= other else -1.0
        side = (across[band] - centre[j]) * away
        outer = side >= 0
        if not outer.any():  # a line on the bed's edge: nothing beyond it; its inner side then
            side, outer = -side, side <= 0
        half[g] = float((side[outer] + r[band][outer]).max())
    pairs = touching_pairs(xyz[k >= 0], r[k >= 0])
    kk = k[k >= 0]
    linked = {(min(a, b), max(a, b)) for a, b in zip(kk[pairs[:, 0]], kk[pairs[:, 1]]) if a != b} if len(pairs) else set()
    heated = local_peak > 0  # a peak at a layer's start is the temperature it started from: never heated since
    rows = []
    for g in range(len(half)):
        s, j = divmod(g, n)
        p = beam.tracks[j]
        # the highest peak (tracked every step) of the particles that peaked in its window, from its start
        # to the next track's (the bed's hottest moment near the previous track's end is that track's)
        in_band = (peak_track == g) & heated
        highest = float(peak[in_band].max()) if in_band.any() else math.nan
        overlap = math.nan
        if j and half[g] > 0 and half[g - 1] > 0:  # NaN (a track that fused nothing) compares False
            shared = min(half[g - 1] + half[g] - abs(centre[j] - centre[j - 1]), 2 * half[g - 1], 2 * half[g])
            overlap = min(max(shared, 0.0) / (2 * half[g]), 1.0)
        rows.append({
            "layer": s + 1, "track": j + 1, "t_on_s": float(starts[s] + beam.t_on[j]), "t_off_s": float(starts[s] + beam.t_off[j]),
            "x0_m": float(p[0, 0]), "y0_m": float(p[0, 1]), "x1_m": float(p[-1, 0]), "y1_m": float(p[-1, 1]),
            "peak_temperature_K": highest,
            "fused_particles": int((k == g).sum()), "width_m": 0.0 if math.isnan(half[g]) else 2 * half[g],
            "overlap_fraction": overlap, "joined_previous": (g - 1, g) in linked if j else None,  # none before a layer's first
        })
    return pd.DataFrame(rows, columns=TRACK_COLUMNS)


def summary(table: pd.DataFrame) -> dict:
    """The summary's per-scan figures: tracks (over all layers), their mean overlap with the one
    before in their layer (null for a single track, or where a track fused nothing) and whether
    each joined the one before."""
    later = table[table["track"] > 1]
    ov = later["overlap_fraction"].to_numpy(float)
    fused = int(table["fused_particles"].sum()) > 0  # nothing fused: nothing joined or did not
    return {"tracks": int(len(table)),
            "track_overlap_fraction": float(np.mean(ov)) if len(ov) and not np.isnan(ov).any() else None,
            "tracks_joined": bool(later["joined_previous"].astype(bool).all()) if len(later) and fused else None}


def draw_cross_section(case, table: pd.DataFrame):
    """figures/tracks_cross_section.png: the fused particles seen along the tracks, coloured by the
    track that fused them, the lines' positions and their fused widths marked (several tracks only)."""
    if len(table) < 2:
        return None
    beam, k = case.track_assignment
    _, nrm = _frame(beam.tracks[0])
    xyz, r = case.xyz, case.radius
    across, z = xyz[:, :2] @ nrm * 1e3, xyz[:, 2] * 1e3
    fig, ax = subplots(figsize=(7, 3.2), margins=(0.6, 0.2, 0.5, 0.5))  # drawn by every layer of a hatched build
    cold = k < 0
    ax.add_collection(EllipseCollection(2 * r[cold] * 1e3, 2 * r[cold] * 1e3, 0, units="xy", offsets=np.c_[across[cold], z[cold]],
                                        offset_transform=ax.transData, facecolors="0.85", edgecolors="none"))
    colours = [f"C{j % 10}" for j in k[~cold]]
    ax.add_collection(EllipseCollection(2 * r[~cold] * 1e3, 2 * r[~cold] * 1e3, 0, units="xy",
                                        offsets=np.c_[across[~cold], z[~cold]], offset_transform=ax.transData,
                                        facecolors=colours, edgecolors="k", linewidths=0.2))
    top = float((z + r * 1e3).max())
    for j, row in table.iterrows():
        c = float(np.array([row.x0_m, row.y0_m]) @ nrm) * 1e3
        if row.layer == 1:
            ax.axvline(c, color=f"C{j % 10}", ls="--", lw=0.6)
        if row.width_m > 0:
            level = top * (1.02 + 0.04 * row.layer)
            ax.plot([c - row.width_m * 5e2, c + row.width_m * 5e2], [level] * 2, color=f"C{j % 10}", lw=2)
    ax.autoscale_view()
    ax.set_aspect("equal")
    later = table[table["track"] > 1]
    layers = int(table["layer"].max())  # joined_previous of later tracks: True or False
    ax.set_title(f"fused particles by track{' and layer' if layers > 1 else ''}, seen along the tracks (grey: not fused)\n"
                 f"bars: fused widths{', layer by layer' if layers > 1 else ''}; {int(later['joined_previous'].astype(bool).sum())} of "
                 f"{len(later)} tracks joined to the one before", fontsize=8)
    ax.set_xlabel("across the tracks (mm)")
    ax.set_ylabel("z (mm)")
    return fig
