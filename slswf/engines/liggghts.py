"""Engine `liggghts`: the same scene on the same bed with LIGGGHTS 3.8 (Debian package `liggghts`),
run as a subprocess; its output is turned into the same case folder.

Mapping (tested on two spheres and a sphere on the plate in tests/test_engines.py):
- conduction: LIGGGHTS `heat/gran/conduction` conducts H = 2 k sqrt(pi) a_lens with a_lens the
  radius of the lens where the spheres overlap (a_lens^2 = R^2 - (d/2)^2 for equal spheres, about
  2 delta R* against LAMMPS' a^2 = delta R*): about 2.5 x LAMMPS `heat radius` for the same k.
  slswf gives LIGGGHTS k = k_contact x sum(a) / sum(sqrt(pi) a_lens) over the bed's contacts, so
  the total contact conductance is the same and each contact's within ~delta/(4R).
- plate: LIGGGHTS' wall conduction uses the particles' (already scaled) conductivity with a
  different geometric factor, so the plate term G_i (T_w - T_i) with slswf's G_i goes into the
  per-particle heat source instead, exactly as the other engines apply it.
- laser: a per-step heat source `set ... heatSource v_hs` evaluated at each step's mid-time; each
  particle's visible area, centroid and second moments come from slswf's ray casting, and the
  Gaussian is integrated over it to second order (the other engines sum it over pixels: the two
  agree to a few 0.1 %).
- convection and radiation: in the same heat source, over each particle's visible area.
- bookkeeping (peak temperature, its time, first time fused) in per-atom properties updated after
  every step; energies by `fix ave/time ... ave running` of the rates.
"""
from __future__ import annotations

import math
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np

from .. import __version__
from ..bed import data_box, write_data
from ..casefolder import atomic_write
from ..core.constants import SIGMA_SB
from ..core.errors import RunError, SceneError
from ..core.text import fmt, template
from ..effects import REGISTRY, fusion_temperature
from ..model import Model
from ..stability import Timestep
from .base import Final, Segment, surface_absorption_only
from .records import DumpFiles, Guard, fused_times, initial_segment

ENGINE = "liggghts"
BINARY = "liggghts"


def available() -> str | None:
    return shutil.which(BINARY)


def exposure_moments(model: Model) -> dict[str, np.ndarray]:
    """Visible area, centroid and covariance of each particle's lit pixels."""
    own = model.owner
    h = model.grid.h
    n = model.bed.n
    ix, iy = np.nonzero(own >= 0)
    o = own[ix, iy]
    x, y = (ix + 0.5) * h, (iy + 0.5) * h
    cnt = np.bincount(o, minlength=n).astype(float)
    safe = np.maximum(cnt, 1)
    cx, cy = np.bincount(o, x, n) / safe, np.bincount(o, y, n) / safe
    mxx = np.bincount(o, x * x, n) / safe - cx**2
    myy = np.bincount(o, y * y, n) / safe - cy**2
    mxy = np.bincount(o, x * y, n) / safe - cx * cy
    return {"area": cnt * h * h, "cx": cx, "cy": cy, "mxx": np.maximum(mxx, 0), "mxy": mxy, "myy": np.maximum(myy, 0)}


def lens_ratio(model: Model) -> float:
    """sum(a) / sum(sqrt(pi) a_lens) over the contacts: LIGGGHTS k = k_contact x this."""
    pairs = model.pairs
    if not len(pairs):
        return 1.0
    r = model.bed.radius
    ri, rj = r[pairs[:, 0]], r[pairs[:, 1]]
    d = np.linalg.norm(model.bed.xyz[pairs[:, 0]] - model.bed.xyz[pairs[:, 1]], axis=1)
    # radius of the circle where the two spheres intersect
    a_lens2 = ri**2 - ((d**2 - rj**2 + ri**2) / (2 * d)) ** 2
    return float(model.contact_radius_lammps.sum() / (math.sqrt(math.pi) * np.sqrt(np.maximum(a_lens2, 0)).sum()))


def _clamp(u: str) -> str:
    return f"(({u})>0)*((({u})<1)*({u})+(({u})>=1))"


