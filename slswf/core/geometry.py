"""Top-plane geometry on a pixel grid: what the beam sees (vertical ray casting) and the area of
a union of projected discs. One grid serves both, so lit areas tile the bed top exactly."""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from scipy.spatial import QhullError, Voronoi, cKDTree

from . import native


@dataclass(frozen=True)
class Grid:
    """Square pixels of side `h` covering [0, nx h] x [0, ny h]."""

    h: float
    nx: int
    ny: int
    MAX_PIXELS = 4_000_000

    @classmethod
    def for_bed(cls, length: float, width: float, r_min: float, max_pixels: int = MAX_PIXELS) -> "Grid":
        """10 pixels per r_min (each lit area within ~1 %, their sum exact), coarser if the bed
        would need more than max_pixels."""
        h = r_min / 10.0
        while (length / h) * (width / h) > max_pixels:
            h *= 1.25
        return cls(h=h, nx=int(np.ceil(length / h)), ny=int(np.ceil(width / h)))

    @property
    def xc(self) -> np.ndarray:
        return (np.arange(self.nx) + 0.5) * self.h

    @property
    def yc(self) -> np.ndarray:
        return (np.arange(self.ny) + 0.5) * self.h


def _stamp(grid: Grid, xyz: np.ndarray, r: np.ndarray, chunk: int = 20000):
    """Yield (particle index, pixel ix, pixel iy, rho^2) for every pixel centre inside each disc."""
    n = len(r)
    for start in range(0, n, chunk):
        sl = slice(start, min(n, start + chunk))
        rr = r[sl]
        half = int(np.ceil(rr.max() / grid.h)) + 1
        off = np.arange(-half, half + 1)
        ox, oy = np.meshgrid(off, off, indexing="ij")
        ox, oy = ox.ravel(), oy.ravel()
        cx = np.floor(xyz[sl, 0] / grid.h).astype(np.int64)
        cy = np.floor(xyz[sl, 1] / grid.h).astype(np.int64)
        ix = cx[:, None] + ox[None, :]
        iy = cy[:, None] + oy[None, :]
        dx = (ix + 0.5) * grid.h - xyz[sl, 0, None]
        dy = (iy + 0.5) * grid.h - xyz[sl, 1, None]
        rho2 = dx * dx + dy * dy
        inside = (rho2 <= rr[:, None] ** 2) & (ix >= 0) & (ix < grid.nx) & (iy >= 0) & (iy < grid.ny)
        pi, _ = np.nonzero(inside)
        yield pi + start, ix[inside], iy[inside], rho2[inside]


def ray_cast(grid: Grid, xyz: np.ndarray, r: np.ndarray, chunk: int = 20000) -> np.ndarray:
    """Owner of each pixel seen from above (index into xyz, -1 where a ray reaches the plate).

    A vertical ray at pixel centre hits sphere i at height z_i + sqrt(r_i^2 - rho^2); the owner is
    the highest hit, so shadowed particles (and shadowed parts of particles) see nothing; of equal
    heights the larger index. In C where the kernels are built (`slswf_ray_cast`, one pass over
    each sphere's pixels: a moving bed's beam casts it again at every output, 2.6 ms against 66 ms
    of numpy for the Table 1 bed), for finite centres and positive radii of less than 1e5 pixels;
    else numpy (`ray_cast_numpy`), with the same owners to the bit (tests/test_native.py)."""
    lib = native.kernels()
    xyz, r = np.asarray(xyz, dtype=np.float64), np.asarray(r, dtype=np.float64)
    if (lib is None or not len(r) or xyz.shape != (len(r), 3) or not (np.isfinite(xyz).all() and np.isfinite(r).all() and (r > 0).all())
            or float(r.max()) >= 1e5 * grid.h):  # a disc of 1e10 pixels: numpy's memory error, not a C loop for hours
        return ray_cast_numpy(grid, xyz, r, chunk)
    xyz, r = np.ascontiguousarray(xyz), np.ascontiguousarray(r)
    npx = grid.nx * grid.ny
    best_z, owner = np.empty(npx), np.empty(npx, dtype=np.int64)
    lib.slswf_ray_cast(native.address(xyz), native.address(r), len(r), grid.h, grid.nx, grid.ny, native.address(best_z),
                       native.address(owner, np.int64))
    return owner.reshape(grid.nx, grid.ny)


