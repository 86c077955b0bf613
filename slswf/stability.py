"""Time-step limits: every enabled effect states its own; `timestep = "auto"` takes the minimum
times the safety factor; an explicit step above a limit is refused (LAMMPS checks none of this).
The combined thermal limit sums the linearised conductances the effects declare."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .core.errors import SceneError, StabilityError
from .effects import Limit, LimitContext, enabled
from .model import Model
from .scene import Scene


def min_capacity(model: Model) -> np.ndarray:
    return model.min_capacity


def base_temperatures(model: Model) -> list[float]:
    """The initial temperatures and every temperature an effect holds particles against."""
    temps = [float(model.t_initial.min()), float(model.t_initial.max())]
    for e in model.effects:
        temps.extend(e.boundary_temperatures(model.scene))
    return temps


def adiabatic_rise_bound(model: Model) -> float:
    """Largest single-particle rise the heat sources can cause with no losses (their max_rise)."""
    return sum(e.max_rise(model) for e in model.effects)


def temperature_bounds(model: Model) -> tuple[float, float]:
    """Numerically impossible outside [low, high]: the maximum principle below, and above, all the
    energy the sources can deliver put into the smallest particle."""
    temps = base_temperatures(model)
    energy = sum(e.max_energy(model.scene) for e in model.effects)
    return min(temps), max(temps) + energy / float(min_capacity(model).min())


def linearisation_temperature(model: Model) -> float:
    return max(base_temperatures(model)) + adiabatic_rise_bound(model)


@dataclass(frozen=True)
class Timestep:
    dt: float
    steps_per_output: int
    steps: int  # the run ends at its stated time: the last segment may be shorter than the others
    limits: tuple[Limit, ...]
    binding: Limit | None
    outputs_per_dump: int = 1  # a full dump frame every this many outputs (output.dump_interval)
    dumps: bool = True  # output.dumps: full frames at all

    @property
    def output_interval(self) -> float:
        return self.dt * self.steps_per_output

    @property
    def steps_per_dump(self) -> int:
        return self.steps_per_output * self.outputs_per_dump

    def segments(self) -> list[int]:
        """Steps of each run segment (one output each)."""
        full, rest = divmod(self.steps, self.steps_per_output)
        return [self.steps_per_output] * full + ([rest] if rest else [])


def context(model: Model) -> LimitContext:
    return LimitContext(t_high=linearisation_temperature(model), capacity=min_capacity(model))


def limits(model: Model) -> list[Limit]:
    ctx = context(model)
    out: list[Limit] = []
    names: list[str] = []
    g = np.zeros(model.bed.n)
    for e in model.effects:
        out.extend(e.limits(model, ctx))
        c = e.conductance(model, ctx)
        if c is not None:
            names.append(e.name)
            g = g + c
    if len(names) > 1:
        out.extend(_combined(names, ctx.capacity, g))
    return out


def _combined(names: list[str], capacity: np.ndarray, g: np.ndarray) -> list[Limit]:
    on = g > 0
    if not on.any():
        return []
    return [Limit("+".join(names), float(np.min(capacity[on] / g[on])), "min_i m_i c_p / sum of all its conductances")]


def _refuse_above(dt: float, lims: list[Limit]) -> None:
    for lim in sorted(lims, key=lambda l: l.dt_max):  # name the tightest limit exceeded
        if dt > lim.dt_max * (1 + 1e-9):
            raise StabilityError(
                "numerics.timestep",
                f"{dt:.3g} s is above the stable limit of effect '{lim.effect}': {lim.dt_max:.3g} s "
                f"({lim.reason}); use a smaller step or timestep = \"auto\"",
            )


def check_scene(scene: Scene) -> None:
    """Refuse what the scene alone shows wrong, before a bed is made: an explicit step above a
    limit the scene fixes (the beam's), a dump interval that is not whole outputs."""
    interval = scene.numerics.output_interval
    dump = scene.output.dump_interval
    if dump != "auto" and interval != "auto":  # with an "auto" interval slswf takes the nearest multiple
        k = round(float(dump) / interval)
        if k < 1 or abs(k * interval - float(dump)) > 1e-6 * float(dump):
            raise SceneError("output.dump_interval", f"{float(dump)!r} s is not a whole number of output intervals "
                                                     f"(numerics.output_interval = {interval!r} s): use a multiple of it, or \"auto\"")
    if scene.numerics.timestep == "auto":
        return
    lims = [l for e in enabled(scene) for l in e.scene_limits(scene)]
    _refuse_above(float(scene.numerics.timestep), lims)


OUTPUTS_PER_RUN = 100  # numerics.output_interval = "auto": about this many outputs per run ...
MIN_STEPS_PER_OUTPUT = 2  # ... never one every step unless a scene asks (an output costs far more than a step) ...
AUTO_SEGMENT_WALL_S = 30.0  # ... and no segment longer than this by the cost estimate: checkpoints and signals act between segments
# the cost estimate (measured on the 2-core development machine, README "What accuracy costs"):
# per step LAMMPS plus slswf's callback, per output the segment set-up, melt record, ledger and a
# full dump frame (an upper bound where output.dump_interval spaces the frames out)
STEP_WALL_S = (0.3e-3, 0.55e-6)  # s: fixed, per particle
OUTPUT_WALL_S = (2.5e-3, 1.0e-6)


def estimated_wall(steps: int, outputs: int, particles: int) -> float:
    """Wall seconds on one core the cost model expects of a run."""
    return steps * (STEP_WALL_S[0] + STEP_WALL_S[1] * particles) + outputs * (OUTPUT_WALL_S[0] + OUTPUT_WALL_S[1] * particles)


def auto_steps_per_output(total_time: float, dt: float, particles: int = 0) -> int:
    """Steps per output for output_interval = "auto": a run's steps / OUTPUTS_PER_RUN, at least
    MIN_STEPS_PER_OUTPUT, at most what AUTO_SEGMENT_WALL_S takes; of the cadences from half that
    up to it, the largest that divides the run (so that engines that need whole segments, LIGGGHTS,
    can run it), else that cadence (the last segment is then shorter)."""
    steps = max(1, math.ceil(total_time / dt - 1e-9))
    cap = max(MIN_STEPS_PER_OUTPUT, int(AUTO_SEGMENT_WALL_S // (STEP_WALL_S[0] + STEP_WALL_S[1] * particles)))
    k = max(MIN_STEPS_PER_OUTPUT, min(math.ceil(steps / OUTPUTS_PER_RUN), cap))
    for d in range(k, max(MIN_STEPS_PER_OUTPUT, k // 2) - 1, -1):
        if steps % d == 0:
            return d
    return k


DUMP_ATOM_FRAMES = 2_000_000  # output.dump_interval = "auto": at most this many particle-frames (~100 bytes each)


def dump_frames(steps: int, steps_per_dump: int) -> int:
    """Full frames a run writes: every steps_per_dump steps from the first, and the last state."""
    return steps // steps_per_dump + 1 + (1 if steps % steps_per_dump else 0)


def outputs_per_dump(scene: Scene, dt: float, steps: int, steps_per_output: int, particles: int) -> int:
    """Outputs between full dump frames. "auto": 1 while every output's frame fits in
    DUMP_ATOM_FRAMES particle-frames (first and last frames counted), else the fewest that fit
    (the first and last frames are written whatever the budget). Seconds: the nearest whole number
    of output intervals (check_scene refuses one that is not, where the interval is explicit)."""
    interval = scene.output.dump_interval
    outputs = math.ceil(steps / steps_per_output)
    if interval == "auto":
        k = max(1, math.ceil((outputs + 1) * particles / DUMP_ATOM_FRAMES))
        while k < outputs and dump_frames(steps, k * steps_per_output) * particles > DUMP_ATOM_FRAMES:
            k += 1
        return min(k, max(1, outputs))
    return max(1, round(float(interval) / (dt * steps_per_output)))


def choose(model: Model) -> Timestep:
    """The time step: the scene's (refused above any limit), or safety_factor x the smallest limit;
    with an explicit output interval an auto step is shortened so that it divides the interval."""
    s = model.scene
    lims = limits(model)
    binding = min(lims, key=lambda l: l.dt_max) if lims else None
    interval = s.numerics.output_interval  # case.prepare ran check_scene (a dump_interval of whole outputs)
    dt0 = math.nan
    if s.numerics.timestep == "auto":
        # the step when no effect limits it (a run of no length still takes one step)
        free = interval if interval != "auto" else (s.total_time / OUTPUTS_PER_RUN if s.total_time > 0 else 1e-4)
        dt0 = s.numerics.safety_factor * binding.dt_max if binding else free
        if interval == "auto":
            dt = dt0
            n_out = auto_steps_per_output(s.total_time, dt, model.bed.n)
        else:
            n_out = max(1, math.ceil(interval / dt0 * (1 - 1e-12)))
            dt = interval / n_out
    else:
        dt = float(s.numerics.timestep)
        _refuse_above(dt, lims)
        n_out = auto_steps_per_output(s.total_time, dt, model.bed.n) if interval == "auto" else max(1, round(interval / dt))
    steps = max(1, math.ceil(s.total_time / dt - 1e-9))
    n_out = min(n_out, steps)  # an interval longer than the run: one output, at its end
    if steps > s.numerics.max_steps:
        if s.numerics.timestep != "auto":
            why = "the step is numerics.timestep"
        elif interval != "auto" and (binding is None or interval < dt0):
            why = f"the step is numerics.output_interval, shorter than the stable step" + (f" {dt0:.3g} s" if binding else "")
        else:
            why = f"the step is set by effect '{binding.effect}': {binding.reason}"
        count = f"{steps}" if steps < 10**12 else f"{float(steps):.3g}"
        raise SceneError("numerics.max_steps", f"the run ({s.total_time:.3g} s) needs {count} steps of {dt:.3g} s ({why}), "
                                               f"above the limit {s.numerics.max_steps}; raise it, or change what sets the step")
    return Timestep(dt=dt, steps_per_output=n_out, steps=steps, limits=tuple(lims), binding=binding,
                    outputs_per_dump=outputs_per_dump(s, dt, steps, n_out, model.bed.n), dumps=s.output.dumps)


def table(ts: Timestep) -> str:
    rows = [f"{'effect':<40} {'dt limit (s)':>12}  reason"]
    for l in sorted(ts.limits, key=lambda l: l.dt_max):
        rows.append(f"{l.effect:<40} {l.dt_max:>12.4g}  {l.reason}")
    dumps = f", dump every {ts.steps_per_dump}" if ts.outputs_per_dump > 1 and ts.dumps else ""
    rows.append(f"{'chosen time step':<40} {ts.dt:>12.4g}  {ts.steps} steps, output every {ts.steps_per_output}{dumps}")
    return "\n".join(rows)