def beam_expressions(model: Model, t: str, dt: float) -> tuple[list[str], str, str, str]:
    """The beam over the step whose mid-time is v_<t>: helper variables (the part of the step the
    beam is on, [ta, tb]), its position at that part's midpoint, and the on fraction (exact in
    energy at the first and last step, as in the other engines)."""
    L = model.scene.laser
    p = np.asarray(L.path, float)
    seg = np.diff(p, axis=0)
    dur = np.hypot(seg[:, 0], seg[:, 1]) / L.speed
    t0 = np.r_[0.0, np.cumsum(dur)][:-1]
    t_end, half = fmt(float(dur.sum())), fmt(dt / 2)
    lo, hi = f"(v_{t}-{half})", f"(v_{t}+{half})"
    helpers = [f"variable        ta{t} equal ({lo}>0)*{lo}",  # max(t - dt/2, 0)
               f"variable        tb{t} equal {hi}-({hi}>{t_end})*({hi}-{t_end})",  # min(t + dt/2, t_end)
               f"variable        te{t} equal 0.5*(v_ta{t}+v_tb{t})"]
    bx, by = [fmt(p[0, 0])], [fmt(p[0, 1])]
    for (dx, dy), ts, d in zip(seg, t0, dur):
        u = _clamp(f"(v_te{t}-{fmt(ts)})/{fmt(d)}")
        bx.append(f"{fmt(dx)}*{u}")
        by.append(f"{fmt(dy)}*{u}")
    on = f"(v_tb{t}>v_ta{t})*(v_tb{t}-v_ta{t})/{fmt(dt)}"
    return helpers, "+".join(bx), "+".join(by), on


def laser_expression(model: Model, suffix: str) -> str:
    s = model.scene
    w2 = s.laser.radius**2
    q0 = 2 * s.laser.power / (math.pi * w2)
    dx, dy = f"(f_cx-v_bx{suffix})", f"(f_cy-v_by{suffix})"
    corr = f"(1+8*(f_mxx*{dx}^2+2*f_mxy*{dx}*{dy}+f_myy*{dy}^2)/{fmt(w2 * w2)}-2*(f_mxx+f_myy)/{fmt(w2)})"
    return f"{fmt(s.material.absorptivity * q0)}*f_area*exp(-2*({dx}^2+{dy}^2)/{fmt(w2)})*{corr}*v_on{suffix}"


def deck(model: Model, ts: Timestep) -> tuple[str, list[str]]:
    s = model.scene
    eff = set(s.effects.enabled)
    env = s.environment
    terms: list[tuple[str, str, str]] = []  # (ledger term, rate expression for the source, for the ledger)
    beam = ""
    if "laser" in eff:
        lines = []
        for suffix, t in (("", "tm"), ("p", "tp")):
            helpers, bx, by, on = beam_expressions(model, t, ts.dt)
            lines += helpers + [f"variable        bx{suffix} equal {bx}", f"variable        by{suffix} equal {by}", f"variable        on{suffix} equal {on}"]
        beam = "\n".join(lines)
        terms.append((REGISTRY["laser"].ledger_term, laser_expression(model, ""), laser_expression(model, "p")))
    if "convection" in eff:
        e = f"{fmt(env.convection_coefficient)}*f_area*({fmt(env.chamber_temperature)}-f_Temp)"
        terms.append((REGISTRY["convection"].ledger_term, e, e))
    if "radiation" in eff:
        e = f"{fmt(s.material.emissivity * SIGMA_SB)}*f_area*({fmt(env.chamber_temperature ** 4)}-f_Temp^4)"
        terms.append((REGISTRY["radiation"].ledger_term, e, e))
    if "plate" in eff:
        e = f"f_gplate*({fmt(env.plate_temperature)}-f_Temp)"
        terms.append((REGISTRY["plate"].ledger_term, e, e))
    ledger = [f"variable        r{k} atom {led}\ncompute         r{k} all reduce sum v_r{k}" for k, (_, _, led) in enumerate(terms)]
    if terms:
        ledger.append(f"fix             energy all ave/time 1 {ts.steps_per_output} {ts.steps_per_output} "
                      + " ".join(f"c_r{k}" for k in range(len(terms))) + " ave running")
    plate = "fix             gplate all property/atom gplate scalar yes no no 0" if "plate" in eff else ""
    text = template("liggghts_run.lmp")
    k_contact = model.k_contact if "conduction" in eff else 0.0
    ratio = lens_ratio(model)
    return text.format(
        name=s.name, version=__version__, skin=fmt(0.2 * float(model.bed.radius.min())),
        k_liggghts=fmt(k_contact * ratio), k_contact=f"{k_contact:.6g}", ratio_pairs=f"{ratio:.6g}",
        cp=fmt(s.material.specific_heat), t_initial=fmt(s.bed.temperature), plate=plate, dt=fmt(ts.dt), beam=beam,
        heat_source="+".join(f"({src})" for _, src, _ in terms) or "0", ledger="\n".join(ledger),
        ledger_thermo=" ".join(f"f_energy[{k + 1}]" for k in range(len(terms))) if len(terms) > 1 else ("f_energy" if terms else ""),
        t_sinter=fmt(fusion_temperature(s)), steps_per_output=ts.steps_per_output, steps=ts.steps,
    ), [t for t, _, _ in terms]


