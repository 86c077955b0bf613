"""The LAMMPS pour that makes a bed (deck lammps_inputs/bed.lmp). `bed.packing = "poured"`:
particles start on a loose jittered lattice, fall under gravity onto the build plate inside four side walls, and settle with
damped Hooke contacts (seed paper eq. 2-3, 8), Coulomb, rolling and twisting friction (the last
stops spin about a contact normal, which otherwise kept a few spheres moving long after the rest)
until every particle is slower than 0.1 % of sqrt(g r). `"deposited"`: particles are first dropped and rolled one by one into a stable
random packing (slswf/core/deposition.py), and the same LAMMPS contacts settle it under gravity
and Cundall's damping (SETTLE_DAMPING) to the same rest criterion, from a few contact times on;
once at most 2 % of the spheres move, those at rest fall asleep and the movers settle on them
(ASLEEP_SHARE). The stiffness is numerical: static overlaps ~0.2 % of r at the bottom of the bed."""
from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ... import bed as bed_mod
from ...core.constants import GRAVITY
from ...core.deposition import DepositionFailed, deposit
from ...core.errors import SceneError
from ...core.progress import bar as progress_bar
from ...core.text import fmt, template
from ...scene import Scene
from . import far_sleepers
from .mpi import mpi_rank, new_lammps, working_directory, world_size

POUR_RESTITUTION = 0.3  # [A] numerical pour damping; the bed is frozen before heating
POUR_FRICTION = 0.5  # [A] PA12 powder inter-particle friction, typical 0.3-0.6
POUR_OVERLAP = 2e-3  # [A] target static overlap / r_min at the bottom of the bed
POUR_ROLLING_FRICTION = 0.1  # [A] rolling resistance: without it spheres roll on the plate for ever
# [A] a deposited packing settles under Cundall's local damping (fix damping/cundall, Cundall 1987,
# PFC's default 0.7): each force and torque component is cut by this share while it speeds a sphere up
# and raised by it while it slows one down. It damps every mode alike, whatever the sphere's size or
# frequency (under a viscous drag a few spheres of the top moved on for tens of ms, most likely
# rocking on their rolling springs, which no contact damps), and has no force at rest or in steady
# motion. It is defined after gravity: it damps the net force, so that a sphere at rest under it is
# in force balance
SETTLE_DAMPING = 0.7
# [A] once no more than this share of the spheres is faster than the rest speed, the spheres at rest
# fall asleep (Box2D's and Bullet's sleeping bodies): they leave group live, keep their place and are
# no longer integrated, and pairs of them are no longer computed, while the movers and the spheres
# within AWAKE_REACH mean radii of touching one settle on them. The last movers of a large bed (a
# sphere wedged in a gap sliding through it, a cluster on a slope of the top) took tens of ms while
# the rest lay still: 152 s of a 26 586-sphere settle against 15 s to the bulk at rest
ASLEEP_SHARE = 0.02
AWAKE_REACH = 1.0
AWAKE_CONTACT_TIMES = 10  # the awake spheres settle at least this long (as the drag's removal did before 0.3)
SETTLE_CHECK_CONTACT_TIMES = 2.5  # the settle checks for rest (and for sleep) this often
GROUP_IDS_PER_COMMAND = 1000  # atom IDs per `group live id` command


def build(scene: Scene, progress: bool = False, cache: Path | None = None) -> bed_mod.BedData:
    """The bed of a scene: from the cache, or poured once and cached."""
    bed_mod.check_size(scene)
    have = bed_mod.cached(scene, cache)
    if have is not None:
        return have
    if world_size() > 1:  # every rank would settle its own atoms and decide alone (a bed of one rank's spheres)
        raise SceneError("bed", f"a bed is settled in one process, and this one is rank {mpi_rank()} of {world_size()} "
                                "under MPI: build it first without mpiexec (`slswf check` with the same scene and --set "
                                "options builds and caches it); cases under mpiexec then read it from the cache")
    with bed_mod.work_folder(cache) as work:  # removed unless stored (an error, Ctrl-C, SIGTERM)
        return bed_mod.store(scene, work, pour(scene, work, progress), cache)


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
    if "damping" in pour:  # a deposited packing: after gravity, so that the net force is damped
        deck += ("\n# a deposited packing settles under Cundall's damping of the net force (slswf/engines/lammps/pour.py)\n"
                 f"fix             settle_damping live damping/cundall {fmt(pour['damping'])} {fmt(pour['damping'])}\n")
    return deck