def ray_cast_numpy(grid: Grid, xyz: np.ndarray, r: np.ndarray, chunk: int = 20000) -> np.ndarray:
    """ray_cast in numpy. Per chunk of `chunk` particles, each pixel's highest hit comes from one
    maximum per pixel, not a sort of the hits (0.6 s of an N log N sort per 20 000 particles at
    1e5: 1.85 s against 6.1 s for the bed of 99 405), and joins the highest so far."""
    npx = grid.nx * grid.ny
    best_z = np.full(npx, -np.inf)
    owner = np.full(npx, -1, dtype=np.int64)
    for pi, ix, iy, rho2 in _stamp(grid, xyz, r, chunk):
        flat = ix * grid.ny + iy
        zhit = xyz[pi, 2] + np.sqrt(np.maximum(r[pi] ** 2 - rho2, 0.0))
        top = np.full(npx, -np.inf)  # this chunk's highest hit per pixel
        np.maximum.at(top, flat, zhit)
        highest = zhit == top[flat]
        mine = np.full(npx, -1, dtype=np.int64)
        np.maximum.at(mine, flat[highest], pi[highest])  # of equal heights the larger index
        take = (mine >= 0) & (top >= best_z)  # a later chunk's indices are larger: it takes ties too
        best_z[take] = top[take]
        owner[take] = mine[take]
    return owner.reshape(grid.nx, grid.ny)


