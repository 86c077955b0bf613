"""Sleepers far from every awake sphere, taken out of LAMMPS while the awake ones settle
(slswf/engines/lammps/pour.py). A sphere asleep neither moves nor is integrated, and pairs of
sleepers are not computed, but each sleeper still costs the pair style's and every fix's per-atom
loop at every step: at 106 341 spheres with 914 awake, 45 s of a 105 s settle. Those farther than
FAR_REACH mean radii (gap) from every awake sphere touch none, so they are deleted from LAMMPS
(delete_atoms) and their centres kept here. The awake spheres' travel is watched: once one has
moved halfway to that reach, the set is drawn again around the awake spheres where they are now,
those taken out that are now near are read back in (read_data add merge, into group asleep) and
those now far are taken out. The bed is then the spheres in LAMMPS and those kept here, which lie
where they fell asleep."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ... import bed as bed_mod

# [A] the gap, in mean radii, beyond which a sleeper is taken out; at 26 586 spheres with 232 awake
# 90 % of the bed lies beyond 4 mean radii of every awake sphere
FAR_REACH = 4.0
# [A] fewer far sleepers than this are left in: they cost less than a second of settle, and beds
# with fewer are settled by the same steps as before (deleting atoms reorders LAMMPS' force sums,
# which changes a bed's last bits)
FAR_MIN = 5000
REDRAW_AT = 0.5  # the share of the reach (less the neighbour skin) an awake sphere may travel before the set is drawn again


def far_from_awake(xyz: np.ndarray, radius: np.ndarray, awake: np.ndarray, reach: float) -> np.ndarray:
    """Of the spheres not `awake` (a mask), those whose gap to every awake sphere exceeds `reach`
    (a mask): the centre distance to the nearest awake centre, less its own radius and the largest
    awake radius, bounds that gap from below."""
    far = np.zeros(len(radius), dtype=bool)
    if not awake.any():
        far[:] = True
        return far
    asleep = np.flatnonzero(~awake)
    nearest, _ = cKDTree(xyz[awake]).query(xyz[asleep])
    far[asleep] = nearest - radius[asleep] - float(radius[awake].max()) > reach
    return far


def _take_out(lmp, ids: np.ndarray) -> None:
    """Delete the atoms `ids` from LAMMPS; the others keep their IDs. They are flagged in a per-atom
    integer written from numpy (fix property/atom, made at the first call) and grouped by it: a
    `group far id` list costs its length times the atoms, 9 s for 95 000 of 106 341."""
    if "far_flag" not in lmp.available_ids("fix"):
        lmp.commands_string("fix             far_flag all property/atom i_far ghost no\n"
                            "variable        far_v atom i_far")
    n = lmp.extract_setting("nlocal")
    flag = lmp.numpy.extract_atom("i_far")
    flag[:n] = np.isin(lmp.numpy.extract_atom("id")[:n], ids)
    lmp.commands_string("group           far variable far_v\ndelete_atoms    group far compress no\ngroup           far delete")


class FarSleepers:
    """The sleepers taken out of LAMMPS, by atom ID, and when. Made when the spheres fall asleep,
    with every sphere's ID, centre and radius and the awake IDs; `events` lists each drawing of the
    set (time, spheres out)."""

    def __init__(self, ids: np.ndarray, xyz: np.ndarray, radius: np.ndarray, awake: np.ndarray, skin: float,
                 work: Path, density: float, box: tuple[float, float, float]):
        """`work`: the folder LAMMPS runs in, absolute."""
        n = int(ids.max()) + 1
        self.xyz, self.radius = np.zeros((n, 3)), np.zeros(n)
        self.xyz[ids], self.radius[ids] = xyz, radius
        self.awake = np.zeros(n, dtype=bool)
        self.awake[awake] = True
        self.known = np.zeros(n, dtype=bool)  # the IDs of the bed's spheres: each is in LAMMPS or out
        self.known[ids] = True
        self.out = np.zeros(n, dtype=bool)
        self.reach = FAR_REACH * float(radius.mean())
        self.skin, self.work, self.density, self.box = skin, work, density, box
        self.origin = np.full((n, 3), np.nan)  # the awake spheres' centres when the set was drawn
        self.events: list[dict] = []

    def draw(self, lmp, t: float, ids: np.ndarray, x: np.ndarray) -> bool:
        """Draw the set around the awake spheres at `x` (the atoms `ids` in LAMMPS now): take out the
        sleepers now far, read back those now near. True if LAMMPS' atoms changed (the next run must
        set up)."""
        awake_here = self.awake[ids]
        self.xyz[ids[awake_here]] = x[awake_here]
        self.origin[:] = np.nan
        self.origin[ids[awake_here]] = x[awake_here]
        every = np.flatnonzero(self.known)
        far = far_from_awake(self.xyz[every], self.radius[every], self.awake[every], self.reach)
        out = np.zeros_like(self.out)
        if far.sum() >= FAR_MIN:
            out[every[far]] = True
        back = np.flatnonzero(self.out & ~out)
        more = np.flatnonzero(out & ~self.out)
        if len(back):  # (LAMMPS runs in the work folder: it reads the file by its name)
            path = self.work / "asleep.data"
            bed_mod.write_data(path, self.xyz[back], self.radius[back], self.density, self.box, ids=back)
            lmp.command(f"read_data       {path.name} add merge group asleep")
            path.unlink()
        if len(more):
            _take_out(lmp, more)
        self.out = out
        if len(back) or len(more) or not self.events:
            self.events.append({"at_s": t, "taken_out": int(out.sum()), "read_back": len(back)})
        return bool(len(back) or len(more))

    def watch(self, lmp, t: float, ids: np.ndarray, x: np.ndarray, vmax: float, chunk_s: float) -> bool:
        """After a segment: draw the set again once an awake sphere may reach halfway to the sleepers
        taken out before the next check (its travel since the last drawing, plus the fastest speed
        over a segment). True if LAMMPS' atoms changed."""
        if not self.out.any():
            return False
        moved = np.sqrt(((x - self.origin[ids]) ** 2).sum(axis=1))
        moved = moved[np.isfinite(moved)]
        if not len(moved) or float(moved.max()) + vmax * chunk_s < REDRAW_AT * (self.reach - self.skin):
            return False
        return self.draw(lmp, t, ids, x)

    def merged(self, tag: np.ndarray, x: np.ndarray, radius: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The atoms in LAMMPS (IDs, centres, radii) with those taken out."""
        out = np.flatnonzero(self.out)
        return np.r_[tag, out], np.r_[x, self.xyz[out]], np.r_[radius, self.radius[out]]
