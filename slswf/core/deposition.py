"""A fast geometric deposition: spheres dropped one by one at random points over the bed, each
falling and rolling (without friction, quasi-statically) over the spheres already there until it
rests on the plate, on three supports that hold it (gravity inside the cone of their contact
normals), or on two at the bottom of the groove between them (Visscher and Bolsterli, Nature
239 (1972) 504, "Random packing of equal and unequal spheres in two and three dimensions"; a
random packing). The side walls
x = 0, length and y = 0, width are planes the spheres roll along. The spheres touch but do not
overlap: LAMMPS then settles the packing under gravity with its contact law (slswf/engines/
lammps/pour.py), so contacts, overlaps and rest come from DEM, from a start that is already dense
and nearly at rest."""
from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from . import native

EPS = 1e-12  # of the angle along a path: an event must lie beyond the start
MAX_MOVES = 200  # falls and rolls of one sphere; one that has not come to rest by then is dropped again
TOL = 1e-9  # of a component of a direction or of a contact force: how far below zero still counts as zero

# The moves work on 3-vectors as tuples of floats (numpy's per-call overhead on arrays of three was
# most of the time) and on numpy arrays over a sphere's neighbours, with elementwise operations only:
# no BLAS dot or matrix product (which may fuse multiplies and adds, differently on each CPU) and no
# numpy transcendental function (numpy's may be its own SIMD code); sqrt is IEEE, and sin, cos, atan2
# and acos are the C library's, through Python's math module. fixes/deposition.c runs the same
# operations in the same order, and so gives the same centres to the bit (tests/test_native.py).
Vec = tuple[float, float, float]
DOWN: Vec = (0.0, 0.0, -1.0)  # gravity's direction
UP: Vec = (0.0, 0.0, 1.0)  # the plate's inward normal
PARALLEL = 1e-12  # the Gram determinant of two contact normals below which they count as parallel


def _dot(u: Vec, v: Vec) -> float:
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def _axis_dot(m: Vec, v: Vec) -> float:
    """m . v for m with components 0 and +-1 (the walls, the plate, gravity); the leading 0.0 makes
    the sign of a zero that of a sum (+0.0)."""
    return 0.0 + m[0] * v[0] + m[1] * v[1] + m[2] * v[2]


def _pushes(ni: Vec, nj: Vec, across: Vec) -> bool:
    """Whether both contact forces lam of [ni nj] lam = -across (least squares: the 2 x 2 normal
    equations) are at least -TOL. Near-parallel normals (Gram determinant below PARALLEL) are taken
    as one contact, whose force the two share."""
    gii = ni[0] * ni[0] + ni[1] * ni[1] + ni[2] * ni[2]
    gjj = nj[0] * nj[0] + nj[1] * nj[1] + nj[2] * nj[2]
    gij = ni[0] * nj[0] + ni[1] * nj[1] + ni[2] * nj[2]
    ri = -(ni[0] * across[0] + ni[1] * across[1] + ni[2] * across[2])
    rj = -(nj[0] * across[0] + nj[1] * across[1] + nj[2] * across[2])
    det = gii * gjj - gij * gij
    if det > PARALLEL:
        li, lj = (gjj * ri - gij * rj) / det, (gii * rj - gij * ri) / det
        return li >= -TOL and lj >= -TOL
    return (ri + rj) / (gii + gjj) >= -TOL


class DepositionFailed(RuntimeError):
    """Spheres still overlapping or not at rest after the re-drops (a bed too narrow for its
    radius mix, as a rule)."""


