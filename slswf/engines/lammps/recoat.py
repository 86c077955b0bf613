"""Recoating (deck lammps_inputs/recoat.lmp): a new layer of powder spread by a blade over the
previous layer, with the bed's DEM contacts in LAMMPS.

The platform drops by `layers.thickness`: the blade's lower edge passes that far above the
level the previous layer was struck to (the previous blade's edge; over the first bed, never
struck, the 95th percentile of its surface's height). The new powder (what fills the previous
layer's mean surface up to the blade's edge at a solid fraction of 0.58) is first dropped and rolled onto the previous layer (slswf/core/deposition.py: a heap at
rest, as the pour's deposition); LAMMPS then moves the blade over it from x = 0 to past the bed's
end at `layers.recoater_speed`, striking off the powder above its edge and pushing it over the
build chamber's wall at the bed's end (x = length, its top half a largest radius below the blade's
edge: the layer ends against it), then removes the blade and lets what is left settle to the pour's rest criterion (the layer
the blade leaves creeps on for a few tens of ms). Only the held spheres the new powder can reach
take part (`in_reach`): the rest are fixed and out of reach, and leaving them out changes no
force. The previous layers are held where they are: their fused particles are one body, and
the powder around them, at the preheat a few kelvin below melting, is caked in a real machine;
with this model's cohesionless powder, free previous-layer particles were swept along by the heap
ahead of the blade (5.6 % of a 2216-particle bed's particles moved more than 0.2 radii, the most
18 radii, at 0.05 m/s), which a caked bed does not do. Powder pushed past the bed's end is
removed. Spread layers are cached like poured beds, by the previous bed, what is held, the layer
and the scene's bed and layer fields."""
from __future__ import annotations

import hashlib
import json
import math
import shutil
import time
from pathlib import Path

import numpy as np
from scipy.ndimage import minimum_filter
from scipy.spatial import cKDTree

from ... import bed as bed_mod
from ...core.constants import GRAVITY
from ...core.deposition import DepositionFailed, deposit
from ...core.errors import SceneError
from ...core.geometry import Grid, surface_height
from ...core.text import fmt, template
from ...scene import Scene
from .mpi import new_lammps, working_directory
from .pour import pour_parameters

SPREAD_EXCESS = 1.0  # powder brought in, over what fills the previous surface up to the blade's edge at 0.58 solid fraction
SPREAD_ALGORITHM = 9  # bump when the recipe changes: invalidates cached spreads
MAX_SETTLE = 0.1  # s of settling after the blade has passed, at most (its last largest speed is recorded): the layer the
# blade leaves creeps on for tens of ms (the two-layer example's came to rest 30 ms after the blade, the three-layer
# build's third layer 55.8 ms after it: past the 50 ms this was before)
CHAMBER_CLEARANCE = 0.5  # of the largest radius: the chamber wall's top below the blade's edge (the blade's clearance
# over the machine's deck). With none the blade pinched particles against the wall's top and threw them up at ~0.1 m/s:
# the two-layer example's third layer was still moving 50 ms later; with 0.25-1.0 r_max both spreads rest in 24-39 ms
WALL_SLACK = 0.05  # of r: a new particle this far past an end of the bed, pressed against its wall, is still on it


def surface_grid(scene: Scene, r: np.ndarray) -> Grid:
    """The pixel grid the recoat looks at a bed's top surface on (coarser than the analysis's)."""
    return Grid.for_bed(scene.bed.length, scene.bed.width, float(r.min()), max_pixels=400_000)


def mean_surface(scene: Scene, xyz: np.ndarray, r: np.ndarray) -> float:
    """Mean height of the bed's top surface over the pixels a vertical ray finds a sphere in (m)."""
    grid = surface_grid(scene, r)
    return float(np.nanmean(surface_height(grid, xyz, r)))


MAX_IMPACT_OVERLAP = 0.2  # of r_min: a particle hit by the blade at v overlaps it by about v t_c / pi


