"""The LAMMPS pour that makes a bed (deck lammps_inputs/bed.lmp). `bed.packing = "poured"`:
particles start on a loose jittered lattice, fall under gravity onto the build plate inside four side walls, and settle with
damped Hooke contacts (seed paper eq. 2-3, 8), Coulomb, rolling and twisting friction (the last
stops spin about a contact normal, which otherwise kept a few spheres moving long after the rest)
until every particle is slower than 0.1 % of sqrt(g r). `"deposited"`: particles are first dropped and rolled one by one into a stable
random packing (slswf/core/deposition.py), and the same LAMMPS contacts settle it under gravity
until at rest, from a few contact times on: first under a drag (DEPOSITED_DAMPING), then without
it to the same rest criterion. The stiffness is numerical: static overlaps ~0.2 % of
r at the bottom of the bed."""
from __future__ import annotations

import math
import os
import shutil
import time
from pathlib import Path

import numpy as np

from ... import bed as bed_mod
from ...core.constants import GRAVITY
from ...core.deposition import deposit
from ...core.progress import bar as progress_bar
from ...core.text import fmt, template
from ...scene import Scene
from .mpi import new_lammps, working_directory

POUR_RESTITUTION = 0.3  # [A] numerical pour damping; the bed is frozen before heating
POUR_FRICTION = 0.5  # [A] PA12 powder inter-particle friction, typical 0.3-0.6
POUR_OVERLAP = 2e-3  # [A] target static overlap / r_min at the bottom of the bed
POUR_ROLLING_FRICTION = 0.1  # [A] rolling resistance: without it spheres roll on the plate for ever
# [A] a deposited packing settles first under a drag -v m/(DEPOSITED_DAMPING t_c) on every sphere
# (m of the mean radius): it takes up the compression wave and the roll-outs that otherwise took
# the settle ~150 contact times; a drag has no force at rest (a packing at rest stays as it is)
DEPOSITED_DAMPING = 3.0
# [A] ... but at most gamma = DRAG_STEP_LIMIT m_min / dt: fix viscous's explicit step on the smallest
# sphere is unstable above gamma dt / m = 2 (a uniform 10-100 um bed, mean radius 5.5 r_min, was at 2.2
# and lost atoms); at most 0.5 the smallest sphere's velocity decays without changing sign, and
# monodisperse beds and ratios of mean to smallest radius up to 37.5^(1/3) = 3.347 stay as they were
# (gamma dt / m_min = (r_mean / r_min)^3 / 75 at dt = t_c / 25; min() returns the drag's own term)
DRAG_STEP_LIMIT = 0.5
DRAG_OFF_QUANTILE = 0.99  # the drag goes once this share of the spheres is at rest
CONFIRM_CONTACT_TIMES = 10  # after the drag is removed, the settle runs at least this long without it


def build(scene: Scene, progress: bool = False, cache: Path | None = None) -> bed_mod.BedData:
    """The bed of a scene: from the cache, or poured once and cached."""
    bed_mod.check_size(scene)
    have = bed_mod.cached(scene, cache)
    if have is not None:
        return have
    work = bed_mod.new_work_folder(cache)
    try:
        info = pour(scene, work, progress)
        return bed_mod.store(scene, work, info, cache)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise


def initial_positions(scene: Scene, radii: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """A loose jittered lattice, large particles and small in random order; returns (xyz, box height)."""
    b = scene.bed
    rmax = float(radii.max())
    s = 2.2 * rmax
    nx, ny = int(b.length // s), int(b.width // s)
    nz = int(math.ceil(len(radii) / (nx * ny)))
    ix, iy, iz = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    sites = np.stack([ix.ravel(), iy.ravel(), iz.ravel()], axis=1).astype(float)
    sites = sites[np.lexsort((rng.random(len(sites)), sites[:, 2]))][: len(radii)]  # fill from the bottom
    x0 = (b.length - nx * s) / 2 + (sites[:, 0] + 0.5) * s
    y0 = (b.width - ny * s) / 2 + (sites[:, 1] + 0.5) * s
    z0 = (sites[:, 2] + 0.5) * s
    jitter = (s / 2 - rmax) * 0.9
    xyz = np.stack([x0, y0, z0], axis=1) + rng.uniform(-jitter, jitter, (len(radii), 3))
    return xyz, (nz + 2) * s


def pour_parameters(scene: Scene, radii: np.ndarray) -> dict[str, float]:
    b = scene.bed
    rho = scene.material.density
    r_mean = float(radii.mean())
    load = rho * GRAVITY * 0.6 * b.thickness * (2 * r_mean) ** 2  # column weight on a bottom particle
    kn = load / (POUR_OVERLAP * float(radii.min()))
    m_min = _sphere_mass(rho, float(radii.min()))
    t_contact = math.pi * math.sqrt(m_min / 2 / kn)
    return {
        "kn": kn, "kt": 2.0 / 7.0 * kn, "restitution": POUR_RESTITUTION, "friction": POUR_FRICTION,
        "kr": 2.0 / 7.0 * kn, "rolling_friction": POUR_ROLLING_FRICTION,
        "contact_time": t_contact, "timestep": t_contact / 25.0, "skin": 0.2 * float(radii.min()),
    }


def pour_deck(scene: Scene, pour: dict[str, float]) -> str:
    deck = template("bed.lmp").format(
        skin=fmt(pour["skin"]), kn=fmt(pour["kn"]), kt=fmt(pour["kt"]),
        restitution=fmt(pour["restitution"]), friction=fmt(pour["friction"]),
        kr=fmt(pour["kr"]), rolling_friction=fmt(pour["rolling_friction"]), length=fmt(scene.bed.length),
        width=fmt(scene.bed.width), timestep=fmt(pour["timestep"]),
    )
    if "drag" in pour:  # removed by the settle loop once the packing is at rest under it
        deck += ("\n# a deposited packing settles under a drag first (slswf/engines/lammps/pour.py), then without it\n"
                 f"fix             drag all viscous {fmt(pour['drag'])}\n")
    return deck


def drag(scene: Scene, radii: np.ndarray, contact_time: float, timestep: float) -> float:
    """The settle's drag coefficient (kg/s) for a deposited packing: m(mean radius) / (DEPOSITED_DAMPING
    t_c), at most DRAG_STEP_LIMIT m(smallest radius) / dt, where the step on the smallest sphere is stable."""
    rho = scene.material.density
    return min(_sphere_mass(rho, float(radii.mean())) / (DEPOSITED_DAMPING * contact_time),
               DRAG_STEP_LIMIT * _sphere_mass(rho, float(radii.min())) / timestep)


def _sphere_mass(density: float, radius: float) -> float:
    return density * 4.0 / 3.0 * math.pi * radius ** 3


def pour(scene: Scene, work: Path, progress: bool) -> dict:
    """Pour the scene's bed in `work` (bed.data, in.bed.lammps, log.bed.lammps); returns its info."""
    t_start = time.perf_counter()
    rng = np.random.default_rng(scene.seed)
    radii = bed_mod.sample_radii(scene, rng)
    params = pour_parameters(scene, radii)
    placing: dict = {}  # the deposition's re-drops (deposited beds)
    if scene.bed.packing == "deposited":
        # dropped and rolled into place (slswf/core/deposition.py): LAMMPS only settles a packing
        # already dense and at rest, over a few contact times instead of the fall of a loose lattice
        xyz0 = deposit(radii, scene.bed.length, scene.bed.width, rng, report=placing)
        height = float((xyz0[:, 2] + radii).max() + 4 * radii.max())
        chunk = max(1, int(round(5 * params["contact_time"] / params["timestep"])))
        t_min = 10 * params["contact_time"]
        params["drag"] = drag(scene, radii, params["contact_time"], params["timestep"])
    else:
        xyz0, height = initial_positions(scene, radii, rng)
        chunk = max(1, int(round(2e-3 / params["timestep"])))
        t_min = 2 * math.sqrt(2 * height / GRAVITY)  # nothing can be at rest before the top layer lands
    t_placed = time.perf_counter()
    box = (scene.bed.length, scene.bed.width, height)
    bed_mod.write_data(work / "init.data", xyz0, radii, scene.material.density, box)
    deck = pour_deck(scene, params)
    (work / "in.bed.lammps").write_text(deck)
    g_r = math.sqrt(GRAVITY * float(radii.min()))
    v_rest = 1e-3 * g_r  # at rest: every particle slower than 0.1 % of sqrt(g r)
    t_max, t = 0.5 + 2 * t_min, 0.0
    settled = False
    dragged = "drag" in params  # until 99 % are at rest under the drag; then to the rest criterion without it
    t_drag_off = None
    set_up = True  # the next run sets up (the first, and the first after the unfix: run.rst)
    with working_directory(work):
        lmp = new_lammps(log="log.bed.lammps")
        try:
            lmp.commands_string(deck)
            # it ends at rest, long before t_max as a rule: a limit, not a length (no time left to show)
            what = "settling deposited bed" if scene.bed.packing == "deposited" else "pouring bed"
            bar = progress_bar(t_max, what, "s simulated", enabled=progress, cap=True)
            while t < t_max:
                lmp.command(f"run {chunk}" + ("" if set_up else " pre no post no"))
                set_up = False
                t += chunk * params["timestep"]
                v = lmp.numpy.extract_atom("v")[: lmp.extract_setting("nlocal")]
                speed = np.sqrt((v * v).sum(axis=1))
                vmax = float(speed.max())
                if os.environ.get("SLSWF_DEBUG_POUR"):
                    print(t, vmax, float(np.percentile(speed, 99)), float(np.sqrt((speed**2).mean())))
                bar.set_postfix_str(f"fastest particle {vmax:.2e} m/s, at rest below {v_rest:.2e} m/s")
                bar.update(chunk * params["timestep"])
                if dragged and t > t_min and float(np.quantile(speed, DRAG_OFF_QUANTILE)) < v_rest:
                    # the bulk is at rest: the few still moving (a sphere rolling off an unstable
                    # spot near the top) do so faster without the drag
                    lmp.command("unfix drag")
                    dragged, t_drag_off, set_up = False, t, True
                    t_min = t + CONFIRM_CONTACT_TIMES * params["contact_time"]
                elif t > t_min and vmax < v_rest:
                    settled = True
                    break
            bar.close()
            n_now = lmp.get_natoms()
            tag = lmp.numpy.extract_atom("id")[: lmp.extract_setting("nlocal")].copy()
            x = lmp.numpy.extract_atom("x")[: len(tag)].copy()
            rr = lmp.numpy.extract_atom("radius")[: len(tag)].copy()
        finally:
            lmp.close()
    order = np.argsort(tag)
    xyz, radius = x[order], rr[order]
    if n_now != len(radii):
        raise RuntimeError(f"bed pour lost atoms: {len(radii) - n_now}")
    bed_mod.write_data(work / "bed.data", xyz, radius, scene.material.density,
                       bed_mod.data_box(scene.bed.length, scene.bed.width, xyz, radius))
    t_end = time.perf_counter()
    return {"pour": params, **({"deposition": placing} if placing else {}), "settled": settled, "settle_time_s": t, "fastest_at_end_m_s": vmax,
            **({"drag_removed_at_s": t_drag_off} if "drag" in params else {}), "v_rest_m_s": v_rest, "packing": scene.bed.packing,
            "generation_wall_s": {"placement": t_placed - t_start, "settle": t_end - t_placed, "total": t_end - t_start}}