def awake_ids(xyz: np.ndarray, radius: np.ndarray, ids: np.ndarray, moving: np.ndarray) -> np.ndarray:
    """Atom IDs of the spheres that stay awake: those `moving` and those within AWAKE_REACH mean
    radii of touching one (the spheres they may push or settle on), sorted."""
    movers = np.flatnonzero(moving)
    if not len(movers):
        return np.zeros(0, dtype=np.int64)
    reach = AWAKE_REACH * float(radius.mean())
    keep = [movers]
    widest = radius[movers] + float(radius.max()) + reach  # the farthest centre a neighbour within reach can have
    for j, near in zip(movers, cKDTree(xyz).query_ball_point(xyz[movers], widest)):
        c = np.asarray(near, dtype=np.int64)
        gap = np.linalg.norm(xyz[c] - xyz[j], axis=1) - radius[c] - radius[j]
        keep.append(c[gap <= reach])
    return np.unique(ids[np.concatenate(keep)].astype(np.int64))


def fall_asleep(lmp, awake: np.ndarray) -> int:
    """Every sphere but `awake` (atom IDs) falls asleep: it leaves group live, which every fix of the
    deck acts on, is stopped, and pairs of sleeping spheres leave the neighbour list (no forces
    between them are computed). Returns how many stay awake."""
    lmp.command("group           live clear")
    for k in range(0, len(awake), GROUP_IDS_PER_COMMAND):
        lmp.command("group           live id " + " ".join(str(int(i)) for i in awake[k:k + GROUP_IDS_PER_COMMAND]))
    lmp.commands_string("\n".join([
        "group           asleep subtract all live",
        "velocity        asleep set 0.0 0.0 0.0 units box",
        "set             group asleep omega 0.0 0.0 0.0",
        "neigh_modify    exclude group asleep asleep",
    ]))
    return len(awake)


def _sphere_mass(density: float, radius: float) -> float:
    return density * 4.0 / 3.0 * math.pi * radius ** 3