def speed_limit(bed: bed_mod.BedData) -> float:
    """The fastest blade the bed's contacts take (m/s): one the powder meets at v overlaps it by
    about v t_c / pi (t_c the contact time of the smallest particle), kept under 0.2 r_min."""
    params = bed.info.get("pour") or {}
    t_c = params.get("contact_time")
    return math.inf if not t_c else MAX_IMPACT_OVERLAP * float(bed.radius.min()) * math.pi / float(t_c)


def previous_top(scene: Scene, previous: bed_mod.BedData, xyz: np.ndarray) -> float:
    """The level the previous layer was struck to: where the previous blade's edge passed, or over
    the first bed (poured or deposited, never struck) the 95th percentile of its surface's height."""
    edge = (previous.info.get("spread") or {}).get("blade_edge_m")
    if edge is not None:
        return float(edge)
    grid = surface_grid(scene, previous.radius)
    return float(np.nanpercentile(surface_height(grid, xyz, previous.radius), 95))


def in_reach(scene: Scene, xyz: np.ndarray, r: np.ndarray, r_new: np.ndarray) -> np.ndarray:
    """Which spheres the recoat simulates: the new powder, and the held spheres it can touch. A new
    sphere of radius p cannot have its centre below the height where one dropped straight down
    first meets the bed (the spheres' heights with their radii grown by p; the plate where it meets
    none), so it touches no held sphere whose top lies more than p below the lowest such height
    within 2 of the largest radii around it; 1 largest radius more is kept as a margin. The held
    spheres below are fixed and out of its reach: they would only cost neighbour lists, and from the
    third layer on they are most of the bed. The recoat checks afterwards that no new sphere
    touches one (a sphere can pass between held spheres only through a gap wider than itself)."""
    if not len(r_new):
        return np.ones(len(r), dtype=bool)
    p, r_max = float(r_new.min()), float(max(r.max(), r_new.max()))
    grid = surface_grid(scene, r)
    centre = np.nan_to_num(surface_height(grid, xyz, r + p), nan=p)
    lowest = minimum_filter(centre, size=2 * int(math.ceil(2 * r_max / grid.h)) + 1, mode="nearest")
    ix = np.clip((xyz[:, 0] / grid.h).astype(int), 0, grid.nx - 1)
    iy = np.clip((xyz[:, 1] / grid.h).astype(int), 0, grid.ny - 1)
    return np.r_[xyz[:, 2] + r >= lowest[ix, iy] - p - r_max, np.ones(len(r_new), dtype=bool)]


def untouched(xyz: np.ndarray, r: np.ndarray, new: np.ndarray, r_new: np.ndarray) -> bool:
    """No sphere at `new` overlaps one at `xyz` (the held spheres left out of the recoat)."""
    if not len(r) or not len(r_new):
        return True
    near = cKDTree(xyz).query_ball_point(new, float(r_new.max() + r.max()))
    return all(not js or np.all(np.linalg.norm(xyz[js] - p, axis=1) >= r[js] + ri) for p, ri, js in zip(new, r_new, near))


def spread_key(scene: Scene, xyz: np.ndarray, r: np.ndarray, held: np.ndarray, layer: int) -> str:
    h = hashlib.sha256()
    for a in (xyz, r, held.astype(np.uint8)):
        h.update(np.ascontiguousarray(a).tobytes())
    spec = {"algorithm": SPREAD_ALGORITHM, "layer": layer, "seed": scene.seed, "bed": scene.bed.model_dump(mode="json"),
            "layers": scene.layers.model_dump(mode="json"), "density": scene.material.density}
    h.update(json.dumps(spec, sort_keys=True).encode())
    return "spread-" + h.hexdigest()[:16]


