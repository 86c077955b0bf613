"""The moving Gaussian beam (seed paper eq. 11-13): what each particle sees, and what it absorbs."""
from __future__ import annotations

import math
from typing import Literal

import numpy as np

from scipy.sparse import csr_matrix

from ..core import native
from ..core.errors import SceneError
from ..core.figures import Figure, subplots
from ..core.fields import Sourced, Spec
from ..core.geometry import ray_cast, ray_columns
from ..core.scan import BeamPath
from ..core.text import fragment
from .base import Effect, Law, Limit, OnRank, Sparse, StepState

LASER_TRAVEL_FRACTION = 0.5  # v dt <= 0.5 r_l: peaks converged to 0.1 K (docs/physics.md)
REACH = 3.5  # beam radii: the flux beyond is < 3e-11 of the peak

ABSORPTIVITY = Spec("fraction of the incident beam that enters a particle at its surface (the rest is reflected)", ge=0, le=1,
                    presets={"PA12": Sourced(0.9, "[K] PA12 at 10.6 um, 0.9-0.95")})
ABSORPTION_COEFFICIENT = Spec(
    "bulk absorption coefficient of the polymer at the laser wavelength (Beer-Lambert), for laser.absorption = volumetric",
    unit="1/m", dimension="inverse_length", gt=0,
    presets={"PA12": Sourced(1e4, "[A] 100 um in the solid; laser-sintering models of PA12 use optical penetration depths of "
                                  "80-200 um (1.25e4-5e3 1/m); no measured bulk value of PA12 at 10.6 um was read")})
ABSORPTION = Spec("surface: the first sphere a ray meets absorbs A of it; volumetric: the ray goes on through every "
                  "sphere on its line, attenuated by material.absorption_coefficient", type=Literal["surface", "volumetric"],
                  default="surface")


class _Runs:
    """A set of runs (all of the map's, or a rank's): row starts (int64: row_runs[i]:row_runs[i + 1]
    are row i's), first and end columns and owners (int32, as the C kernels take them: their pass
    streams through memory, and 12 bytes a run take less time than 24), with the kernels'
    arguments and buffers made once: a step's split then allocates nothing of the runs' size and
    checks no array again."""

    def __init__(self, row_runs: np.ndarray, j0: np.ndarray, j1: np.ndarray, owner: np.ndarray, n: int, lib):
        self.row_runs, self.j0, self.j1, self.owner, self.n = row_runs, j0, j1, owner, n
        if lib is None:
            return
        self.args = [native.address(self.row_runs, np.int64)] + [native.address(x, np.int32) for x in (self.j0, self.j1, self.owner)]
        m = len(j0)
        self.sums, self.at, self.values = np.empty(m), np.empty(m, dtype=np.int64), np.empty(m)
        self.acc, self.mark = np.zeros(n), np.zeros(n, dtype=np.uint8)
        self.sums_address = native.address(self.sums)
        self.buffers = [native.address(self.acc), native.address(self.mark, np.uint8), native.address(self.at, np.int64),
                        native.address(self.values), self.sums_address]