def write_inputs(model: Model, folder: Path) -> None:
    b = model.bed
    write_data(folder / "bed.liggghts.data", b.xyz, b.radius, b.density,
               data_box(model.scene.bed.length, model.scene.bed.width, b.xyz, b.radius), style="granular")
    mom = exposure_moments(model)
    g = model.plate_conductance
    out = []
    for i in range(b.n):
        kv = [f"property/atom {k} {mom[k][i]:.12g}" for k in ("area", "cx", "cy", "mxx", "mxy", "myy") if mom["area"][i] > 0]
        if g[i] > 0 and model.scene.effects.plate:
            kv.append(f"property/atom gplate {g[i]:.12g}")
        out += [f"set atom {i + 1} {item}" for item in kv]  # LIGGGHTS' set takes one property at a time
    atomic_write(folder / "exposure.liggghts", "\n".join(out) + "\n")


def parse_thermo(log: str, n_terms: int, every: int) -> list[list[float]]:
    """Thermo rows at multiples of `every` (LIGGGHTS prints a block per 1-step sub-run), last wins."""
    by_step: dict[int, list[float]] = {}
    inside = False
    for line in log.splitlines():
        parts = line.split()
        if parts[:2] == ["Step", "tmax"]:
            inside = True
            continue
        if inside:
            if line.startswith("Loop time"):
                inside = False
                continue
            try:
                row = [float(p) for p in parts]
            except ValueError:
                continue
            if len(row) == 4 + n_terms and int(row[0]) % every == 0:
                by_step[int(row[0])] = row
    return [by_step[k] for k in sorted(by_step)]


def read_frames(path: Path) -> list[tuple[int, np.ndarray]]:
    """(step, rows) per frame of dump.liggghts; rows sorted by id: id type radius x y z T tpeak tpeakt tfused."""
    frames, lines = [], path.read_text().splitlines()
    i = 0
    while i < len(lines):
        if lines[i].startswith("ITEM: TIMESTEP"):
            step = int(lines[i + 1])
            n = int(lines[i + 3])
            data = np.array([ln.split() for ln in lines[i + 9:i + 9 + n]], dtype=float)
            frames.append((step, data[np.argsort(data[:, 0])]))
            i += 9 + n
        else:
            i += 1
    return frames