def spread(scene: Scene, previous: bed_mod.BedData, xyz: np.ndarray, layer: int, cache: Path | None = None) -> bed_mod.BedData:
    """The bed after spreading layer `layer` (2, 3, ...) over the particles at `xyz` (the previous
    bed's, in its order): those first, in their order, then the new powder. From the cache, or
    spread once and cached."""
    r_old = previous.radius
    top = previous_top(scene, previous, xyz)
    held = np.ones(len(r_old), dtype=bool)  # the previous layers stay where they are (module docstring)
    root = cache or bed_mod.cache_root()
    folder = root / spread_key(scene, xyz, r_old, held, layer)
    if folder.exists():
        try:
            return bed_mod.load(folder)
        except bed_mod.CorruptBed:
            shutil.rmtree(folder, ignore_errors=True)
    with bed_mod.work_folder(cache) as work:  # removed unless renamed into the cache (an error, Ctrl-C, SIGTERM)
        info = _spread(scene, previous, xyz, held, top, layer, work)
        info["data_sha256"] = bed_mod.checksum(work / "bed.data")
        (work / "bed.json").write_text(json.dumps(info, indent=2))
        try:
            work.rename(folder)
        except OSError:  # another process finished first: the folder is removed on leaving
            pass
    return bed_mod.load(folder)