def ray_columns(grid: Grid, xyz: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every sphere each vertical ray goes through: (pixel, particle, chord length) for every pixel
    centre inside every disc, sorted by pixel and, within a pixel, from the top down (by the
    height where the ray enters the sphere). Pixels are flat indices ix * ny + iy."""
    parts = []
    for pi, ix, iy, rho2 in _stamp(grid, xyz, r):
        half = np.sqrt(np.maximum(r[pi] ** 2 - rho2, 0.0))
        parts.append((ix * grid.ny + iy, pi, 2.0 * half, xyz[pi, 2] + half))
    if not parts:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, np.zeros(0)
    flat, particle, chord, top = (np.concatenate(c) for c in zip(*parts))
    order = np.lexsort((-top, flat))
    return flat[order], particle[order], chord[order]


def disc_union_area(grid: Grid, xyz: np.ndarray, r: np.ndarray) -> float:
    """Area of the union of the discs (projections of the spheres on the top plane)."""
    mask = disc_union_mask(grid, xyz, r)
    return float(mask.sum()) * grid.h**2


class DiscStamps:
    """The pixels of every particle's disc, found once (the costly part of every top-view question
    on a large bed): the union area of any subset of the particles, the owner of each pixel seen
    from above and the local surface height are then passes over these pixels (for many subsets
    of one frozen bed: the melt pool and the fused region at every output)."""

    def __init__(self, grid: Grid, xyz: np.ndarray, r: np.ndarray):
        self.grid, self.n = grid, len(r)
        parts = [(pi, ix * grid.ny + iy, xyz[pi, 2] + np.sqrt(np.maximum(r[pi] ** 2 - rho2, 0.0)))
                 for pi, ix, iy, rho2 in _stamp(grid, xyz, r)] if len(r) else []
        self.particle = np.concatenate([p[0] for p in parts]) if parts else np.zeros(0, np.int64)
        self.pixel = np.concatenate([p[1] for p in parts]) if parts else np.zeros(0, np.int64)
        self._top = np.concatenate([p[2] for p in parts]) if parts else np.zeros(0)  # where the ray meets the sphere
        # _stamp yields the pixels particle by particle: particle i's are start[i]:start[i + 1]
        self.start = np.searchsorted(self.particle, np.arange(self.n + 1))
        for a in (self.particle, self.pixel, self._top, self.start):  # shared by the cases of a bed (kept)
            a.setflags(write=False)

    def pixels(self, chosen: np.ndarray) -> np.ndarray:
        """The flat pixels of the discs of the particles where `chosen` (bool, by particle) is set,
        with repeats: a pass over those particles' pixels only (a melt pool of a few hundred
        particles on a bed of 1e5: 0.1 ms, where a pass over every pixel takes 30 ms)."""
        which = np.flatnonzero(chosen)
        if len(which) > self.n // 8:  # most of the bed: one pass over every pixel is cheaper
            return self.pixel[chosen[self.particle]]
        first, counts = self.start[which], self.start[which + 1] - self.start[which]
        total = int(counts.sum())
        offset = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
        return self.pixel[np.repeat(first, counts) + offset]

    def mask(self, chosen: np.ndarray) -> np.ndarray:
        """The pixels (nx, ny) inside the discs of the particles where `chosen` (bool, by particle) is set."""
        mask = np.zeros(self.grid.nx * self.grid.ny, dtype=bool)
        mask[self.pixels(chosen)] = True
        return mask.reshape(self.grid.nx, self.grid.ny)

    def area(self, chosen: np.ndarray) -> float:
        """Area of the union of the discs of the particles where `chosen` is set."""
        px = self.pixels(chosen)
        cells = self.grid.nx * self.grid.ny
        if 4 * len(px) >= cells:  # many pixels: mark them on the grid
            mask = np.zeros(cells, dtype=bool)
            mask[px] = True
            count = int(np.count_nonzero(mask))
        else:  # a few on a large grid: count the distinct ones
            s = np.sort(px)
            count = int(len(s) > 0) + int(np.count_nonzero(s[1:] != s[:-1]))
        return float(count) * self.grid.h**2

    def areas_by(self, times: np.ndarray, at: np.ndarray) -> np.ndarray:
        """For each threshold in `at`: `area` of the particles whose `times` are at or below it (NaN:
        never), for all thresholds in one pass over the pixels: each pixel takes the earliest time
        of the discs over it, and the areas are counts of pixels at or below each threshold (a pass
        over every particle's pixels per threshold was a third of a case's analysis). The same
        pixels as `area`, so the same numbers to the bit."""
        first = np.full(self.grid.nx * self.grid.ny, np.inf)
        np.minimum.at(first, self.pixel, np.where(np.isnan(times), np.inf, times)[self.particle])
        first = np.sort(first[np.isfinite(first)])
        return np.searchsorted(first, np.asarray(at, dtype=float), side="right").astype(float) * self.grid.h**2

    def _pixel_top(self) -> np.ndarray:
        """The highest point each vertical ray meets (-inf: none), by pixel."""
        if not hasattr(self, "_pixel_top_cache"):
            top = np.full(self.grid.nx * self.grid.ny, -np.inf)
            np.maximum.at(top, self.pixel, self._top)
            self._pixel_top_cache = read_only(top)
        return self._pixel_top_cache

    def owner(self) -> np.ndarray:
        """As ray_cast: the particle each vertical ray meets highest (-1: the plate); of equal
        heights the later particle, as a stable sort would give (no sort: one max per pixel)."""
        g = self.grid
        owner = np.full(g.nx * g.ny, -1, dtype=np.int64)
        highest = self._top == self._pixel_top()[self.pixel]
        np.maximum.at(owner, self.pixel[highest], self.particle[highest])  # ties: the larger index, whatever the order
        return owner.reshape(g.nx, g.ny)

    def local_surface(self) -> np.ndarray:
        """For each particle, the height of the bed's top surface above it: the highest point any
        vertical ray through its disc meets (its own top for a particle seen from above)."""
        out = np.full(self.n, -np.inf)
        np.maximum.at(out, self.particle, self._pixel_top()[self.pixel])
        return out


def disc_union_mask(grid: Grid, xyz: np.ndarray, r: np.ndarray) -> np.ndarray:
    mask = np.zeros(grid.nx * grid.ny, dtype=bool)
    if len(r):
        for _, ix, iy, _ in _stamp(grid, xyz, r):
            mask[ix * grid.ny + iy] = True
    return mask.reshape(grid.nx, grid.ny)


def touching_pairs(xyz: np.ndarray, r: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Pairs (i, j), i < j, of spheres that touch or overlap: centre distance at most
    (r_i + r_j)(1 + tol) (the tolerance takes the rounding of positions read back from files)."""
    if len(r) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    pairs = cKDTree(xyz).query_pairs(2 * float(r.max()) * (1 + tol), output_type="ndarray")
    if len(pairs):
        d = np.linalg.norm(xyz[pairs[:, 0]] - xyz[pairs[:, 1]], axis=1)
        pairs = pairs[d <= (r[pairs[:, 0]] + r[pairs[:, 1]]) * (1 + tol)]
    return pairs


