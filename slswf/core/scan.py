"""The beam's scan: where the beam centre is at time t and whether it is on. Kinematics only;
what the beam deposits is the laser effect's law. Every engine takes the beam from here.

A scan is a list of tracks, each a polyline the beam follows at constant speed with the beam on
(seed paper eq. 11: one polyline, `laser.pattern = "path"`), and between two tracks a jump of
`jump_time` with the beam off, its centre moving straight to the next track's start. A hatch
(`laser.pattern = "hatch"`) is one straight track per hatch line over a rectangle:
`hatch_vectors` gives them."""
from __future__ import annotations

import math
from typing import Protocol, Sequence

import numpy as np

Point = tuple[float, float]


class ScanSpec(Protocol):
    speed: float

    @property
    def tracks(self) -> list[list[Point]]: ...

    @property
    def jump_time(self) -> float: ...


def hatch_vectors(region: Sequence[Point], spacing: float, angle_deg: float, strategy: str) -> list[list[Point]]:
    """The hatch lines over the rectangle `region` = [(x0, y0), (x1, y1)], each as [start, end]:
    parallel lines at `angle_deg` to the x axis, `spacing` apart, the set centred across the
    rectangle (lines at both edges when the width is a whole number of spacings), clipped to it,
    taken in order across; serpentine reverses every other line, raster runs them all one way."""
    (xa, ya), (xb, yb) = region
    x0, x1, y0, y1 = min(xa, xb), max(xa, xb), min(ya, yb), max(ya, yb)
    th = math.radians(angle_deg)
    u = np.round([math.cos(th), math.sin(th)], 15)  # cos 90 degrees is 0, not 6e-17
    n = np.array([-u[1], u[0]])
    corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    lo, hi = float((corners @ n).min()), float((corners @ n).max())
    count = int(math.floor((hi - lo) / spacing * (1 + 1e-12) + 1e-9)) + 1
    first = lo + 0.5 * ((hi - lo) - (count - 1) * spacing)
    out: list[list[Point]] = []
    for k in range(count):
        c = first + k * spacing
        # the line {p: p.n = c} is p = c n + s u; keep the s inside the rectangle (slab clipping)
        s_lo, s_hi = -math.inf, math.inf
        for axis, (a, b) in enumerate(((x0, x1), (y0, y1))):
            base, step = c * n[axis], u[axis]
            if abs(step) < 1e-15:
                if not a - 1e-15 <= base <= b + 1e-15:
                    s_lo, s_hi = 1.0, 0.0
            else:
                t1, t2 = sorted(((a - base) / step, (b - base) / step))
                s_lo, s_hi = max(s_lo, t1), min(s_hi, t2)
        if s_hi - s_lo <= 1e-12 * max(x1 - x0, y1 - y0):
            continue  # a line through a corner only
        p, q = c * n + s_lo * u, c * n + s_hi * u
        # clip rounding back inside the rectangle
        p, q = np.clip(p, [x0, y0], [x1, y1]), np.clip(q, [x0, y0], [x1, y1])
        seg = [(float(p[0]), float(p[1])), (float(q[0]), float(q[1]))]
        if strategy == "serpentine" and len(out) % 2 == 1:
            seg.reverse()
        out.append(seg)
    return out


def polyline_length(points: Sequence[Point]) -> float:
    return sum(math.dist(a, b) for a, b in zip(points, points[1:]))