def _spread(scene: Scene, previous: bed_mod.BedData, xyz: np.ndarray, held: np.ndarray, top: float, layer: int,
            work: Path) -> dict:
    t_start = time.perf_counter()
    b, lay = scene.bed, scene.layers
    rng = np.random.default_rng([scene.seed, layer])
    r_old = previous.radius
    z_blade = top + lay.thickness
    surface_before = mean_surface(scene, xyz, r_old)
    fill = z_blade - surface_before  # from the previous layer's mean surface to the blade's edge
    r_new = bed_mod.sample_radii(scene, rng, thickness=SPREAD_EXCESS * fill)
    placing: dict = {}
    try:
        new = deposit(r_new, b.length, b.width, rng, base=(xyz, r_old), report=placing)
    except DepositionFailed as e:
        raise SceneError("layers.thickness", f"layer {layer}: {e}; try a thicker layer or a wider bed") from None
    t_placed = time.perf_counter()
    radii = np.r_[r_old, r_new]
    allxyz = np.r_[xyz, new]
    kinds = np.r_[np.where(held, 2, 1), np.ones(len(r_new), dtype=int)]
    r_max = float(radii.max())
    blade = 2 * r_max  # the blade's thickness along x
    travel = b.length + 2 * r_max  # its front from x = 0 to past the bed's end
    z_lid = float((allxyz[:, 2] + radii).max() + 40 * r_max)  # the blade reaches the lid: nothing passes over it
    z_top = z_lid + 2 * r_max
    x_range = (-blade - 2 * r_max, b.length + 20 * r_max)  # room past the end for what the blade pushes off
    sim = in_reach(scene, xyz, r_old, r_new)
    bed_mod.write_data(work / "recoat.data", allxyz[sim], radii[sim], scene.material.density, (b.length, b.width, z_top),
                       types=kinds[sim], x_range=x_range)
    params = previous.info.get("pour") or pour_parameters(scene, radii)
    dt = params["timestep"]
    deck = template("recoat.lmp").format(
        skin=fmt(params["skin"]), kn=fmt(params["kn"]), kt=fmt(params["kt"]), restitution=fmt(params["restitution"]),
        friction=fmt(params["friction"]), kr=fmt(params["kr"]), rolling_friction=fmt(params["rolling_friction"]),
        width=fmt(b.width), speed=fmt(lay.recoater_speed), gap=fmt(lay.thickness), blade_back=fmt(-blade),
        y_lo=fmt(-r_max), y_hi=fmt(b.width + r_max), z_blade=fmt(z_blade), z_top=fmt(z_top + r_max), z_lid=fmt(z_lid),
        x_end=fmt(x_range[1] - r_max), timestep=fmt(dt), length=fmt(b.length), chamber_back=fmt(b.length + blade), z_chamber=fmt(z_blade - CHAMBER_CLEARANCE * r_max),
    )
    (work / "in.recoat.lammps").write_text(deck)
    v_rest = 1e-3 * math.sqrt(GRAVITY * float(radii.min()))
    blade_steps = int(math.ceil(travel / lay.recoater_speed / dt))
    chunk = max(1, int(round(5 * params["contact_time"] / dt)))
    settle_steps, settled, v_max = 0, False, math.nan
    with working_directory(work):
        lmp = new_lammps(log="log.recoat.lammps")
        try:
            lmp.commands_string(deck)
            lmp.command(f"run {blade_steps}")
            lmp.command("unfix blade")  # past the bed's end: the settle goes on without it
            # what fell beyond the chamber's wall is off the bed and can touch nothing on it: it
            # would only cost the settle (a fifth of its atoms in the two-layer example)
            lmp.command("delete_atoms region trough compress no")  # ids kept: atom k + 1 is still sphere ids[k]
            n_trough = int(sim.sum()) - lmp.get_natoms()
            while settle_steps * dt < MAX_SETTLE:
                lmp.command(f"run {chunk}" + (" pre no post no" if settle_steps else " post no"))  # set up again after the unfix and delete
                settle_steps += chunk
                n = lmp.extract_setting("nlocal")
                x = lmp.numpy.extract_atom("x")[:n]
                v = lmp.numpy.extract_atom("v")[:n]
                on_bed = x[:, 0] <= b.length
                v_max = float(np.sqrt((v[on_bed] ** 2).sum(axis=1)).max())
                if v_max < v_rest:
                    settled = True
                    break
            n = lmp.extract_setting("nlocal")
            tag = lmp.numpy.extract_atom("id")[:n].copy()
            x_lmp = lmp.numpy.extract_atom("x")[:n].copy()
            if lmp.get_natoms() != sim.sum() - n_trough:
                raise RuntimeError(f"the recoat lost atoms: {int(sim.sum()) - n_trough - lmp.get_natoms()}")
        finally:
            lmp.close()
    ids = np.flatnonzero(sim)  # atom k + 1 of the recoat is sphere ids[k]
    x = np.full_like(allxyz, np.nan)  # NaN: removed from the trough
    x[~sim] = allxyz[~sim]
    x[ids[tag - 1]] = x_lmp
    there = np.isfinite(x[len(r_old):, 0])
    if not untouched(xyz[~sim[: len(r_old)]], r_old[~sim[: len(r_old)]], x[len(r_old):][there], r_new[there]):
        raise RuntimeError("the recoat's new powder reached the held spheres it left out (slswf.engines.lammps.recoat.in_reach)")
    n_old = len(r_old)
    old_now, new_now = x[:n_old], x[n_old:]
    # on the bed: not past its ends, but for the contact overlap of a particle resting against the wall at
    # x = 0 or the chamber's at x = L (under 2 % of r measured; what the blade pushed over lies beyond)
    slack = WALL_SLACK * r_new
    keep = (new_now[:, 0] <= b.length - r_new + slack) & (new_now[:, 0] >= r_new - slack)
    out_xyz, out_r = np.r_[old_now, new_now[keep]], np.r_[r_old, r_new[keep]]
    bed_mod.write_data(work / "bed.data", out_xyz, out_r, scene.material.density,
                       bed_mod.data_box(b.length, b.width, out_xyz, out_r))
    moved = np.linalg.norm(old_now - xyz, axis=1)
    top_after = mean_surface(scene, out_xyz, out_r)
    t_end = time.perf_counter()
    stats = bed_mod.statistics(bed_mod.BedData(xyz=out_xyz, radius=out_r, density=scene.material.density), scene)
    return {"pour": params, "packing": "spread", "layer": layer, "stats": stats,
            "spread": {"previous_top_m": top, "surface_before_m": surface_before, "surface_after_m": top_after,
                       "layer_thickness_m": top_after - surface_before,
                       "blade_edge_m": z_blade, "new_particles": int(keep.sum()), "brought_particles": len(r_new),
                       "pushed_off_particles": int((~keep).sum()), "held_particles": int(held.sum()),
                       "simulated_held_particles": int(sim[: len(r_old)].sum()),
                       "max_displacement_below_m": float(moved.max()) if len(moved) else 0.0,
                       "blade_time_s": blade_steps * dt, "settle_time_s": settle_steps * dt, "settled": settled,
                       "settle_v_max_m_s": v_max, "settle_v_rest_m_s": v_rest},
            "deposition": placing,
            "generation_wall_s": {"placement": t_placed - t_start, "settle": t_end - t_placed, "total": t_end - t_start}}