class _Columns:
    """Spheres by vertical column of a square grid in x, y (cell side >= the largest diameter)."""

    def __init__(self, grid: tuple[float, int, int], n: int):
        self.cell, self.nx, self.ny = grid  # _grid's
        self.members: list[list[int]] = [[] for _ in range(self.nx * self.ny)]
        self.around: dict[tuple[int, int, int], list[list[int]]] = {}  # near's columns, by (cx, cy, reach)
        self.xyz = np.zeros((n, 3))  # for the moves' array work over neighbours
        self.r = np.zeros(n)
        self.pts: list[Vec] = [(0.0, 0.0, 0.0)] * n  # the same as floats, for the work on one sphere
        self.rad: list[float] = [0.0] * n

    def _cell(self, x: float, y: float) -> tuple[int, int]:
        return min(self.nx - 1, max(0, int(x / self.cell))), min(self.ny - 1, max(0, int(y / self.cell)))

    def add(self, i: int, p: Vec | np.ndarray, r: float) -> None:
        self.set_centre(i, p, r)
        cx, cy = self._cell(p[0], p[1])
        self.members[cx * self.ny + cy].append(i)

    def set_centre(self, i: int, p: Vec | np.ndarray, r: float) -> None:
        """The centre and radius of sphere i (its column is where add put it)."""
        self.xyz[i], self.r[i] = p, r
        self.pts[i], self.rad[i] = (float(p[0]), float(p[1]), float(p[2])), float(r)

    def remove(self, i: int) -> None:
        cx, cy = self._cell(self.xyz[i, 0], self.xyz[i, 1])
        self.members[cx * self.ny + cy].remove(i)

    def near(self, x: float, y: float, reach: int = 1) -> list[int]:
        """Spheres in the columns within `reach` cells of (x, y)'s: 1 for a point (anything it can
        touch is within a diameter), 2 for a path around a support (a diameter from it, plus one)."""
        cx, cy = self._cell(x, y)
        columns = self.around.get((cx, cy, reach))
        if columns is None:
            columns = self.around[cx, cy, reach] = [
                self.members[ix * self.ny + iy] for ix in range(max(0, cx - reach), min(self.nx, cx + reach + 1))
                for iy in range(max(0, cy - reach), min(self.ny, cy + reach + 1))]
        out: list[int] = []
        for members in columns:
            out.extend(members)
        return out


def _first_root(a: np.ndarray, b: np.ndarray, c: np.ndarray, phi0: float, phi1: float) -> tuple[float, int]:
    """First phi after phi0 towards phi1 with a cos(phi) + b sin(phi) = c, over the rows; (phi, row)
    or (phi1, -1) when no row has one in between."""
    rho = np.sqrt(a * a + b * b)
    rows = np.flatnonzero((rho > 0) & (np.abs(c) <= rho)).tolist()
    if not rows:
        return phi1, -1
    base = [math.atan2(b[k], a[k]) for k in rows]
    half = [math.acos(c[k] / rho[k]) for k in rows]  # |c| <= rho: c / rho is within [-1, 1] (division rounds monotonically)
    k, phi = _nearest(base, half, phi0, phi1)
    return (phi, rows[k]) if k >= 0 else (phi1, -1)


def _nearest(base: list[float], half: list[float], phi0: float, phi1: float) -> tuple[int, float]:
    """The roots base +- half: the row and angle of the first one after phi0 towards phi1, or (-1, phi1)."""
    sign = 1.0 if phi1 >= phi0 else -1.0
    span = abs(phi1 - phi0)
    best, which = phi1, -1
    for roots in ([x + y for x, y in zip(base, half)], [x - y for x, y in zip(base, half)]):
        dk, k = math.inf, -1  # the nearest of these roots ahead (the first row of a tie)
        for m, root in enumerate(roots):
            d = (sign * (root - phi0)) % (2 * math.pi)  # travel from phi0 to the root along the path
            if EPS < d <= span and d < dk:
                dk, k = d, m
        if k >= 0:
            phi = phi0 + sign * dk
            if sign * (phi - best) < 0:
                best, which = phi, k
    return which, best


def _first_plane_root(a: list[float], b: list[float], c: list[float], phi0: float, phi1: float,
                      reach: float) -> tuple[float, int]:
    """_first_root called on each row in turn, its phi1 the phi found so far (the planes met along a
    path, one after the other). `reach` bounds hypot(a, b) of every row: a row with |c| beyond it has
    no root and is passed over."""
    best, which = phi1, -1
    for k in range(len(a)):
        if not abs(c[k]) <= reach:
            continue
        h = math.sqrt(a[k] * a[k] + b[k] * b[k])
        if not (h > 0 and abs(c[k]) <= h):
            continue
        m, phi = _nearest([math.atan2(b[k], a[k])], [math.acos(c[k] / h)], phi0, best)  # within [-1, 1], as in _first_root
        if m >= 0:
            best, which = phi, k
    return best, which