def pour(scene: Scene, work: Path, progress: bool) -> dict:
    """Pour the scene's bed in `work` (bed.data, in.bed.lammps, log.bed.lammps); returns its info."""
    t_start = time.perf_counter()
    work = work.resolve()  # (LAMMPS runs in it: a relative cache folder would be relative to itself there)
    rng = np.random.default_rng(scene.seed)
    radii = bed_mod.sample_radii(scene, rng)
    params = pour_parameters(scene, radii)
    placing: dict = {}  # the deposition's re-drops (deposited beds)
    if scene.bed.packing == "deposited":
        # dropped and rolled into place (slswf/core/deposition.py): LAMMPS only settles a packing
        # already dense and at rest, over a few contact times instead of the fall of a loose lattice
        try:
            xyz0 = deposit(radii, scene.bed.length, scene.bed.width, rng, report=placing)
        except DepositionFailed as e:
            raise SceneError("bed.packing", f"{e}: use bed.packing = \"poured\", or a wider bed or a narrower radius "
                                            "range") from None
        height = float((xyz0[:, 2] + radii).max() + 4 * radii.max())
        chunk = max(1, int(round(SETTLE_CHECK_CONTACT_TIMES * params["contact_time"] / params["timestep"])))
        # no rest before 10 contact times of the heaviest sphere (the step follows the lightest's):
        # the deposited spheres start at rest, and on a 1-50 um bed the first check after 10 of the
        # lightest's came before any had sped up to the rest speed, an unsettled bed taken as settled
        t_min = 10 * params["contact_time"] * (float(radii.max()) / float(radii.min())) ** 1.5
        params["damping"] = SETTLE_DAMPING
    else:
        xyz0, height = initial_positions(scene, radii, rng)
        chunk = max(1, int(round(2e-3 / params["timestep"])))
        t_min = 2 * math.sqrt(2 * height / GRAVITY)  # nothing can be at rest before the top layer lands
    t_floor = t_min  # no rest before this
    t_placed = time.perf_counter()
    box = (scene.bed.length, scene.bed.width, height)
    bed_mod.write_data(work / "init.data", xyz0, radii, scene.material.density, box)
    deck = pour_deck(scene, params)
    (work / "in.bed.lammps").write_text(deck)
    g_r = math.sqrt(GRAVITY * float(radii.min()))
    v_rest = 1e-3 * g_r  # at rest: every particle slower than 0.1 % of sqrt(g r)
    t_max, t = 0.5 + 2 * t_min, 0.0
    settled = False
    sleeps = "damping" in params  # deposited: the spheres at rest fall asleep once few move
    t_asleep, awake = None, len(radii)
    far: far_sleepers.FarSleepers | None = None  # the sleepers taken out of LAMMPS (far_sleepers.py)
    set_up = True  # the next run sets up (the first, and the first after the spheres fall asleep: run.rst)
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
                moving = speed > v_rest
                if os.environ.get("SLSWF_DEBUG_POUR"):  # time, fastest, share moving, RMS speed, awake
                    print(t, vmax, float(moving.mean()), float(np.sqrt((speed**2).mean())), awake)
                bar.set_postfix_str(f"fastest particle {vmax:.2e} m/s, at rest below {v_rest:.2e} m/s")
                bar.update(chunk * params["timestep"])
                if t > t_min and vmax < v_rest:
                    settled = True
                    break
                if far is not None:  # an awake sphere halfway to the sleepers taken out: draw them again
                    ids = lmp.numpy.extract_atom("id")[: len(speed)].copy()
                    x = lmp.numpy.extract_atom("x")[: len(speed)].copy()
                    set_up = far.watch(lmp, t, ids, x, vmax, chunk * params["timestep"])
                if sleeps and t_asleep is None and t > t_min and moving.mean() <= ASLEEP_SHARE:
                    x = lmp.numpy.extract_atom("x")[: len(speed)]
                    ids = lmp.numpy.extract_atom("id")[: len(speed)]
                    rad = lmp.numpy.extract_atom("radius")[: len(speed)]
                    live = awake_ids(x, rad, ids, moving)
                    x, ids, rad = x.copy(), ids.copy(), rad.copy()  # (LAMMPS' own arrays: the commands below may move them)
                    awake = fall_asleep(lmp, live)
                    t_asleep, set_up = t, True
                    if len(radii) - awake >= far_sleepers.FAR_MIN:
                        far = far_sleepers.FarSleepers(ids, x, rad, live, params["skin"], work, scene.material.density, box)
                        far.draw(lmp, t, ids, x)
                    # the awake settle at least this long: one check at rest could be a turning point
                    t_min = max(t_min, t + AWAKE_CONTACT_TIMES * params["contact_time"])
            bar.close()
            n_now = lmp.get_natoms()
            tag = lmp.numpy.extract_atom("id")[: lmp.extract_setting("nlocal")].copy()
            x = lmp.numpy.extract_atom("x")[: len(tag)].copy()
            rr = lmp.numpy.extract_atom("radius")[: len(tag)].copy()
        finally:
            lmp.close()
    if far is not None:  # the sleepers taken out lie where they fell asleep
        n_now += int(far.out.sum())
        tag, x, rr = far.merged(tag, x, rr)
    order = np.argsort(tag)
    xyz, radius = x[order], rr[order]
    if n_now != len(radii):
        raise RuntimeError(f"bed pour lost atoms: {len(radii) - n_now}")
    if not np.array_equal(tag[order], np.arange(1, len(radii) + 1)):  # each sphere once, in LAMMPS or taken out
        raise RuntimeError("bed pour: the settled atoms are not the spheres 1..N, each once")
    bed_mod.write_data(work / "bed.data", xyz, radius, scene.material.density,
                       bed_mod.data_box(scene.bed.length, scene.bed.width, xyz, radius))
    t_end = time.perf_counter()
    return {"pour": params, **({"deposition": placing} if placing else {}), "settled": settled, "settle_time_s": t, "settle_min_s": t_floor, "fastest_at_end_m_s": vmax,
            **({"asleep_at_s": t_asleep, "awake_particles": awake, "far_asleep": [] if far is None else far.events}
               if sleeps else {}), "v_rest_m_s": v_rest, "packing": scene.bed.packing,
            "generation_wall_s": {"placement": t_placed - t_start, "settle": t_end - t_placed, "total": t_end - t_start}}