class SurfaceExposure:
    """Each vertical ray is absorbed where it first meets a sphere (a fraction A; the rest is
    reflected): the particle that owns the pixel in the ray-cast map takes it all."""

    def __init__(self, owner: np.ndarray, absorptivity: float, n: int):
        self.owner, self.a, self.n = owner, absorptivity, n
        # the map as runs of one owner along each pixel row: a particle's disc is a few runs, so a
        # separable beam needs one product per run instead of one per pixel (split_separable)
        nx, ny = owner.shape
        start = np.ones((nx, ny), dtype=bool)
        start[:, 1:] = owner[:, 1:] != owner[:, :-1]
        ix, j0 = np.nonzero(start)
        j1 = np.r_[j0[1:], ny]
        j1[np.r_[ix[1:] != ix[:-1], True]] = ny  # a row's last run ends at the row's end
        who = owner[ix, j0]
        lit = who >= 0
        if max(n, nx, ny) >= 2**31:
            raise ValueError(f"{n} particles on {nx} x {ny} pixels: the exposure's runs hold them as int32")
        # int32, as the C kernels take them (see _Runs)
        self.run_ix, self.run_j0, self.run_j1, self.run_owner = (np.ascontiguousarray(a[lit], dtype=np.int32) for a in (ix, j0, j1, who))
        # runs of row i: row_runs[i]:row_runs[i + 1]
        self.row_runs = np.searchsorted(self.run_ix, np.arange(nx + 1)).astype(np.int64)
        self._lib = native.kernels()
        self._all: _Runs | None = None
        self._rank: tuple[np.ndarray, _Runs] | None = None

    def split(self, i0: int, i1: int, j0: int, j1: int, q: np.ndarray) -> tuple[np.ndarray, float, float]:
        """(W absorbed by each particle, W transmitted to the plate, W reflected) of the pixel
        powers q over the window [i0, i1) x [j0, j1)."""
        own = self.owner[i0:i1, j0:j1]
        lit = own >= 0
        hit = q[lit]
        return self.a * np.bincount(own[lit], weights=hit, minlength=self.n), float(q[~lit].sum()), (1.0 - self.a) * float(hit.sum())

    def split_separable(self, i0: int, i1: int, j0: int, j1: int, gx: np.ndarray, gy: np.ndarray,
                        rows: np.ndarray | None = None, sparse: bool = False) -> tuple[np.ndarray | Sparse, float, float]:
        """`split` of the pixel powers q = outer(gx, gy) (the Gaussian is separable): each run of one
        owner along a row takes gx[row] x (the sum of gy over the run), from a running sum of gy.
        What the lit runs do not take went through the gaps: transmitted = the window's total less
        the lit runs' sum. With `rows` (a rank's particles) only their runs are summed: the
        absorbed power comes by position in `rows`, and transmitted and reflected are this rank's
        shares, which add up over the ranks to the window's: reflected (1 - A) x its lit runs,
        transmitted len(rows)/n of the window's total less its lit runs (so a rank's share may be
        negative; the sum is not, but for round-off). `sparse` (where the C kernels are built): the
        absorbed power as a Sparse of the particles the window's runs reach, the same numbers
        without an array of every particle."""
        # the running sum of gy over every column of the bed: 0 before the window, constant after
        # it, so that a run's sum is two lookups, its part outside the window adding nothing
        ny = self.owner.shape[1]
        cum = np.empty(ny + 1)
        cum[: j0 + 1] = 0.0
        np.cumsum(gy, out=cum[j0 + 1: j1 + 1])
        cum[j1 + 1:] = cum[j1]
        runs = self._runs(rows)
        if self._lib is not None:
            gx = np.ascontiguousarray(gx, dtype=np.float64)
            sums = runs.sums[: int(runs.row_runs[i1] - runs.row_runs[i0])]  # the window's rows' runs, in their order
            if sparse:  # a few particles under a narrow beam: no pass over all of them
                m = self._lib.slswf_laser_runs_at(*runs.args, i0, i1, native.address(gx), native.address(cum), self.a, *runs.buffers)
                absorbed = Sparse(runs.at[:m].copy(), runs.values[:m].copy())  # copies: the buffers are the next step's
            else:  # one pass over the runs, the products added straight into their owners
                absorbed = np.zeros(runs.n)
                self._lib.slswf_laser_runs(*runs.args, i0, i1, native.address(gx), native.address(cum), self.a,
                                           native.address(absorbed), runs.n, runs.sums_address)
        else:
            sums = _run_sums(runs.row_runs, runs.j0, runs.j1, i0, i1, gx, cum)
            absorbed = self.a * np.bincount(runs.owner[runs.row_runs[i0]:runs.row_runs[i1]], weights=sums, minlength=runs.n)  # float if no run
        lit = float(sums.sum())  # numpy's pairwise sum on every path: the transmitted power to the bit
        total = float(gx.sum()) * float(cum[-1])
        if rows is not None:
            return absorbed, total * rank_share(rows, self.n) - lit, (1.0 - self.a) * lit
        gap = total - lit
        if gap <= 1e-12 * total:  # no gap under the beam: 0, not the rounding of two sums (+-1e-15)
            gap = 0.0
        return absorbed, gap, (1.0 - self.a) * lit

    def _runs(self, rows: np.ndarray | None) -> _Runs:
        """The runs of every particle (rows None), or of the particles in `rows` (row starts,
        columns, owners as positions in `rows`), kept while the rank holds the same particles."""
        if rows is None:
            if self._all is None:
                self._all = _Runs(self.row_runs, self.run_j0, self.run_j1, self.run_owner, self.n, self._lib)
            return self._all
        if self._rank is None or self._rank[0] is not rows:
            where = np.full(self.n, -1, dtype=np.int64)
            where[rows] = np.arange(len(rows))
            mine = where[self.run_owner] >= 0
            row_runs = np.searchsorted(self.run_ix[mine], np.arange(self.owner.shape[0] + 1)).astype(np.int64)
            self._rank = (rows, _Runs(row_runs, self.run_j0[mine], self.run_j1[mine], where[self.run_owner[mine]].astype(np.int32),
                                      len(rows), self._lib))
        return self._rank[1]