class LiggghtsEngine:
    """LIGGGHTS runs the whole deck as one subprocess; its segments are read back from its log."""

    name = "liggghts"
    supports = frozenset({"conduction", "laser", "convection", "radiation", "plate"})
    rank, ranks = 0, 1
    balance_tolerance = 1e-3  # its ledger integrates running means of the rates (3e-5 measured)
    checkpoints = False  # LIGGGHTS runs as one subprocess to the end

    def __init__(self, model: Model, ts: Timestep):
        if ts.steps % ts.steps_per_output:
            if model.scene.numerics.output_interval == "auto":
                raise SceneError("numerics.output_interval", f"the liggghts engine needs whole output segments, and with \"auto\" no "
                                                             f"cadence of 2 or more steps divides this run's {ts.steps} steps of "
                                                             f"{ts.dt:.3g} s: give numerics.output_interval as a multiple of the "
                                                             f"step that divides the run, or change numerics.timestep or cooldown")
            raise SceneError("numerics.output_interval", f"the liggghts engine needs the run ({ts.steps} steps) to be a whole "
                                                         f"number of output intervals ({ts.steps_per_output} steps): give "
                                                         f"numerics.output_interval as a whole number of time steps that divides "
                                                         f"the run")
        self.model, self.ts = model, ts
        self._version = "LIGGGHTS"

    @classmethod
    def refuse_scene(cls, scene) -> None:
        surface_absorption_only(cls.name, scene)
        if scene.layers.count > 1:
            raise SceneError("layers.count", f"the {cls.name} engine runs one layer: use --engine lammps or reference for a build")
        if scene.laser.pattern != "path":  # its beam is one polyline of LIGGGHTS variables
            raise SceneError("laser.pattern", f'the {cls.name} engine scans one path (laser.pattern = "path"): use --engine '
                                              "lammps or reference for a hatch")
        for k in ("vtk", "movie"):  # both are drawn from dump.lammpstrj, which LIGGGHTS does not write
            if getattr(scene.output, k):
                raise SceneError(f"output.{k}", f"the {cls.name} engine writes its own dump (dump.liggghts, for OVITO), "
                                                f"not the frames output.{k} is made from: use --engine lammps")

    @classmethod
    def refuse(cls, model: Model) -> None:
        if available() is None:
            raise SceneError("--engine", "LIGGGHTS is not installed (Debian: apt-get install liggghts)")
        if model.initial_temperature is not None:
            raise SceneError("bed.temperature", "the liggghts engine takes a uniform initial temperature")

    def version(self) -> str:
        return self._version

    def barrier(self) -> None:
        pass

    def agree(self, ok: bool) -> bool:
        return ok

    def start(self, folder: Path) -> Segment:
        m, ts = self.model, self.ts
        case = self.folder = Path(folder).resolve()
        text, self.terms = deck(m, ts)
        atomic_write(case / "in.liggghts", text)
        write_inputs(m, case)
        cmd = [BINARY, "-in", "in.liggghts", "-log", "log.liggghts"]
        if shutil.which("stdbuf"):
            cmd = ["stdbuf", "-o0"] + cmd  # MPI_Abort would drop buffered error messages
        env = {**os.environ, "OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1"}
        proc = subprocess.run(cmd, cwd=case, capture_output=True, text=True, env=env)
        atomic_write(case / "stdout.liggghts", proc.stdout + proc.stderr)
        errors = [ln for ln in (proc.stdout + proc.stderr).splitlines() if "ERROR" in ln]
        if proc.returncode != 0 or errors:
            raise RunError(f"LIGGGHTS failed: {errors[0] if errors else proc.stderr.strip()[-300:]}")
        self._version = (proc.stdout.splitlines() or ["LIGGGHTS"])[0].strip()
        rows = parse_thermo((case / "log.liggghts").read_text(), len(self.terms), ts.steps_per_output)
        self.segments = [self._segment(r) for r in rows if r[0] > 0]
        self.frames = read_frames(case / "dump.liggghts")
        self.guard = Guard(m, ts.dt)
        return initial_segment(m)

    def _segment(self, r: list[float]) -> Segment:
        step, tmax, tmean, stored = r[:4]
        energies = {}
        # fix ave/time 1 N N ... ave running: the running mean of the rates over its samples, which are
        # the steps 0..step for N = 1 but 1..step for N > 1 (its first window of N samples ends at step N)
        samples = step + 1 if self.ts.steps_per_output == 1 else step
        for term, avg in zip(self.terms, r[4:]):
            energies[term] = avg * samples * self.ts.dt
        return Segment(time=step * self.ts.dt, energies=energies, stored=stored, t_max=tmax, t_mean=tmean)

    def advance(self, steps: int) -> Segment:
        seg = self.segments.pop(0)
        expected = (round(seg.time / self.ts.dt) // self.ts.steps_per_output) * self.ts.steps_per_output
        if steps != self.ts.steps_per_output or round(seg.time / self.ts.dt) != expected:
            raise RunError("LIGGGHTS' log does not hold the expected output rows")
        return seg

    def finish(self) -> Final:
        files = DumpFiles(self.folder, self.model, self.ts)  # the contract's dump and melt record, converted
        try:
            for step, d in self.frames:
                files.write(step, d[:, 0], d[:, 2], d[:, 3:6], d[:, 6])
        finally:
            files.close()
        last = self.frames[-1][1]
        for step, d in self.frames:  # post hoc: LIGGGHTS cannot call our guard every step
            self.guard.check(d[:, 6], step * self.ts.dt)
        self.guard.check(last[:, 7], self.ts.steps * self.ts.dt)
        return Final(xyz=last[:, 3:6], temperature=last[:, 6], peak=last[:, 7], time_of_peak=last[:, 8],
                     time_fused=fused_times(last[:, 9]))

    def close(self) -> None:
        pass
