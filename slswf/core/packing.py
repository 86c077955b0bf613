"""The structure of a packing beyond its solid fraction and coordination: the radial distribution
function g(r) of the particle centres, the standard fingerprint of a random packing (a contact
peak at one diameter, the split second peak at sqrt(3) and 2 diameters of a dense random
packing, g -> 1 beyond a few diameters)."""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

BIN = 0.05  # bin width, in mean diameters
REACH = 3.0  # g(r) up to this many mean diameters
RANDOM_PER_CENTRE = 4  # uniform reference points per centre (the edge correction): its counts' noise stays below the data's
MAX_RANDOM = 200_000  # and at most this many
MAX_CENTRES = 20_000  # shells counted around at most this many centres (a random choice): 3 s at 1e5 particles


def radial_distribution(xyz: np.ndarray, radius: np.ndarray, box: tuple[np.ndarray, np.ndarray],
                        seed: int = 0) -> dict[str, list[float]]:
    """g(r) of the centres `xyz` that lie in `box` = (lower corner, upper corner), in bins of
    BIN mean diameters centred on 1.0, 1.05, ... REACH diameters (the first bin holds the
    contacts, whose centres are a diameter apart less their small overlap).

    A bed is a thin slab with walls, a plate and a free surface, so a shell around most centres
    leaves the region: g(r) is counted as the pairs at r over the pairs the same centres make with
    uniformly placed points in the same box at r (the estimator DD/DR, each normalised by its
    number of pairs), which corrects for the edges without assuming any shape. Shells are counted
    around at most MAX_CENTRES of the centres. Returns
    {"r_over_diameter": bin centres, "g": values (None where no reference pair falls in a bin)}."""
    lo, hi = (np.asarray(c, float) for c in box)
    inside = np.all((xyz >= lo) & (xyz <= hi), axis=1)
    pts = xyz[inside]
    d = 2.0 * float(np.mean(radius))
    edges = d * np.arange(1.0 - BIN / 2, REACH + BIN, BIN)
    n = len(pts)
    if n < 2:
        return {"r_over_diameter": [], "g": []}
    rng = np.random.default_rng(seed)
    m = min(RANDOM_PER_CENTRE * n, MAX_RANDOM)
    ref = lo + (hi - lo) * rng.random((m, 3))
    around = pts if n <= MAX_CENTRES else pts[rng.choice(n, MAX_CENTRES, replace=False)]
    k = len(around)
    shells = cKDTree(around)
    dd = np.diff(shells.count_neighbors(cKDTree(pts), edges)).astype(float)  # (the pair of a centre with itself is below the first edge)
    dr = np.diff(shells.count_neighbors(cKDTree(ref), edges)).astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        g = (dd / (k * (n - 1.0))) / (dr / (k * float(m)))
    centres = 0.5 * (edges[1:] + edges[:-1]) / d
    return {"r_over_diameter": [round(float(c), 6) for c in centres],
            "g": [float(v) if np.isfinite(v) else None for v in g]}


def difference(a: dict[str, list[float]], b: dict[str, list[float]], beyond: float = 1.0 + 1.5 * BIN) -> float:
    """Root-mean-square difference of two g(r) on the same bins past the contact bin (the contact
    peak's height is the coordination, compared on its own)."""
    if a["r_over_diameter"] != b["r_over_diameter"]:
        raise ValueError("the two radial distributions have different bins")
    pairs = [(x, y) for r, x, y in zip(a["r_over_diameter"], a["g"], b["g"]) if r > beyond and x is not None and y is not None]
    return float(np.sqrt(np.mean([(x - y) ** 2 for x, y in pairs]))) if pairs else float("nan")