def rank_share(rows: np.ndarray, n: int) -> float:
    """A rank's share of a record of the whole beam (transmitted, reflected, outside) that no
    particle owns: its particles' count over all n. Every rank sees the whole window, so the shares
    add up over the ranks to the record (the engine sums them once per segment)."""
    return len(rows) / n


def _run_sums(row_runs, run_j0, run_j1, i0, i1, gx, cum) -> np.ndarray:
    """For the runs in the window's rows [i0, i1): gx[row] x the sum of gy over the run's part in
    the window (cum: the running sum of gy over the bed's columns, see split_separable). The runs
    are ordered by row, so each row's gx repeats over its runs."""
    a, b = row_runs[i0], row_runs[i1]
    sums = np.take(cum, run_j1[a:b])  # take: a third faster than indexing for a 1-d gather
    sums -= np.take(cum, run_j0[a:b])
    sums *= np.repeat(gx, np.diff(row_runs[i0: i1 + 1]))
    return sums


class VolumetricExposure:
    """Each vertical ray goes on through every sphere on its line, top down (Beer-Lambert inside
    the polymer, nothing absorbed in the gas): a fraction A enters at the first surface (the rest
    is reflected), each sphere takes 1 - exp(-alpha l) of what reaches it over its chord l, and
    what leaves the last one reaches the plate. Per pixel: absorbed + transmitted + reflected = 1."""

    def __init__(self, grid, xyz: np.ndarray, radius: np.ndarray, absorptivity: float, alpha: float):
        n, npix = len(radius), grid.nx * grid.ny
        pixel, particle, chord = ray_columns(grid, xyz, radius)
        depth = alpha * chord
        total = np.bincount(pixel, weights=depth, minlength=npix)  # optical depth of each pixel's column
        # optical depth above each entry within its pixel, summed layer by layer (a column holds a
        # few spheres; a running sum over the whole bed would lose digits)
        first = np.r_[True, pixel[1:] != pixel[:-1]]
        rank = np.arange(len(pixel)) - np.maximum.accumulate(np.where(first, np.arange(len(pixel)), 0))
        before = np.zeros(len(pixel))
        for k in range(1, int(rank.max()) + 1 if len(rank) else 1):
            at = np.flatnonzero(rank == k)
            before[at] = before[at - 1] + depth[at - 1]
        self.weight = absorptivity * np.exp(-before) * -np.expm1(-depth)
        self.particle, self.n, self.ny = particle, n, grid.ny
        self.ix, self.iy = pixel // grid.ny, pixel % grid.ny
        self.start = np.searchsorted(pixel, np.arange(npix + 1))  # entries of pixel p: start[p]:start[p + 1]
        hit = np.bincount(pixel, minlength=npix) > 0
        self.transmit = np.where(hit, absorptivity * np.exp(-total), 1.0).reshape(grid.nx, grid.ny)
        self.reflect = np.where(hit, 1.0 - absorptivity, 0.0).reshape(grid.nx, grid.ny)

    @property
    def w(self) -> csr_matrix:
        """The weights as a (pixel x particle) matrix."""
        return csr_matrix((self.weight, (self.ix * self.ny + self.iy, self.particle)), shape=(len(self.start) - 1, self.n))

    def split(self, i0: int, i1: int, j0: int, j1: int, q: np.ndarray) -> tuple[np.ndarray, float, float]:
        # the window's entries are one contiguous run per pixel row: gather them without a matrix
        rows = np.arange(i0, i1) * self.ny
        first, last = self.start[rows + j0], self.start[rows + j1]
        length = last - first
        e = np.arange(int(length.sum())) + np.repeat(first - np.cumsum(length) + length, length)
        qe = q[self.ix[e] - i0, self.iy[e] - j0]
        absorbed = np.bincount(self.particle[e], weights=self.weight[e] * qe, minlength=self.n)
        return absorbed, float(np.sum(self.transmit[i0:i1, j0:j1] * q)), float(np.sum(self.reflect[i0:i1, j0:j1] * q))

    def split_separable(self, i0: int, i1: int, j0: int, j1: int, gx: np.ndarray, gy: np.ndarray,
                        rows: np.ndarray | None = None, sparse: bool = False) -> tuple[np.ndarray, float, float]:
        absorbed, transmitted, reflected = self.split(i0, i1, j0, j1, np.outer(gx, gy))  # (always one value per particle)
        if rows is None:
            return absorbed, transmitted, reflected
        share = rank_share(rows, self.n)
        return absorbed[rows], transmitted * share, reflected * share