class BeamPath:
    """The scan as a function of time: tracks k = 0, 1, ... on over [t_on[k], t_off[k]], the jumps
    between them off; after the last track the beam is off, resting at its last point."""

    def __init__(self, laser: ScanSpec):
        self.speed = laser.speed
        self.tracks = [np.asarray(t, float) for t in laser.tracks]
        jump = float(laser.jump_time)
        self.t_on, self.t_off, self.knots = [], [], []  # knots[k]: times of track k's points
        t = 0.0
        for k, p in enumerate(self.tracks):
            if k:
                t += jump
            seg = np.hypot(*np.diff(p, axis=0).T)
            times = t + np.r_[0.0, np.cumsum(seg)] / laser.speed
            self.t_on.append(t)
            self.t_off.append(float(times[-1]))
            self.knots.append(times)
            t = float(times[-1])
        self.t_on, self.t_off = np.asarray(self.t_on), np.asarray(self.t_off)
        self.t_end = float(self.t_off[-1])
        self.on_time = float(np.sum(self.t_off - self.t_on))

    def track_at(self, t: float | np.ndarray) -> np.ndarray:
        """Index of the track that is on at t, or was the last on before t (-1 before the scan)."""
        return np.searchsorted(self.t_on, np.asarray(t, float), side="right") - 1

    def position(self, t: float | np.ndarray) -> np.ndarray:
        """Beam centre (x, y) at time t: on a track, along it; in a jump, on the straight line to the
        next track's start; before the scan at its first point, after it at its last."""
        t = np.clip(np.asarray(t, float), 0.0, self.t_end)
        flat = np.atleast_1d(t)
        out = np.empty((len(flat), 2))
        k = np.clip(self.track_at(flat), 0, len(self.tracks) - 1)
        for j in np.unique(k):
            at = k == j
            tt = flat[at]
            p, times = self.tracks[j], self.knots[j]
            x, y = np.interp(tt, times, p[:, 0]), np.interp(tt, times, p[:, 1])
            if j + 1 < len(self.tracks):  # in the jump after track j
                a, b = self.t_off[j], self.t_on[j + 1]
                jumping = tt > a
                if jumping.any():
                    f = (tt[jumping] - a) / (b - a)
                    q = self.tracks[j + 1][0]
                    x[jumping] = p[-1, 0] + f * (q[0] - p[-1, 0])
                    y[jumping] = p[-1, 1] + f * (q[1] - p[-1, 1])
            out[at, 0], out[at, 1] = x, y
        return out.reshape(np.shape(t) + (2,))

    def point(self, t: float) -> Point:
        """`position` of one time, without the array work (the laser's per-step call): the same
        arithmetic, so the same numbers to the bit."""
        t = min(max(float(t), 0.0), self.t_end)
        k = min(max(int(np.searchsorted(self.t_on, t, side="right")) - 1, 0), len(self.tracks) - 1)
        p, times = self.tracks[k], self.knots[k]
        if k + 1 < len(self.tracks) and t > self.t_off[k]:  # in the jump after track k
            a, b = self.t_off[k], self.t_on[k + 1]
            f = (t - a) / (b - a)
            q = self.tracks[k + 1][0]
            return float(p[-1, 0] + f * (q[0] - p[-1, 0])), float(p[-1, 1] + f * (q[1] - p[-1, 1]))
        return float(np.interp(t, times, p[:, 0])), float(np.interp(t, times, p[:, 1]))

    def is_on(self, t: float) -> bool:
        k = int(self.track_at(t))
        return k >= 0 and t <= self.t_off[k]

    def pieces(self, t0: float, t1: float, t_mid: float) -> list[tuple[float, float]]:
        """The beam over the step [t0, t1]: for every track it is on during the step, (fraction of
        the step, the time at which to take its position). A step wholly inside a track gives
        [(1, t_mid)]; a step that starts or ends a track counts only its overlap with that track, at
        the overlap's midpoint, so that the energy delivered is exactly P x the on-time for any
        step; a jump shorter than a step gives a piece on each side of it."""
        slack = 1e-9 * (t1 - t0)  # rounding of step x dt is not a switch
        first = max(int(self.track_at(t0 + slack)), 0)
        out = []
        for k in range(first, len(self.tracks)):
            on, off = self.t_on[k], self.t_off[k]
            if on >= t1 - slack:
                break
            a = t0 if t0 >= on - slack else on
            b = t1 if t1 <= off + slack else off
            if b <= a:
                continue
            out.append((1.0, t_mid) if a == t0 and b == t1 else ((b - a) / (t1 - t0), 0.5 * (a + b)))
        return out

    def on_until(self, t: float) -> float:
        """Time the beam has been on by time t (s)."""
        return float(np.sum(np.clip(np.minimum(self.t_off, t) - self.t_on, 0.0, None)))