def surface_height(grid: Grid, xyz: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Height of the highest sphere surface over each pixel centre (NaN where a vertical ray meets
    no sphere): the bed's top surface."""
    owner = ray_cast(grid, xyz, r)
    out = np.full(owner.shape, np.nan)
    lit = owner >= 0
    ix, iy = np.nonzero(lit)
    o = owner[lit]
    d2 = (grid.xc[ix] - xyz[o, 0]) ** 2 + (grid.yc[iy] - xyz[o, 1]) ** 2
    out[lit] = xyz[o, 2] + np.sqrt(np.maximum(r[o] ** 2 - d2, 0.0))
    return out


def voronoi_solid_fraction(xyz: np.ndarray, r: np.ndarray, which: np.ndarray) -> tuple[float | None, int]:
    """Solid fraction of the region the spheres `which` (a mask) fill, by Voronoi tessellation of
    their centres among all the spheres near them: sum of their volumes over the sum of their cells'
    volumes, over the spheres whose cell is closed (at the free surface or a wall a cell is open or
    reaches out into the empty space: those are left out). (fraction or None, spheres used).

    A cell's volume is the sum over its faces of face area x distance to the face / 3 (a pyramid
    each, the centre its apex), every face's area from its vertices in angular order about their
    mean: all the cells in a few array passes, where a convex hull per cell took most of a case's
    analysis."""
    idx = np.flatnonzero(which)
    if len(idx) == 0:
        return None, 0
    reach = 4 * float(r.max())
    lo, hi = xyz[idx].min(axis=0) - reach, xyz[idx].max(axis=0) + reach
    near = np.flatnonzero(np.all((xyz >= lo) & (xyz <= hi), axis=1))
    if len(near) < 5:
        return None, 0
    try:
        vor = Voronoi(xyz[near])
    except QhullError:
        return None, 0
    local = np.searchsorted(near, idx)  # near is sorted and holds idx
    top = float((xyz[:, 2] + r).max())
    keep = np.zeros(len(near), bool)
    for i, k in zip(idx, local):
        region = vor.regions[vor.point_region[k]]
        if not region or -1 in region:
            continue
        v = vor.vertices[region]
        # a cell reaching past the bed's top or below the plate, or far from its sphere, borders empty space
        if v[:, 2].max() > top or v[:, 2].min() < 0 or np.linalg.norm(v - xyz[i], axis=1).max() > reach:
            continue
        keep[k] = True
    if not keep.any():
        return None, 0
    rp = vor.ridge_points  # the faces: the two centres each separates, and its vertices
    sel = np.flatnonzero(keep[rp[:, 0]] | keep[rp[:, 1]])
    rv = [vor.ridge_vertices[f] for f in sel]
    sizes = np.fromiter((len(x) for x in rv), int, len(rv))
    flat = np.fromiter((v for x in rv for v in x), int, int(sizes.sum()))
    ridge = np.repeat(np.arange(len(sel)), sizes)
    P = vor.vertices[flat]
    pts = vor.points
    a, b = rp[sel, 0], rp[sel, 1]
    n = pts[b] - pts[a]
    dist = np.linalg.norm(n, axis=1)
    n /= dist[:, None]
    c = np.zeros((len(sel), 3))
    np.add.at(c, ridge, P)
    c /= sizes[:, None]
    d = P - c[ridge]
    first = np.r_[0, np.cumsum(sizes)[:-1]]
    u = d[first]
    u /= np.linalg.norm(u, axis=1)[:, None]
    w = np.cross(n, u)
    ang = np.arctan2(np.einsum("ij,ij->i", d, w[ridge]), np.einsum("ij,ij->i", d, u[ridge]))  # about the face's mean, in its plane
    order = np.lexsort((ang, ridge))
    d = d[order]
    nxt = np.arange(len(d)) + 1
    last = np.cumsum(sizes) - 1
    nxt[last] = first
    cr = np.einsum("ij,ij->i", np.cross(d, d[nxt]), n[ridge])  # twice each triangle's area, fanned from the mean
    area = 0.5 * np.abs(np.bincount(ridge, weights=cr, minlength=len(sel)))
    pyr = area * dist / 6.0  # (1/3) * area * (dist / 2)
    cells = np.zeros(len(near))
    np.add.at(cells, a, pyr)
    np.add.at(cells, b, pyr)
    used = np.flatnonzero(keep)
    solid = float(np.sum(4.0 / 3.0 * np.pi * r[near[used]] ** 3))
    vol = float(cells[used].sum())
    return (solid / vol if vol > 0 else None), len(used)


_KEPT: dict[str, tuple[tuple, Any]] = {}  # kind -> (key, result): the last bed's, per kind, in this process


def kept(kind: str, grid: Grid, xyz: np.ndarray, r: np.ndarray, make: Callable[[], Any]) -> Any:
    """make(), or what it gave before for the same kind, grid, positions and radii: the cases of a
    sweep share their bed, and its top view (the ray cast, the discs' pixels) is the same for each
    of them. Keyed by a digest of the positions and radii (ms at 1e5 particles); one result per
    kind is kept, the last bed's (the ray cast and the discs' pixels of a 99 405-particle bed: 26
    and 308 MB, held while the process lives). The result is shared: it must be read-only."""
    digest = hashlib.blake2b(np.ascontiguousarray(xyz, float).tobytes() + np.ascontiguousarray(r, float).tobytes(), digest_size=16)
    key = (grid, digest.hexdigest())
    have = _KEPT.get(kind)
    if have is not None and have[0] == key:
        return have[1]
    value = make()
    _KEPT[kind] = (key, value)
    return value


def read_only(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a
