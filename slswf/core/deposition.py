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

EPS = 1e-12  # of the angle along a path: an event must lie beyond the start
MAX_MOVES = 200  # falls and rolls of one sphere before it is left where it is (never reached in the tests)


class _Columns:
    """Spheres by vertical column of a square grid in x, y (cell side >= the largest diameter)."""

    def __init__(self, length: float, width: float, cell: float, n: int):
        self.cell = cell
        self.nx, self.ny = max(1, int(length // cell)), max(1, int(width // cell))
        self.members: list[list[int]] = [[] for _ in range(self.nx * self.ny)]
        self.xyz = np.zeros((n, 3))
        self.r = np.zeros(n)

    def _cell(self, x: float, y: float) -> tuple[int, int]:
        return min(self.nx - 1, max(0, int(x / self.cell))), min(self.ny - 1, max(0, int(y / self.cell)))

    def add(self, i: int, p: np.ndarray, r: float) -> None:
        self.xyz[i], self.r[i] = p, r
        cx, cy = self._cell(p[0], p[1])
        self.members[cx * self.ny + cy].append(i)

    def remove(self, i: int) -> None:
        cx, cy = self._cell(self.xyz[i, 0], self.xyz[i, 1])
        self.members[cx * self.ny + cy].remove(i)

    def near(self, x: float, y: float, reach: int = 1) -> np.ndarray:
        """Spheres in the columns within `reach` cells of (x, y)'s: 1 for a point (anything it can
        touch is within a diameter), 2 for a path around a support (a diameter from it, plus one)."""
        cx, cy = self._cell(x, y)
        out: list[int] = []
        for ix in range(max(0, cx - reach), min(self.nx, cx + reach + 1)):
            for iy in range(max(0, cy - reach), min(self.ny, cy + reach + 1)):
                out.extend(self.members[ix * self.ny + iy])
        return np.asarray(out, dtype=np.int64)


def _first_root(a: np.ndarray, b: np.ndarray, c: np.ndarray, phi0: float, phi1: float) -> tuple[float, int]:
    """First phi after phi0 towards phi1 with a cos(phi) + b sin(phi) = c, over the rows; (phi, row)
    or (phi1, -1) when no row has one in between."""
    rho = np.hypot(a, b)
    ok = (rho > 0) & (np.abs(c) <= rho)
    best, which = phi1, -1
    if not ok.any():
        return best, which
    base = np.arctan2(b[ok], a[ok])
    half = np.arccos(np.clip(c[ok] / rho[ok], -1.0, 1.0))
    rows = np.flatnonzero(ok)
    sign = 1.0 if phi1 >= phi0 else -1.0
    span = abs(phi1 - phi0)
    for root in (base + half, base - half):
        d = np.mod(sign * (root - phi0), 2 * math.pi)  # travel from phi0 to the root along the path
        hit = (d > EPS) & (d <= span)
        if hit.any():
            k = int(np.argmin(np.where(hit, d, np.inf)))
            phi = phi0 + sign * d[k]
            if sign * (phi - best) < 0:
                best, which = phi, int(rows[k])
    return best, which


class _Deposit:
    def __init__(self, length: float, width: float, radii: np.ndarray):
        self.L, self.W = length, width
        self.cols = _Columns(length, width, 2.0 * float(radii.max()) * 1.0001, len(radii))
        self.placed = 0
        self.top = 0.0

    # constraints: ("s", j) a sphere already placed, ("x0"/"x1"/"y0"/"y1") a side wall
    def _walls(self, r: float) -> list[tuple[str, np.ndarray, float]]:
        """(name, inward normal m, offset q): the centre must keep m . p >= q."""
        ex, ey = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
        return [("x0", ex, r), ("x1", -ex, r - self.L), ("y0", ey, r), ("y1", -ey, r - self.W)]

    def drop(self, i: int, r: float, x: float, y: float) -> None:
        p = np.array([x, y, self.top + 2.0 * r])
        contacts: list = []
        left: tuple = ()  # spheres it just left: moving down away from them, it cannot meet them again
        for _ in range(MAX_MOVES):
            if not contacts:
                p, contacts, done = self._fall(p, r, left)
            else:
                p, contacts, done, left = self._roll(p, r, contacts)
            if done:
                break
        # round-off of the last move must not leave a centre outside the walls
        p[0], p[1], p[2] = min(max(p[0], r), self.L - r), min(max(p[1], r), self.W - r), max(p[2], r)
        self.cols.add(i, p, r)
        self.placed += 1
        self.top = max(self.top, p[2] + r)

    def _neighbours(self, p: np.ndarray, reach: int = 1) -> np.ndarray:
        return self.cols.near(p[0], p[1], reach)

    def _fall(self, p: np.ndarray, r: float, left: tuple):
        """Straight down to the first sphere below or the plate."""
        nb = self._neighbours(p)
        if left:
            nb = nb[~np.isin(nb, left)]
        if len(nb):
            c, R = self.cols.xyz[nb], self.cols.r[nb] + r
            d2 = (c[:, 0] - p[0]) ** 2 + (c[:, 1] - p[1]) ** 2
            inside = d2 < R * R
            zc = np.where(inside, c[:, 2] + np.sqrt(np.maximum(R * R - d2, 0.0)), -np.inf)
            zc[zc > p[2] + 1e-9 * r] = -np.inf  # above it: not in its way down
            k = int(np.argmax(zc))
            if zc[k] > r:
                return np.array([p[0], p[1], float(zc[k])]), [("s", int(nb[k]))], False
        return np.array([p[0], p[1], r]), [], True  # on the plate

    def _surface(self, con, r: float):
        """A constraint as (kind, centre or normal, radius or offset)."""
        if con[0] == "s":
            j = con[1]
            return "s", self.cols.xyz[j], self.cols.r[j] + r
        name, m, q = next(w for w in self._walls(r) if w[0] == con[0])
        return "p", m, q

    def _circle(self, p: np.ndarray, r: float, contacts: list):
        """The path of a sphere held by its contacts: a circle (centre, radius, e1 towards its lowest
        point, e2) and the angles of the start and of the end (one sphere: its equator, where the
        rolling sphere leaves it; two constraints: the lowest point)."""
        if len(contacts) == 1:
            _, c, R = self._surface(contacts[0], r)
            u = p - c
            u[2] = 0.0
            nu = np.linalg.norm(u)
            u = u / nu if nu > 1e-15 * R else np.array([1.0, 0.0, 0.0])
            e1, e2 = np.array([0.0, 0.0, -1.0]), u
            phi0 = math.atan2(float((p - c) @ e2), float((p - c) @ e1))
            return c, R, e1, e2, phi0, math.pi / 2
        (k1, a1, b1), (k2, a2, b2) = (self._surface(cn, r) for cn in contacts)
        if k1 == "p" and k2 == "p":
            return None
        if k1 == "p":
            (k1, a1, b1), (k2, a2, b2) = (k2, a2, b2), (k1, a1, b1)
        if k2 == "s":  # two spheres
            d = a2 - a1
            dist = float(np.linalg.norm(d))
            n = d / dist
            a = (dist * dist + b1 * b1 - b2 * b2) / (2 * dist)
            c0, rho2 = a1 + a * n, b1 * b1 - a * a
        else:  # a sphere and a wall: the centre plane m . p = q
            n = a2
            s = float(a1 @ n) - b2
            c0, rho2 = a1 - s * n, b1 * b1 - s * s
        if rho2 <= 0:
            return None
        down = np.array([0.0, 0.0, -1.0])
        e1 = down - (down @ n) * n
        ne = np.linalg.norm(e1)
        if ne < 1e-12:  # a horizontal circle: no way down
            return None
        e1 /= ne
        e2 = np.cross(n, e1)
        rho = math.sqrt(rho2)
        phi0 = math.atan2(float((p - c0) @ e2), float((p - c0) @ e1))
        return c0, rho, e1, e2, phi0, 0.0

    def _normal(self, con, p: np.ndarray, r: float) -> np.ndarray:
        """Unit normal of a contact, pointing into the moving sphere."""
        kind, a, _ = self._surface(con, r)
        if kind == "p":
            return a
        v = p - a
        return v / np.linalg.norm(v)

    def _choose(self, p: np.ndarray, r: float, contacts: list) -> list | None:
        """Which contacts the sphere moves on next, or None if it is held. The options are a free
        fall, a roll on one contact, or a roll along the circle of two; an option counts when it
        goes down and moves into no other contact (gravity outside the cone of the contact normals
        leaves such a direction: Farkas); the steepest is taken."""
        g = np.array([0.0, 0.0, -1.0])
        normals = [self._normal(cn, p, r) for cn in contacts]
        tol = 1e-9

        def feasible(d: np.ndarray, skip: tuple[int, ...]) -> bool:
            return all(normals[k] @ d >= -tol for k in range(len(contacts)) if k not in skip)

        options: list[tuple[float, list]] = []
        if feasible(g, ()):
            options.append((-1.0, []))
        for i, cn in enumerate(contacts):
            if normals[i] @ g >= -tol:
                continue  # gravity pulls it off this contact: no roll on it
            d = g - (g @ normals[i]) * normals[i]
            nd = float(np.linalg.norm(d))
            if nd > 1e-12 and feasible(d / nd, (i,)):
                options.append((float(d[2] / nd), [cn]))
        for i in range(len(contacts)):
            for j in range(i + 1, len(contacts)):
                pair = [contacts[i], contacts[j]]
                path = self._circle(p, r, pair)
                if path is None:
                    continue
                _, _, e1, e2, phi0, phi_end = path
                direction = 1.0 if phi_end >= phi0 else -1.0
                t = direction * (-math.sin(phi0) * e1 + math.cos(phi0) * e2)
                # both contacts must push: what gravity puts across the path, they carry
                across = g - (g @ t) * t
                lam, *_ = np.linalg.lstsq(np.column_stack([normals[i], normals[j]]), -across, rcond=None)
                if np.all(lam >= -tol) and feasible(t, (i, j)):
                    options.append((float(t[2]), pair))
        down = [o for o in options if o[0] < -tol]
        if not down:
            return None
        return min(down, key=lambda o: o[0])[1]

    def _roll(self, p: np.ndarray, r: float, contacts: list):
        """One move along the contacts; returns (p, contacts, at rest, spheres it left)."""
        chosen = self._choose(p, r, contacts)
        if chosen is None:
            return p, contacts, True, ()  # held: at rest
        left = tuple(cn[1] for cn in contacts if cn[0] == "s" and cn not in chosen)
        contacts = chosen
        spheres = [cn for cn in contacts if cn[0] == "s"]
        if not spheres:
            return p, [], False, left  # a free fall (or along a wall)
        path = self._circle(p, r, contacts)
        if path is None:
            return p, contacts, True, ()  # no way down along the contacts: left where it is
        c0, rho, e1, e2, phi0, phi_end = path
        # obstacles: the other spheres near the path, the side walls, the plate
        held = {cn[1] for cn in spheres}
        nb = np.array([j for j in self._neighbours(c0, reach=2) if j not in held], dtype=np.int64)
        best, event = phi_end, None
        direction = 1.0 if phi_end >= phi0 else -1.0
        tangent = direction * (-math.sin(phi0) * e1 + math.cos(phi0) * e2)
        if len(nb):
            cm, Rm = self.cols.xyz[nb], self.cols.r[nb] + r
            rel = p - cm
            into = (np.linalg.norm(rel, axis=1) - Rm <= 1e-9 * r) & (rel @ tangent < 0)
            if into.any():  # touching one already and heading into it: it is a contact now
                return p, contacts + [("s", int(nb[np.flatnonzero(into)[0]]))], False, ()
            w = c0 - cm
            a = 2 * rho * (w @ e1)
            b = 2 * rho * (w @ e2)
            cc = Rm * Rm - rho * rho - np.einsum("ij,ij->i", w, w)
            phi, k = _first_root(a, b, cc, phi0, best)
            if k >= 0:
                best, event = phi, ("s", int(nb[k]))
        names = {cn[0] for cn in contacts}
        planes = [w for w in self._walls(r) if w[0] not in names] + [("plate", np.array([0.0, 0.0, 1.0]), r)]
        for name, m, q in planes:  # m . (c0 + rho (cos e1 + sin e2)) = q
            if float(m @ p) - q <= 1e-12 * r and float(m @ tangent) < 0:
                best, event = phi0, (name,)  # on that plane already and heading through it
                break
            phi, k = _first_root(np.array([rho * (m @ e1)]), np.array([rho * (m @ e2)]), np.array([q - m @ c0]), phi0, best)
            if k >= 0:
                best, event = phi, (name,)
        p = c0 + rho * (math.cos(best) * e1 + math.sin(best) * e2)
        if event is None:
            if len(contacts) == 1:
                return p, [], False, (contacts[0][1],)  # over the equator: it falls again
            return p, contacts, False, ()  # the bottom of the groove: held, or rolls on one (next move)
        if event[0] == "plate":
            p[2] = r
            return p, contacts, True, ()
        return p, contacts + [event], False, ()


def overlapping(xyz: np.ndarray, radii: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """Spheres that overlap another by more than `tol` x the smallest radius (the later of each pair)."""
    pairs = cKDTree(xyz).query_pairs(2.0 * float(radii.max()), output_type="ndarray")
    if not len(pairs):
        return np.zeros(0, dtype=np.int64)
    gap = np.linalg.norm(xyz[pairs[:, 0]] - xyz[pairs[:, 1]], axis=1) - radii[pairs[:, 0]] - radii[pairs[:, 1]]
    return np.unique(pairs[gap < -tol * float(radii.min())].max(axis=1))


def deposit(radii: np.ndarray, length: float, width: float, rng: np.random.Generator,
            base: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Centres of the spheres `radii`, dropped in this order at random points of the bed (onto the
    spheres `base` = (centres, radii) where given: a layer spread over the one before; those stay).

    Frictionless rolling makes a denser packing than the frictional LAMMPS pour (measured on the
    Table 1 bed after the settle: solid fraction 0.534 against 0.498, mean coordination 4.7
    against 3.75); stopping rolls at a friction angle came closer (0.493) but left packings that
    LAMMPS took as long to settle as a pour (measured before the pour had twisting friction). A sphere whose moves went wrong in round-off and
    left it overlapping another is dropped again on top (checked; an overlap would explode in
    the settle)."""
    radii = np.asarray(radii, float)
    b_xyz, b_r = (np.zeros((0, 3)), np.zeros(0)) if base is None else (np.asarray(base[0], float), np.asarray(base[1], float))
    nb = len(b_r)
    every = np.r_[b_r, radii]
    dep = _Deposit(length, width, every)
    for j in range(nb):  # the spheres there already (they may overlap each other: a settled bed)
        p = b_xyz[j].copy()
        p[0], p[1] = min(max(p[0], 0.0), length), min(max(p[1], 0.0), width)
        dep.cols.add(j, p, float(b_r[j]))
        dep.top = max(dep.top, float(p[2] + b_r[j]))
    dep.cols.xyz[:nb] = b_xyz  # their own centres (the columns only need the clipped ones)
    for i, r in enumerate(radii):
        dep.drop(nb + i, float(r), rng.uniform(r, length - r), rng.uniform(r, width - r))
    for _ in range(5):
        bad = overlapping(dep.cols.xyz, every)
        bad = bad[bad >= nb]  # the base's own overlaps are its contacts
        if not len(bad):
            return dep.cols.xyz[nb:].copy()
        for i in bad:
            dep.cols.remove(int(i))
            r = float(every[i])
            dep.drop(int(i), r, rng.uniform(r, length - r), rng.uniform(r, width - r))
    raise RuntimeError(f"the deposition left {len(bad)} overlapping spheres after 5 tries: use bed.packing = \"poured\"")