def exposure(model, xyz: np.ndarray | None = None):
    """The scene's exposure model on the bed (or on the particles at `xyz`, for a moving bed)."""
    s = model.scene
    if s.laser.absorption == "volumetric":
        return VolumetricExposure(model.grid, model.bed.xyz if xyz is None else xyz, model.bed.radius, s.material.absorptivity,
                                  s.material.absorption_coefficient)
    owner = model.owner if xyz is None else ray_cast(model.grid, xyz, model.bed.radius)
    return SurfaceExposure(owner, s.material.absorptivity, model.bed.n)


class LaserSource:
    """Absorbed power per particle at time t: the Gaussian flux over each top-plane pixel, split
    among the particles by the exposure model. The pixels tile the bed top, so a beam wholly over
    the bed delivers P whatever the particle size: absorbed + transmitted + reflected."""

    def __init__(self, model):
        s = model.scene
        self.model = model
        self.n = model.bed.n
        self.exposure = exposure(model)
        self.h = model.grid.h
        self.nx, self.ny = model.grid.nx, model.grid.ny
        self.path = BeamPath(s.laser)
        self.power, self.radius = s.laser.power, s.laser.radius
        self.reach = REACH * s.laser.radius
        self._x_centres, self._y_centres = (np.arange(self.nx) + 0.5) * self.h, (np.arange(self.ny) + 0.5) * self.h
        self.transmitted = self.reflected = self.outside = 0.0

    def rescan(self, xyz: np.ndarray) -> None:
        """What the beam sees from particles that have moved."""
        self.exposure = exposure(self.model, xyz)

    def window(self, t: float):
        """(box, pixel powers W) of the beam at time t over the pixels within its reach."""
        box, gx, gy = self.factors(t)
        return box, np.outer(gx, gy)

    def factors(self, t: float):
        """(box, gx, gy): the window's pixel powers are outer(gx, gy)."""
        bx, by = self.path.point(t)
        i0, i1 = max(0, int((bx - self.reach) / self.h)), min(self.nx, int(math.ceil((bx + self.reach) / self.h)))
        j0, j1 = max(0, int((by - self.reach) / self.h)), min(self.ny, int(math.ceil((by + self.reach) / self.h)))
        # the flux q0(r) = 2P/(pi r_l^2) exp(-2 r^2/r_l^2) (eq. 12; r_l the 1/e^2 radius) is separable:
        # two short exp() rows, from the pixel centres (i + 0.5) h made once, computed in place
        gx = self._x_centres[i0:i1] - bx
        gx *= gx
        gx *= -2.0
        gx /= self.radius**2
        np.exp(gx, out=gx)
        gx *= 2.0 * self.power / (math.pi * self.radius**2)
        gx *= self.h**2
        gy = self._y_centres[j0:j1] - by
        gy *= gy
        gy *= -2.0
        gy /= self.radius**2
        np.exp(gy, out=gy)
        return (i0, i1, j0, j1), gx, gy

    def absorbed(self, t0: float, t1: float, t_mid: float, rows: np.ndarray | None = None,
                 sparse: bool = False) -> np.ndarray | Sparse:
        """Mean W absorbed by each particle over the step [t0, t1] (with `rows`, a rank's
        particles: by position in `rows`, the beam split over their runs only; with `sparse`, as
        a Sparse of the particles the beam reaches where the exposure can, on a step of one
        piece); sets
        `transmitted` (mean W that reaches the plate, through gaps or, volumetric, through the
        particles), `reflected` and `outside` over the whole beam. A step the beam is on for only
        part of counts only that part (exact in energy). With `rows`, transmitted, reflected and
        outside are this rank's shares (outside: len(rows)/n of it), which add up over the ranks."""
        self.transmitted = self.reflected = self.outside = 0.0
        absorbed = None
        # one piece, but for a step across a short jump
        pieces = self.path.pieces(t0, t1, t_mid) if self.power != 0.0 else []
        for on, t in pieces:
            box, gx, gy = self.factors(t)
            if on != 1.0:
                gx = gx * on
            part, transmitted, reflected = self.exposure.split_separable(*box, gx, gy, rows, sparse and len(pieces) == 1)
            if absorbed is None:
                absorbed = part  # a new array of the split's: no copy for the usual single piece
            else:
                absorbed += part
            self.transmitted += transmitted
            self.reflected += reflected
            outside = max(self.power * on - float(gx.sum()) * float(gy.sum()), 0.0)  # the beam beyond the bed's edges
            self.outside += outside if rows is None else outside * rank_share(rows, self.n)
        return np.zeros(self.n if rows is None else len(rows)) if absorbed is None else absorbed