def _grid(length: float, width: float, radii: np.ndarray) -> tuple[float, int, int]:
    """The columns' side (at least the largest diameter) and their number along x and y."""
    cell = 2.0 * float(radii.max()) * 1.0001
    return cell, max(1, int(length // cell)), max(1, int(width // cell))


class _Deposit:
    """The deposition in Python: the reference, and what runs where the C kernels cannot be built."""

    def __init__(self, length: float, width: float, radii: np.ndarray):
        self.L, self.W = length, width
        self.cols = _Columns(_grid(length, width, radii), len(radii))
        self.placed = 0
        self.top = 0.0
        self.walls: list[tuple[str, Vec, float]] = []  # _walls(r) of the sphere being dropped

    def base(self, xyz: np.ndarray, radii: np.ndarray) -> None:
        """The spheres 0..len(radii)-1 there already (they may overlap each other: a settled bed),
        each in the column of its centre clipped to the bed."""
        for j in range(len(radii)):
            p = xyz[j].copy()
            p[0], p[1] = min(max(p[0], 0.0), self.L), min(max(p[1], 0.0), self.W)
            self.cols.add(j, p, float(radii[j]))
            self.cols.set_centre(j, xyz[j], float(radii[j]))  # its own centre (the columns only need the clipped one)
            self.top = max(self.top, float(p[2] + radii[j]))

    def drop_many(self, first: int, radii: np.ndarray, xy: np.ndarray) -> list[int]:
        """Spheres first, first + 1, ... dropped in turn at the points xy; those not at rest."""
        return [first + k for k, (r, (x, y)) in enumerate(zip(radii.tolist(), xy.tolist())) if not self.drop(first + k, r, x, y)]

    def remove(self, i: int) -> None:
        self.cols.remove(i)

    def centres(self) -> np.ndarray:
        return self.cols.xyz.copy()

    # constraints: ("s", j) a sphere already placed, ("x0"/"x1"/"y0"/"y1") a side wall
    def _walls(self, r: float) -> list[tuple[str, Vec, float]]:
        """(name, inward normal m, offset q): the centre must keep m . p >= q."""
        ex, ey = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)
        mx, my = (-1.0, -0.0, -0.0), (-0.0, -1.0, -0.0)  # -ex, -ey (numpy's signs of zero)
        return [("x0", ex, r), ("x1", mx, r - self.L), ("y0", ey, r), ("y1", my, r - self.W)]

    def drop(self, i: int, r: float, x: float, y: float) -> bool:
        """Drop sphere i at (x, y) and place it where its moves end; False if they had not ended after
        MAX_MOVES (it is placed where it got to, and the caller drops it again)."""
        self.walls = self._walls(r)
        p: Vec = (x, y, self.top + 2.0 * r)
        contacts: list = []
        left: tuple = ()  # spheres it just left: moving down away from them, it cannot meet them again
        done = False
        for _ in range(MAX_MOVES):
            if not contacts:
                p, contacts, done = self._fall(p, r, left)
            else:
                p, contacts, done, left = self._roll(p, r, contacts)
            if done:
                break
        # round-off of the last move must not leave a centre outside the walls
        p = (min(max(p[0], r), self.L - r), min(max(p[1], r), self.W - r), max(p[2], r))
        self.cols.add(i, p, r)
        self.placed += 1
        self.top = max(self.top, p[2] + r)
        return done

    def _fall(self, p: Vec, r: float, left: tuple):
        """Straight down to the first sphere below or the plate."""
        nb = self.cols.near(p[0], p[1])
        for j in left:  # (each sphere is in one column: at most once)
            if j in nb:
                nb.remove(j)
        if nb:
            idx = np.array(nb, dtype=np.int64)
            c, R = self.cols.xyz[idx], self.cols.r[idx] + r
            d2 = (c[:, 0] - p[0]) ** 2 + (c[:, 1] - p[1]) ** 2
            inside = d2 < R * R
            zc = np.where(inside, c[:, 2] + np.sqrt(np.maximum(R * R - d2, 0.0)), -np.inf)
            zc[zc > p[2] + 1e-9 * r] = -np.inf  # above it: not in its way down
            k = int(np.argmax(zc))
            if zc[k] > r:
                return (p[0], p[1], float(zc[k])), [("s", nb[k])], False
        return (p[0], p[1], r), [], True  # on the plate

    def _surface(self, con, r: float) -> tuple[str, Vec, float]:
        """A constraint as (kind, centre or normal, radius or offset), for the sphere being dropped."""
        if con[0] == "s":
            j = con[1]
            return "s", self.cols.pts[j], self.cols.rad[j] + r
        name, m, q = next(w for w in self.walls if w[0] == con[0])
        return "p", m, q

    def _circle(self, p: Vec, r: float, contacts: list):
        """The path of a sphere held by its contacts: a circle (centre, radius, e1 towards its lowest
        point, e2) and the angles of the start and of the end (one sphere: its equator, where the
        rolling sphere leaves it; two constraints: the lowest point)."""
        if len(contacts) == 1:
            _, c, R = self._surface(contacts[0], r)
            w = (p[0] - c[0], p[1] - c[1], p[2] - c[2])
            u = (w[0], w[1], 0.0)
            nu = math.sqrt(_dot(u, u))
            e2 = (u[0] / nu, u[1] / nu, u[2] / nu) if nu > 1e-15 * R else (1.0, 0.0, 0.0)
            phi0 = math.atan2(_dot(w, e2), _axis_dot(DOWN, w))
            return c, R, DOWN, e2, phi0, math.pi / 2
        (k1, a1, b1), (k2, a2, b2) = (self._surface(cn, r) for cn in contacts)
        if k1 == "p" and k2 == "p":
            return None
        if k1 == "p":
            (k1, a1, b1), (k2, a2, b2) = (k2, a2, b2), (k1, a1, b1)
        if k2 == "s":  # two spheres
            d = (a2[0] - a1[0], a2[1] - a1[1], a2[2] - a1[2])
            dist = math.sqrt(_dot(d, d))
            n = (d[0] / dist, d[1] / dist, d[2] / dist)
            a = (dist * dist + b1 * b1 - b2 * b2) / (2 * dist)
            c0, rho2 = (a1[0] + a * n[0], a1[1] + a * n[1], a1[2] + a * n[2]), b1 * b1 - a * a
        else:  # a sphere and a wall: the centre plane m . p = q
            n = a2
            s = _axis_dot(n, a1) - b2
            c0, rho2 = (a1[0] - s * n[0], a1[1] - s * n[1], a1[2] - s * n[2]), b1 * b1 - s * s
        if rho2 <= 0:
            return None
        dn = _axis_dot(DOWN, n)
        e1 = (DOWN[0] - dn * n[0], DOWN[1] - dn * n[1], DOWN[2] - dn * n[2])
        ne = math.sqrt(_dot(e1, e1))
        if ne < 1e-12:  # a horizontal circle: no way down
            return None
        e1 = (e1[0] / ne, e1[1] / ne, e1[2] / ne)
        e2 = (n[1] * e1[2] - n[2] * e1[1], n[2] * e1[0] - n[0] * e1[2], n[0] * e1[1] - n[1] * e1[0])  # n x e1
        rho = math.sqrt(rho2)
        w = (p[0] - c0[0], p[1] - c0[1], p[2] - c0[2])
        phi0 = math.atan2(_dot(w, e2), _dot(w, e1))
        return c0, rho, e1, e2, phi0, 0.0

    def _normal(self, con, p: Vec, r: float) -> Vec:
        """Unit normal of a contact, pointing into the moving sphere."""
        kind, a, _ = self._surface(con, r)
        if kind == "p":
            return a
        v = (p[0] - a[0], p[1] - a[1], p[2] - a[2])
        nv = math.sqrt(_dot(v, v))
        return (v[0] / nv, v[1] / nv, v[2] / nv)

    def _choose(self, p: Vec, r: float, contacts: list):
        """Which contacts the sphere moves on next, or None if it is held, with the circle of the two
        it rolls on (None for a fall or a roll on one). The options are a free fall, a roll on one
        contact, or a roll along the circle of two; an option counts when it goes down and moves into
        no other contact (gravity outside the cone of the contact normals leaves such a direction:
        Farkas); the steepest is taken."""
        g = DOWN
        normals = [self._normal(cn, p, r) for cn in contacts]

        def feasible(d: Vec, skip: tuple[int, ...]) -> bool:
            return all(_dot(normals[k], d) >= -TOL for k in range(len(contacts)) if k not in skip)

        options: list[tuple[float, list, tuple | None]] = []
        if all(_axis_dot(g, nk) >= -TOL for nk in normals):
            options.append((-1.0, [], None))
        for i, cn in enumerate(contacts):
            ni = normals[i]
            gn = _axis_dot(g, ni)
            if gn >= -TOL:
                continue  # gravity pulls it off this contact: no roll on it
            d = (g[0] - gn * ni[0], g[1] - gn * ni[1], g[2] - gn * ni[2])
            nd = math.sqrt(_dot(d, d))
            if nd > 1e-12 and feasible((d[0] / nd, d[1] / nd, d[2] / nd), (i,)):
                options.append((d[2] / nd, [cn], None))
        for i in range(len(contacts)):
            for j in range(i + 1, len(contacts)):
                pair = [contacts[i], contacts[j]]
                path = self._circle(p, r, pair)
                if path is None:
                    continue
                _, _, e1, e2, phi0, phi_end = path
                t = _tangent(e1, e2, phi0, phi_end)
                # both contacts must push: what gravity puts across the path, they carry
                gt = _axis_dot(g, t)
                across = (g[0] - gt * t[0], g[1] - gt * t[1], g[2] - gt * t[2])
                if feasible(t, (i, j)) and _pushes(normals[i], normals[j], across):
                    options.append((t[2], pair, path))
        down = [o for o in options if o[0] < -TOL]
        if not down:
            return None, None
        steepest = min(o[0] for o in down)
        # the steepest; of moves as steep, the one on the most contacts: a roll on a sphere along a wall
        # it touches is the roll on the sphere and the wall, and taken on the sphere alone, round-off can
        # make the wall a plane it heads through, so that it stops there and starts again for ever
        _, chosen, path = max((o for o in down if o[0] <= steepest + 1e-12), key=lambda o: len(o[1]))
        return chosen, path

    def _roll(self, p: Vec, r: float, contacts: list):
        """One move along the contacts; returns (p, contacts, at rest, spheres it left)."""
        chosen, path = self._choose(p, r, contacts)
        if chosen is None:
            return p, contacts, True, ()  # held: at rest
        left = tuple(cn[1] for cn in contacts if cn[0] == "s" and cn not in chosen)
        contacts = chosen
        spheres = [cn for cn in contacts if cn[0] == "s"]
        if not spheres:
            return p, [], False, left  # a free fall (or along a wall)
        if path is None:  # a roll on one (_choose has the circle of a pair already)
            path = self._circle(p, r, contacts)
        if path is None:
            return p, contacts, True, ()  # no way down along the contacts: left where it is
        c0, rho, e1, e2, phi0, phi_end = path
        tangent = _tangent(e1, e2, phi0, phi_end)
        # obstacles: the other spheres near the path, the side walls, the plate
        nb = self.cols.near(c0[0], c0[1], reach=2)
        for cn in spheres:  # less those it rolls on (each sphere is in one column: at most once)
            if cn[1] in nb:
                nb.remove(cn[1])
        names = {cn[0] for cn in contacts}
        planes = [w for w in self.walls if w[0] not in names] + [("plate", UP, r)]
        through = next((name for name, m, q in planes  # on that plane already and heading through it
                        if _axis_dot(m, p) - q <= 1e-12 * r and _axis_dot(m, tangent) < 0), None)
        best, event = phi_end, None
        if nb:
            idx = np.array(nb, dtype=np.int64)
            cm, Rm = self.cols.xyz[idx], self.cols.r[idx] + r
            rx, ry, rz = p[0] - cm[:, 0], p[1] - cm[:, 1], p[2] - cm[:, 2]
            into = ((np.sqrt(rx * rx + ry * ry + rz * rz) - Rm <= 1e-9 * r)
                    & (rx * tangent[0] + ry * tangent[1] + rz * tangent[2] < 0))
            if into.any():  # touching one already and heading into it: it is a contact now
                return p, contacts + [("s", nb[int(np.flatnonzero(into)[0])])], False, ()
            if through is None:  # (else that plane comes first)
                wx, wy, wz = c0[0] - cm[:, 0], c0[1] - cm[:, 1], c0[2] - cm[:, 2]
                a = 2 * rho * (wx * e1[0] + wy * e1[1] + wz * e1[2])
                b = 2 * rho * (wx * e2[0] + wy * e2[1] + wz * e2[2])
                cc = Rm * Rm - rho * rho - (wx * wx + wy * wy + wz * wz)
                phi, k = _first_root(a, b, cc, phi0, best)
                if k >= 0:
                    best, event = phi, ("s", nb[k])
        if through is not None:
            best, event = phi0, (through,)
        else:  # m . (c0 + rho (cos e1 + sin e2)) = q
            # hypot(a, b) = rho |(m . e1, m . e2)| <= rho (e1, e2 orthonormal), but for round-off
            phi, k = _first_plane_root([rho * _axis_dot(m, e1) for _, m, _ in planes],
                                       [rho * _axis_dot(m, e2) for _, m, _ in planes],
                                       [q - _axis_dot(m, c0) for _, m, q in planes], phi0, best, rho * (1 + 1e-12))
            if k >= 0:
                best, event = phi, (planes[k][0],)
        cb, sb = math.cos(best), math.sin(best)
        p = (c0[0] + rho * (cb * e1[0] + sb * e2[0]), c0[1] + rho * (cb * e1[1] + sb * e2[1]),
             c0[2] + rho * (cb * e1[2] + sb * e2[2]))
        if event is None:
            if len(contacts) == 1:
                return p, [], False, (contacts[0][1],)  # over the equator: it falls again
            return p, contacts, False, ()  # the bottom of the groove: held, or rolls on one (next move)
        if event[0] == "plate":
            return (p[0], p[1], r), contacts, True, ()
        return p, contacts + [event], False, ()


class _NativeDeposit:
    """The same deposition in C (fixes/deposition.c), through the kernels' library."""

    def __init__(self, lib, length: float, width: float, radii: np.ndarray):
        self.lib, self.n = lib, len(radii)
        cell, nx, ny = _grid(length, width, radii)
        self.handle = lib.slswf_deposit_new(length, width, cell, nx, ny, self.n)
        if not self.handle:
            raise MemoryError(f"no memory for the deposition of {self.n} spheres")

    def __del__(self):
        if getattr(self, "handle", None):
            self.lib.slswf_deposit_free(self.handle)
            self.handle = None

    def _check(self, status: int) -> None:
        if status < 0:
            raise MemoryError(f"no memory for the deposition of {self.n} spheres")

    def base(self, xyz: np.ndarray, radii: np.ndarray) -> None:
        xyz, radii = np.ascontiguousarray(xyz, float), np.ascontiguousarray(radii, float)
        self._check(self.lib.slswf_deposit_base(self.handle, len(radii), native.address(xyz), native.address(radii)))

    def drop_many(self, first: int, radii: np.ndarray, xy: np.ndarray) -> list[int]:
        radii, xy = np.ascontiguousarray(radii, float), np.ascontiguousarray(xy, float)
        done = np.zeros(len(radii), dtype=np.int64)
        self._check(self.lib.slswf_deposit_drop(self.handle, first, len(radii), native.address(radii), native.address(xy),
                                                native.address(done, np.int64)))
        return (first + np.flatnonzero(done == 0)).tolist()

    def drop(self, i: int, r: float, x: float, y: float) -> bool:
        return not self.drop_many(i, np.array([r]), np.array([[x, y]]))

    def remove(self, i: int) -> None:
        self.lib.slswf_deposit_remove(self.handle, i)

    def centres(self) -> np.ndarray:
        out = np.zeros((self.n, 3))
        self.lib.slswf_deposit_centres(self.handle, native.address(out))
        return out


def _tangent(e1: Vec, e2: Vec, phi0: float, phi_end: float) -> Vec:
    """The unit tangent at phi0 of the circle (e1, e2), pointing towards phi_end."""
    direction = 1.0 if phi_end >= phi0 else -1.0
    s, c = -math.sin(phi0), math.cos(phi0)
    return (direction * (s * e1[0] + c * e2[0]), direction * (s * e1[1] + c * e2[1]),
            direction * (s * e1[2] + c * e2[2]))


def overlapping(xyz: np.ndarray, radii: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """Spheres that overlap another by more than `tol` x the smallest radius (the later of each pair)."""
    pairs = cKDTree(xyz).query_pairs(2.0 * float(radii.max()), output_type="ndarray")
    if not len(pairs):
        return np.zeros(0, dtype=np.int64)
    gap = np.linalg.norm(xyz[pairs[:, 0]] - xyz[pairs[:, 1]], axis=1) - radii[pairs[:, 0]] - radii[pairs[:, 1]]
    return np.unique(pairs[gap < -tol * float(radii.min())].max(axis=1))


def deposit(radii: np.ndarray, length: float, width: float, rng: np.random.Generator,
            base: tuple[np.ndarray, np.ndarray] | None = None, report: dict | None = None) -> np.ndarray:
    """Centres of the spheres `radii`, dropped in this order at random points of the bed (onto the
    spheres `base` = (centres, radii) where given: a layer spread over the one before; those stay).

    Frictionless rolling makes a denser packing than the frictional LAMMPS pour (measured on the
    Table 1 bed after the settle: solid fraction 0.534 against 0.498, mean coordination 4.7
    against 3.75); stopping rolls at a friction angle came closer (0.493) but left packings that
    LAMMPS took as long to settle as a pour (measured before the pour had twisting friction). A
    sphere whose moves went wrong in round-off and left it overlapping another, or that had not
    come to rest after MAX_MOVES moves, is dropped again at a new point (an overlap would explode
    in the settle; a sphere left mid-roll rolls on in it). `report`, where given, receives how
    many were: {"redropped_overlapping", "redropped_unfinished"}."""
    radii = np.asarray(radii, float)
    b_xyz, b_r = (np.zeros((0, 3)), np.zeros(0)) if base is None else (np.asarray(base[0], float), np.asarray(base[1], float))
    nb = len(b_r)
    every = np.r_[b_r, radii]
    if not (np.isfinite(every).all() and np.isfinite(b_xyz).all()):  # (C and Python would fail differently)
        raise ValueError("the deposition needs finite radii and base centres")
    lib = native.kernels()
    dep = _NativeDeposit(lib, length, width, every) if lib is not None else _Deposit(length, width, every)
    dep.base(b_xyz, b_r)
    # the drop points, x then y for each sphere in turn (the numbers of one rng.uniform call per coordinate)
    low = np.repeat(radii, 2)
    high = np.column_stack([length - radii, width - radii]).ravel()
    unfinished = dep.drop_many(nb, radii, rng.uniform(low, high).reshape(-1, 2))
    counts = {"redropped_overlapping": 0, "redropped_unfinished": 0}
    for _ in range(5):
        xyz = dep.centres()
        bad = overlapping(xyz, every)
        bad = bad[bad >= nb]  # the base's own overlaps are its contacts
        counts["redropped_overlapping"] += len(bad)
        counts["redropped_unfinished"] += len(unfinished)
        again = sorted({*map(int, bad), *unfinished})
        if not again:
            if report is not None:
                report.update(counts)
            return xyz[nb:].copy()
        unfinished = []
        for i in again:
            dep.remove(i)
            r = float(every[i])
            if not dep.drop(i, r, rng.uniform(r, length - r), rng.uniform(r, width - r)):
                unfinished.append(i)
    raise DepositionFailed(f"the deposition left {len(again)} spheres overlapping or not at rest after 5 tries")
