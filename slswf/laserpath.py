"""The beam: a Gaussian (seed paper eq. 12) moving along a polyline at constant speed (eq. 11)."""
from __future__ import annotations

import math

import numpy as np

from .scene import Laser


class BeamPath:
    def __init__(self, laser: Laser):
        self.p = np.asarray(laser.path, float)
        seg = np.diff(self.p, axis=0)
        self.seg_len = np.hypot(seg[:, 0], seg[:, 1])
        self.t_start = np.r_[0.0, np.cumsum(self.seg_len)] / laser.speed
        self.t_end = float(self.t_start[-1])
        self.speed = laser.speed

    def position(self, t: float | np.ndarray) -> np.ndarray:
        """Beam centre (x, y) at time t; it rests at the last point after the scan."""
        t = np.clip(np.asarray(t, float), 0.0, self.t_end)
        x = np.interp(t, self.t_start, self.p[:, 0])
        y = np.interp(t, self.t_start, self.p[:, 1])
        return np.stack([x, y], axis=-1)

    def is_on(self, t: float) -> bool:
        return 0.0 <= t <= self.t_end


def gaussian_flux(r2: np.ndarray, power: float, radius: float) -> np.ndarray:
    """q0(r) = 2P/(pi r_l^2) exp(-2 r^2/r_l^2), W/m2, r_l the 1/e^2 radius."""
    return 2.0 * power / (math.pi * radius**2) * np.exp(-2.0 * r2 / radius**2)