def absorption_profile(case) -> tuple[np.ndarray, np.ndarray, float] | None:
    """(depth below the bed surface of each particle, its absorbed energy, the penetration depth):
    the depth above which 1 - 1/e of the absorbed energy was deposited, each particle's energy
    counted at its centre and its depth taken below the surface right above it (the highest point
    a vertical ray through its disc meets): a particle seen from above is one radius deep."""
    if "_absorption_profile" in case.__dict__:  # the summary and the figure both ask
        return case.__dict__["_absorption_profile"]
    p = case.particles
    if "laser_absorbed_J" not in p or p["laser_absorbed_J"].sum() <= 0:
        return None
    depth = np.maximum(case.stamps.local_surface() - case.xyz[:, 2], 0.0)
    energy = p["laser_absorbed_J"].to_numpy()
    order = np.argsort(depth, kind="stable")
    cum = np.cumsum(energy[order]) / energy.sum()
    case.__dict__["_absorption_profile"] = out = (depth, energy, float(depth[order][np.searchsorted(cum, 1.0 - math.exp(-1.0))]))
    return out


def absorption_figure(case, depth: np.ndarray, energy: np.ndarray, penetration: float):
    """figures/absorption_vs_depth.png: the absorbed energy against depth, and its running share."""
    r = float(case.particles["radius_m"].mean())
    bins = np.arange(0.0, depth.max() + r, r / 2)
    share, edges = np.histogram(depth, bins=bins, weights=energy / energy.sum())
    fig, ax = subplots(figsize=(6, 3.8), margins=(0.7, 0.15, 0.5, 0.3))
    ax.bar(edges[:-1] * 1e6, share, width=np.diff(edges) * 1e6, align="edge", color="C1", alpha=0.7, label="share per depth bin")
    order = np.argsort(depth)
    ax.plot(depth[order] * 1e6, np.cumsum(energy[order]) / energy.sum(), "k-", lw=1, label="share above this depth")
    ax.axvline(penetration * 1e6, color="C3", ls="--", label=f"penetration depth {penetration * 1e6:.0f} um (1 - 1/e)")
    L, m = case.scene.laser, case.scene.material
    how = f"volumetric, alpha = {m.absorption_coefficient:g} 1/m" if L.absorption == "volumetric" else "surface"
    ax.set(xlabel="depth of the particle centre below the bed surface (um)", ylabel="share of the absorbed energy",
           title=f"absorbed energy against depth ({how}; particle radius {r * 1e6:.0f} um)")
    ax.legend(fontsize=8)
    return fig


def absorption_sweep_figure(cases: list) -> Figure | None:
    """The sweep's absorption_vs_depth.png: the running share of the absorbed energy against depth,
    a curve for each distinct profile (cases on one bed and one path that differ only in power and
    speed share theirs, and the legend says so), with its penetration depth (1 - 1/e); where every
    case shares one, its histogram too, as in the case's own figure. None where no case absorbed."""
    groups: list[tuple[list[str], object, tuple]] = []
    for label, case in cases:
        profile = absorption_profile(case)
        if profile is None:
            continue
        depth, energy, _ = profile
        for labels, _, (d, e, _) in groups:
            if len(d) == len(depth) and np.array_equal(d, depth) and np.allclose(e / e.sum(), energy / energy.sum(), rtol=1e-9, atol=1e-15):
                labels.append(label)
                break
        else:
            groups.append(([label], case, profile))
    if not groups:
        return None
    if len(groups) == 1:
        labels, case, profile = groups[0]
        fig = absorption_figure(case, *profile)
        if len(labels) > 1:  # the legend says whose it is
            ax = fig.axes[0]
            for artist in [*ax.lines, *ax.containers]:
                artist.set_label(f"{artist.get_label()}: the same for all {len(labels)} cases")
            ax.legend(fontsize=8)
        return fig
    fig, ax = subplots(figsize=(6.5, 4), margins=(0.7, 0.15, 0.5, 0.3))
    for labels, _, (depth, energy, penetration) in groups:
        order = np.argsort(depth)
        who = labels[0] if len(labels) == 1 else f"{labels[0]} and {len(labels) - 1} more"
        ax.plot(depth[order] * 1e6, np.cumsum(energy[order]) / energy.sum(), lw=1, label=f"{who}: penetration {penetration * 1e6:.0f} um")
    ax.axhline(1.0 - math.exp(-1.0), color="grey", ls=":", lw=0.8, label="1 - 1/e")
    ax.set(xlabel="depth of the particle centre below the bed surface (um)", ylabel="share of the absorbed energy above this depth",
           title="absorbed energy against depth, every case")
    ax.title.set_fontsize(10)
    ax.legend(fontsize=7)
    return fig


class Rescan:
    """Between segments, on a moving bed: what the beam sees, from the particles' positions now."""

    def __init__(self, source: LaserSource):
        self.source = source

    def __call__(self, engine, t: float) -> None:
        self.source.rescan(engine.gather("x", 3))

    def state(self) -> None:
        return None

    def restore(self, engine, state) -> None:
        """What the beam sees on the resumed bed, as the last rescan saw it."""
        self.source.rescan(engine.gather("x", 3))

    def write(self, folder) -> None:
        pass


class Laser(Effect):
    name = "laser"
    order = 20
    figure_names = ("absorption_vs_depth.png",)
    sweep_figures = {"absorption_vs_depth.png": "absorption_vs_depth.png"}  # a curve per distinct profile (absorption_sweep_figure)
    default = True
    doc = "moving Gaussian beam absorbed over what each particle sees from above (eq. 11-13)"
    fields = {"material.absorptivity": ABSORPTIVITY, "material.absorption_coefficient": ABSORPTION_COEFFICIENT,
              "laser.absorption": ABSORPTION}
    requires = ("material.absorptivity",)
    ledger_term = "laser_absorbed_J"
    side_terms = ("laser_transmitted_J", "laser_reflected_J", "laser_outside_J")

    def check(self, scene) -> None:
        if scene.laser.absorption == "volumetric" and scene.material.absorption_coefficient is None:
            raise SceneError("material.absorption_coefficient", "missing: required by laser.absorption = \"volumetric\"")

    def fragment(self, model) -> str:
        L = model.scene.laser
        if L.pattern == "path":
            path = "along [" + ", ".join(f"({x:g}, {y:g})" for x, y in L.path) + "] m"
        else:
            (xa, ya), (xb, yb) = L.hatch_region
            n = len(L.tracks)
            path = (f"along a {L.strategy} hatch of {n} line{'s' * (n > 1)} over\n# [({xa:g}, {ya:g}), ({xb:g}, {yb:g})] m, "
                    f"{L.hatch_spacing:g} m apart at {L.hatch_angle:g} degrees, beam off for {L.jump_time:g} s between lines,")
        A, h = model.scene.material.absorptivity, model.grid.h
        if L.absorption == "volumetric":
            how = (f"# Vertical rays on a {h:.3g} m grid go through every sphere on their line: {A:g} of the flux enters at the\n"
                   f"# first surface, each sphere takes 1 - exp(-alpha l) of what reaches it over its chord l (alpha =\n"
                   f"# {model.scene.material.absorption_coefficient:g} 1/m), the rest reaches the plate. Applied every step by "
                   f"slswf's callback (fix slswf).")
        else:
            how = (f"# Each particle absorbs {A:g} x the flux over the part of it seen from above (vertical ray\n"
                   f"# casting on a {h:.3g} m grid, shadowing included). Applied every step by slswf's callback (fix slswf).")
        return fragment("laser", power=f"{L.power:g}", radius=f"{L.radius:g}", speed=f"{L.speed:g}", path=path,
                        t_end=f"{L.scan_time:.6g}", absorption=how)

    def scene_limits(self, scene) -> list[Limit]:
        L = scene.laser
        return [Limit(self.name, LASER_TRAVEL_FRACTION * L.radius / L.speed, f"beam travel per step <= {LASER_TRAVEL_FRACTION} r_l")]

    def limits(self, model, ctx) -> list[Limit]:
        return self.scene_limits(model.scene)

    def max_energy(self, scene) -> float:
        return scene.material.absorptivity * scene.laser.power * scene.laser.on_time

    def active_time(self, scene) -> float:
        return scene.laser.scan_time

    def max_rise(self, model) -> float:
        """One full pass over a particle's centre per straight path segment, no losses:
        dT = A P a_i sqrt(2/pi) / (r_l v C_i) (docs/physics.md, "Verification")."""
        s = model.scene
        if s.laser.power == 0:
            return 0.0
        # volumetric: a particle may absorb over its whole projected disc, not only what shows
        area = np.pi * model.bed.radius**2 if s.laser.absorption == "volumetric" else model.exposed_area
        a_over_c = float(np.max(area / model.min_capacity))
        per_pass = s.material.absorptivity * s.laser.power * a_over_c * math.sqrt(2 / math.pi) / (s.laser.radius * s.laser.speed)
        return per_pass * sum(len(t) - 1 for t in s.laser.tracks)  # one pass per straight segment

    def summary(self, case) -> dict:
        s = case.scene
        out = {"laser_incident_J": s.laser.power * BeamPath(s.laser).on_until(case.simulated_time)}
        profile = absorption_profile(case)
        if profile is not None:
            out["laser_penetration_depth_m"] = profile[2]
        return out

    def draw_figures(self, case, series) -> dict:
        profile = absorption_profile(case)
        return {} if profile is None else {"absorption_vs_depth.png": absorption_figure(case, *profile)}

    def draw_sweep_figures(self, cases) -> dict:
        fig = absorption_sweep_figure(cases)
        return {} if fig is None else {"absorption_vs_depth.png": fig}

    def source(self, model) -> LaserSource:
        """The run's beam, shared by the law and the rescans of a moving bed (one per model)."""
        if "_laser_source" not in model.__dict__:
            model.__dict__["_laser_source"] = LaserSource(model)
        return model.__dict__["_laser_source"]

    def law(self, model) -> Law:
        src = self.source(model)

        order = OnRank(np.arange(model.bed.n))

        def rate(s: StepState) -> np.ndarray:
            # each rank splits the beam over its own particles only; one rank holding all in order: the whole bed
            p = src.absorbed(s.t, s.t + s.dt, s.t_mid, None if order.is_identity(s.rows) else s.rows, sparse=True)
            s.extra["laser_transmitted_J"] = src.transmitted
            s.extra["laser_reflected_J"] = src.reflected
            s.extra["laser_outside_J"] = src.outside
            return p

        return rate

    def between_segments(self, model) -> Rescan | None:
        return None if model.frozen else Rescan(self.source(model))


EFFECT = Laser()
