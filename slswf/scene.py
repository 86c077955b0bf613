"""The scene: one TOML file describing one case, validated once into an immutable SI object.

The tables are built from declarations (slswf/core/fields.py): the core fields below and the
fields and tables each effect declares in its module (slswf/effects/). Field names are a contract
(README "Scene format"): add fields, never rename.
"""
from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal, Optional, Union, get_args, get_origin

import tomli_w
from pydantic import (BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, ValidationInfo, create_model, field_validator,
                      model_validator)

from .core.datafiles import folder
from .core.errors import SceneError
from .core.fields import Spec
from .core.scan import hatch_vectors, polyline_length
from .core.units import to_si
from .effects import REGISTRY, Effect
from .materials import MATERIAL, PRESETS


def _si(dim: str):
    return BeforeValidator(lambda v: to_si(v, dim))


Length = Annotated[float, _si("length"), Field(gt=0, allow_inf_nan=False)]
Temperature = Annotated[float, _si("temperature"), Field(gt=0, allow_inf_nan=False)]
Time = Annotated[float, _si("time"), Field(ge=0, allow_inf_nan=False)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=False)

    @field_validator("*", mode="before")
    @classmethod
    def _no_coercion(cls, v: Any, info: ValidationInfo) -> Any:
        """true is not a number, "yes" is not true: no coercion between booleans, numbers and text
        (unit strings are converted to numbers by the field's own validator, after this)."""
        annotation = cls.model_fields[info.field_name].annotation
        wants_bool = annotation is bool
        if wants_bool and not isinstance(v, bool):
            raise ValueError(f"must be true or false (got {v!r})")
        if not wants_bool and isinstance(v, bool):
            if get_origin(annotation) is Literal:  # a choice of words: name them
                raise ValueError(f"must be one of {', '.join(repr(c) for c in get_args(annotation))}, not {str(v).lower()}")
            raise ValueError(f"must be a number or text, not {str(v).lower()}")
        return v


class MaterialBase(_Model):
    """preset = "none" fills nothing: every property an enabled effect needs must then be given."""

    preset: Literal[PRESETS + ("none",)] = "PA12"  # type: ignore[valid-type]


MIN_RADIUS = 1e-7  # m: the smallest particle radius slswf takes
MIN_LOGNORMAL_SHARE = 1e-3  # the least share of a lognormal distribution its truncation may keep


def _lognormal_share(median: float, sigma: float, lo: float, hi: float) -> float:
    """The share of a lognormal distribution (median, sigma of ln r) within [lo, hi]."""
    if sigma == 0:
        return 1.0 if lo <= median <= hi else 0.0
    z = [math.log(v / median) / (sigma * math.sqrt(2.0)) for v in (lo, hi)]
    return 0.5 * (math.erf(z[1]) - math.erf(z[0]))


class BedBase(_Model):
    length: Length = 3.0e-3
    width: Length = 1.0e-3
    thickness: Length = 0.5e-3
    particle_radius: Length = 50e-6
    radius_distribution: Literal["monodisperse", "uniform", "lognormal"] = "monodisperse"
    radius_min: Annotated[float | None, _si("length"), Field(gt=0)] = None
    radius_max: Annotated[float | None, _si("length"), Field(gt=0)] = None
    radius_sigma: Annotated[float, Field(ge=0, le=2)] = 0.0  # std of ln(r), lognormal only
    # deposited: dropped and rolled into a packing, then settled in LAMMPS (seconds; the default);
    # poured: a loose lattice falls and settles in LAMMPS (slow: minutes at 1e4 particles)
    packing: Literal["poured", "deposited"] = "deposited"
    temperature: Temperature = 446.15
    max_particles: Annotated[int, Field(gt=0)] = 200_000  # guard against a bed that cannot run here

    @model_validator(mode="after")
    def _radii(self) -> "BedBase":
        r = self.particle_radius
        if self.radius_distribution == "uniform":
            for f in ("radius_min", "radius_max"):
                if getattr(self, f) is None:
                    raise SceneError(f"bed.{f}", "missing: required for a uniform distribution")
        if self.radius_distribution != "monodisperse":
            if not self.r_min <= r <= self.r_max:
                raise SceneError("bed.particle_radius", f"need radius_min <= particle_radius <= radius_max ({self.r_min:g} <= {r:g} <= {self.r_max:g})")
            if not self.r_min < self.r_max:
                raise SceneError("bed.radius_max", f"must exceed radius_min for a {self.radius_distribution} distribution (or use monodisperse)")
        # DEM of cohesionless powder: below a tenth of a micrometre it is not a model of anything (and r^3 underflows)
        if self.r_min < MIN_RADIUS:
            field = "bed.particle_radius" if self.radius_distribution == "monodisperse" else "bed.radius_min"
            raise SceneError(field, f"{self.r_min:g} m is below {MIN_RADIUS:g} m: slswf's contact and heat laws are for "
                                    "cohesionless powder of micrometre particles and larger")
        if self.radius_distribution == "lognormal":
            inside = _lognormal_share(r, self.radius_sigma, self.r_min, self.r_max)
            if inside < MIN_LOGNORMAL_SHARE:
                raise SceneError("bed.radius_sigma", f"only {inside:.2g} of the lognormal distribution (median {r:g} m, sigma "
                                                     f"{self.radius_sigma:g}) lies within radius_min..radius_max; widen the range "
                                                     "or lower radius_sigma")
        # the pour starts from a lattice of spacing 2.2 r_max: at least one site across the bed
        if 2.2 * self.r_max > min(self.length, self.width) or 2 * self.r_max >= self.thickness:
            raise SceneError("bed.particle_radius", f"particles (largest radius {self.r_max:g} m) are larger than the bed: 2.2 x the "
                                                    "largest radius must fit in length and width, its diameter in the thickness")
        return self

    @property
    def r_min(self) -> float:
        if self.radius_distribution == "monodisperse":
            return self.particle_radius
        return self.radius_min if self.radius_min is not None else self.particle_radius / 3

    @property
    def r_max(self) -> float:
        if self.radius_distribution == "monodisperse":
            return self.particle_radius
        return self.radius_max if self.radius_max is not None else self.particle_radius * 3


MAX_SCAN_TIME = 3600.0  # s: a scan of one layer lasts seconds, not hours
Point = tuple[Annotated[float, _si("length"), Field(allow_inf_nan=False)], Annotated[float, _si("length"), Field(allow_inf_nan=False)]]


MAX_TRACKS = 10_000  # hatch lines of one layer: a finer hatch is a unit mistake


class LaserBase(_Model):
    power: Annotated[float, _si("power"), Field(ge=0, allow_inf_nan=False)] = 5.0
    radius: Length = 200e-6
    speed: Annotated[float, _si("speed"), Field(gt=0, allow_inf_nan=False)] = 0.5
    # path: one polyline scanned with the beam on (seed paper eq. 11); hatch: parallel lines over
    # hatch_region, hatch_spacing apart at hatch_angle, with the beam off for jump_time between them
    # (a hatch does not use path: the built-in scene's path may stay in a scene that hatches)
    pattern: Literal["path", "hatch"] = "path"
    path: list[Point] = Field(default_factory=lambda: [(2.5e-3, 0.5e-3), (0.5e-3, 0.5e-3)], min_length=2)
    hatch_region: Optional[list[Point]] = Field(None, min_length=2, max_length=2)
    hatch_spacing: Annotated[float | None, _si("length"), Field(gt=0, allow_inf_nan=False)] = None
    hatch_angle: Annotated[float, Field(ge=-360, le=360, allow_inf_nan=False)] = 0.0  # degrees from the x axis
    strategy: Literal["serpentine", "raster"] = "serpentine"
    jump_time: Time = 0.0

    @field_validator("path")
    @classmethod
    def _distinct(cls, v: list[tuple[float, float]]):
        if sum(math.dist(a, b) for a, b in zip(v, v[1:])) <= 0:
            raise ValueError("path has zero length")
        return v

    @model_validator(mode="after")
    def _scan(self) -> "LaserBase":
        hatch_only = ("hatch_region", "hatch_spacing", "hatch_angle", "strategy", "jump_time")
        if self.pattern == "path":
            for k in hatch_only:  # the resolved scene of a path keeps their defaults
                if getattr(self, k) != type(self).model_fields[k].default:
                    raise SceneError(f"laser.{k}", 'is used only with laser.pattern = "hatch"')
        else:
            for k in ("hatch_region", "hatch_spacing"):
                if getattr(self, k) is None:
                    raise SceneError(f"laser.{k}", 'missing: required by laser.pattern = "hatch"')
            (xa, ya), (xb, yb) = self.hatch_region
            width = abs(xb - xa) + abs(yb - ya)
            if width / self.hatch_spacing > MAX_TRACKS:
                raise SceneError("laser.hatch_spacing", f"{self.hatch_spacing:g} m over a {width:g} m region makes more than "
                                                        f"{MAX_TRACKS} hatch lines: is it in metres?")
            if not self.tracks:
                raise SceneError("laser.hatch_region", f"no hatch line at {self.hatch_angle:g} degrees crosses it: give it "
                                                       "an extent across the lines")
        if not self.scan_time <= MAX_SCAN_TIME:
            jumps = self.scan_time - self.on_time
            if jumps > self.on_time:
                raise SceneError("laser.jump_time", f"{self.jump_time:g} s between {len(self.tracks)} hatch lines makes a scan of "
                                                    f"{self.scan_time:g} s, more than {MAX_SCAN_TIME:g} s: is the jump time in s?")
            raise SceneError("laser.speed", f"{self.speed:g} m/s scans the {self.path_length:g} m path in {self.scan_time:g} s, "
                                            f"more than {MAX_SCAN_TIME:g} s: is the speed in m/s?")
        return self

    @property
    def tracks(self) -> list[list[tuple[float, float]]]:
        """The polylines scanned with the beam on, in order (slswf/core/scan.py)."""
        if self.pattern == "path":
            return [list(self.path)]
        return hatch_vectors(self.hatch_region, self.hatch_spacing, self.hatch_angle, self.strategy)

    @property
    def path_length(self) -> float:
        """Length scanned with the beam on (m)."""
        return sum(polyline_length(t) for t in self.tracks)

    @property
    def on_time(self) -> float:
        """Time the beam is on (s)."""
        return self.path_length / self.speed

    @property
    def scan_time(self) -> float:
        """From the start of the first track to the end of the last, jumps included (s)."""
        return self.on_time + (len(self.tracks) - 1) * (self.jump_time if self.pattern == "hatch" else 0.0)


class EnvironmentBase(_Model):
    chamber_temperature: Temperature = 446.15


class EffectsBase(_Model):
    @property
    def enabled(self) -> tuple[str, ...]:
        return tuple(n for n in REGISTRY if getattr(self, n))


def _timestep(v: Any) -> Any:
    if v == "auto":
        return v
    try:
        t = to_si(v, "time")
    except ValueError:
        t = None
    if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) or t <= 0:
        raise ValueError(f'must be "auto" or a positive time in seconds (got {v!r})')
    return float(t)


class NumericsBase(_Model):
    timestep: Annotated[Union[Literal["auto"], float], BeforeValidator(_timestep)] = "auto"
    safety_factor: Annotated[float, Field(gt=0, le=1)] = 0.5
    cooldown: Time = 2e-3
    # s between outputs (timeseries and ledger rows, the melt record; full dump frames every
    # output.dump_interval); "auto": OUTPUTS_PER_RUN per run, at
    # least 2 steps apart, and the time step is then the stable one itself (no rounding to the interval)
    output_interval: Annotated[Union[Literal["auto"], float], BeforeValidator(_timestep)] = "auto"
    max_steps: Annotated[int, Field(gt=0)] = 5_000_000
    # a hard bound: above it no polymer (nor its decomposition products) stays condensed and the
    # model's laws mean nothing; a run that gets there fails (the degradation temperature warns far below)
    max_temperature: Temperature = 4000.0
    # seconds of wall time between checkpoints (0: after every output; none: only when a signal
    # asks, SIGUSR1 or SIGTERM); a rerun of a stopped case continues from its last checkpoint
    checkpoint_interval: Optional[Time] = None
    # on a frozen bed, who conducts heat over the fixed contacts and to the plate: "slswf" (the
    # per-step callback, one sparse product over the bed's contact list; LAMMPS computes no contact
    # forces) or "lammps" (pair granular and fix wall/gran, as on a moving bed: the cross-check)
    frozen_contacts: Literal["slswf", "lammps"] = "slswf"


class LayersBase(_Model):
    """A build of several layers: after each layer's scan and `interlayer_time` of cooling, a blade
    spreads a new layer of powder `thickness` thick over it (the platform drops by `thickness`; the
    blade's lower edge passes that far above the level the previous layer was struck to), and the
    new layer is scanned with the same scan. One layer (count = 1) is the single-layer case of before."""

    count: Annotated[int, Field(ge=1, le=50)] = 1
    thickness: Length = 150e-6
    interlayer_time: Time = 0.01  # s of cooling between a layer's scan and the next (machines: 5-15 s)
    recoat: Literal["blade"] = "blade"
    # m/s; machines spread at 0.05-0.3 m/s. Without cohesion or gas drag, a faster blade throws the
    # cohesionless model powder up (a particle hit at v rises about v^2/(2 g))
    recoater_speed: Annotated[float, _si("speed"), Field(gt=0, le=1, allow_inf_nan=False)] = 0.05


class OutputBase(_Model):
    dumps: bool = True  # LAMMPS dump of every particle (OVITO reads it), every dump_interval
    # s between full dump frames, a whole number of output intervals; "auto": every output while the
    # frames hold at most stability.DUMP_ATOM_FRAMES particle-frames (~200 MB of text), else every
    # k-th. The particles at or above the melt-pool threshold go to melt.lammpstrj at every output
    # either way: timeseries.csv needs only that record.
    dump_interval: Annotated[Union[Literal["auto"], float], BeforeValidator(_timestep)] = "auto"
    vtk: bool = False  # the dump frames also as a VTK series, vtk/particles.pvd (ParaView)
    movie: bool = False  # figures/temperature_field.gif: the field from above at every dump frame
    figures: bool = True  # the case's PNG figures (a sweep draws its own comparison figures either way)

    @model_validator(mode="after")
    def _frames_for(self) -> "OutputBase":
        for k in ("vtk", "movie"):
            if getattr(self, k) and not self.dumps:
                raise SceneError(f"output.{k}", "is made from the dump frames: set output.dumps = true as well")
        return self


class SceneBase(_Model):
    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")] = "pa12-table1"
    seed: Annotated[int, Field(ge=0, lt=2**31)] = 1

    @model_validator(mode="after")
    def _path_inside_bed(self) -> "SceneBase":
        points = self.laser.path if self.laser.pattern == "path" else self.laser.hatch_region
        key = "path" if self.laser.pattern == "path" else "hatch_region"
        for i, (x, y) in enumerate(points):
            if not (0 <= x <= self.bed.length and 0 <= y <= self.bed.width):
                raise SceneError(
                    f"laser.{key}[{i}]",
                    f"point ({x:g}, {y:g}) m lies outside the bed top (0..{self.bed.length:g}, 0..{self.bed.width:g}) m",
                )
        return self

    @model_validator(mode="after")
    def _layers(self) -> "SceneBase":
        if self.layers.count == 1:
            return self
        for k in ("mechanics", "sintering"):  # each layer is heated on a frozen bed; bonds are not carried
            if getattr(self.effects, k):
                raise SceneError(f"effects.{k}", f"is not available with layers.count > 1 (layers are heated on frozen beds): "
                                                 f"set effects.{k} = false or layers.count = 1")
        if self.layers.thickness < 2 * self.bed.r_max:
            raise SceneError("layers.thickness", f"{self.layers.thickness:g} m is less than the largest particle's diameter "
                                                 f"{2 * self.bed.r_max:g} m: no particle passes under the blade")
        return self

    @property
    def total_time(self) -> float:
        """The longest time an enabled effect drives the run (the scan), then the cool-down."""
        active = max((REGISTRY[n].active_time(self) for n in self.effects.enabled), default=0.0)
        return active + self.numerics.cooldown

    def to_dict(self) -> dict[str, Any]:
        return _drop_none(self.model_dump(mode="json"))

    def to_toml(self) -> str:
        return "# resolved scene written by slswf (SI units)\n" + tomli_w.dumps(self.to_dict())


# -- the tables, assembled from the core declarations and the effects' ------------------------

def _effect_fields() -> dict[str, dict[str, tuple[Spec, str]]]:
    """table -> field -> (declaration, first effect declaring it). Two effects may declare the same
    field only with the same declaration (e.g. conduction and plate: material.conductivity)."""
    out: dict[str, dict[str, tuple[Spec, str]]] = {}
    for e in REGISTRY.values():
        for dotted, spec in e.fields.items():
            table, key = dotted.split(".")
            have = out.setdefault(table, {}).get(key)
            if have is not None and have[0] is not spec:
                raise TypeError(f"{dotted} is declared differently by effects {have[1]!r} and {e.name!r}")
            out[table].setdefault(key, (spec, e.name))
    return out


def _table(name: str, base: type[_Model], specs: dict[str, Spec]) -> type[_Model]:
    return create_model(name, __base__=base, **{k: s.annotation() for k, s in specs.items()})


def _assemble() -> tuple[type[SceneBase], dict[str, dict[str, Spec]]]:
    contributed = {t: {k: s for k, (s, _) in f.items()} for t, f in _effect_fields().items()}
    core = {"material": MaterialBase, "bed": BedBase, "laser": LaserBase, "environment": EnvironmentBase,
            "numerics": NumericsBase, "layers": LayersBase, "output": OutputBase}
    unknown = set(contributed) - set(core)
    if unknown:
        raise TypeError(f"effects declare fields of unknown tables {sorted(unknown)}; a table of its own goes in Effect.tables")
    specs = {"material": {**MATERIAL, **contributed.get("material", {})}}
    specs.update({t: contributed.get(t, {}) for t in core if t != "material"})
    tables = {t: _table(t.capitalize(), core[t], specs[t]) for t in core}
    effects = create_model("Effects", __base__=EffectsBase, **{n: (bool, e.default) for n, e in REGISTRY.items()})
    owned: dict[str, type[_Model]] = {}
    for e in REGISTRY.values():
        for t, fields in e.tables.items():
            if t in core or t in owned:
                raise TypeError(f"effect {e.name!r} declares table [{t}], which exists already")
            owned[t] = _table(t.capitalize(), _Model, dict(fields))
            specs[t] = dict(fields)

    def default(model):  # a table of defaults; material has required fields and is filled by its preset
        return model()

    fields: dict[str, Any] = {"material": (tables["material"], ...)}
    for t in ("bed", "laser", "environment"):
        fields[t] = (tables[t], default(tables[t]))
    fields["effects"] = (effects, effects())
    fields["numerics"] = (tables["numerics"], default(tables["numerics"]))
    fields["layers"] = (tables["layers"], default(tables["layers"]))
    for t, model in owned.items():
        fields[t] = (model, default(model))
    fields["output"] = (tables["output"], default(tables["output"]))
    return create_model("Scene", __base__=SceneBase, **fields), specs


Scene, SPECS = _assemble()  # SPECS: table -> field -> declaration, for docs and `slswf check`


def _drop_none(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _drop_none(v) for k, v in d.items() if v is not None}
    if isinstance(d, list):
        return [_drop_none(v) for v in d]
    return d


def _fill_material(raw: dict[str, Any]) -> None:
    mat = raw.setdefault("material", {})
    if not isinstance(mat, dict):
        raise SceneError("material", "must be a table")
    name = mat.get("preset", "PA12")
    if name == "none":
        return
    if name not in PRESETS:
        raise SceneError("material.preset", f"unknown preset {name!r} (known: {', '.join(PRESETS)}, none)")
    for k, spec in SPECS["material"].items():
        if name in spec.presets:
            mat.setdefault(k, spec.presets[name].value)


def _check_required(scene: SceneBase) -> None:
    """Each enabled effect's required fields must have a value, and its own checks must pass."""
    storing = [n for n in scene.effects.enabled if type(REGISTRY[n]).storage is not Effect.storage]
    if len(storing) > 1:
        raise SceneError(f"effects.{storing[1]}", f"effects {', '.join(storing)} each model how heat is stored: enable one")
    for name in scene.effects.enabled:
        for f in REGISTRY[name].requires:
            table, key = f.split(".")
            if getattr(getattr(scene, table), key) is None:
                raise SceneError(f, f"missing: required by the enabled effect {name!r} (give a value or disable the effect)")
        REGISTRY[name].check(scene)


def _format_validation_error(err: ValidationError) -> SceneError:
    e = err.errors()[0]
    loc = ".".join(str(p) for p in e["loc"] if not (isinstance(p, str) and p.startswith(("function-", "tagged-union"))))
    ctx_err = e.get("ctx", {}).get("error")
    if isinstance(ctx_err, SceneError):
        return ctx_err
    msg = e["msg"]
    if e["type"] == "value_error":  # our own validators' messages, which name the value already
        return SceneError(loc or "scene", msg.removeprefix("Value error, "))
    if e["type"] == "extra_forbidden":
        known = _known_fields(e["loc"][:-1])
        msg = "unknown field" + (f" (known: {', '.join(known)})" if known else "")
    elif "input" in e and e["type"] != "missing" and not isinstance(e["input"], (dict, list)):
        msg += f" (got {e['input']!r})"
    return SceneError(loc or "scene", msg)


def _known_fields(loc: tuple) -> list[str]:
    model: Any = Scene
    for p in loc:
        f = model.model_fields.get(p) if hasattr(model, "model_fields") else None
        if f is None or not isinstance(f.annotation, type) or not issubclass(f.annotation, BaseModel):
            return list(model.model_fields) if hasattr(model, "model_fields") else []
        model = f.annotation
    return list(model.model_fields)


def parse_override(item: str) -> tuple[list[str], Any]:
    """'laser.power=4' -> (['laser', 'power'], 4). Values are read as TOML, else as strings."""
    if "=" not in item:
        raise SceneError(item, "an override must look like key.path=value")
    key, value = item.split("=", 1)
    path = [p for p in key.strip().split(".")]
    if not all(path):
        raise SceneError(key, "empty key in override")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()
    return path, parsed


def apply_overrides(raw: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    raw = copy.deepcopy(raw)
    for item in overrides:
        path, value = parse_override(item)
        node = raw
        for p in path[:-1]:
            nxt = node.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise SceneError(".".join(path), f"{p} is not a table")
            node = nxt
        node[path[-1]] = value
    return raw


def from_dict(raw: dict[str, Any], overrides: list[str] | None = None) -> SceneBase:
    raw = apply_overrides(raw, overrides or [])
    _fill_material(raw)
    try:
        scene = Scene.model_validate(raw)
    except ValidationError as err:
        raise _format_validation_error(err) from None
    _check_required(scene)
    return scene


MAX_SCENE_BYTES = 1_000_000  # a scene is a short text; /dev/zero is not


def builtin_scene_path() -> Path:
    return folder("examples") / "pa12_table1.toml"


def read(path: str | Path | None = None) -> dict[str, Any]:
    """A scene file's tables as read, before defaults and validation (None = the built-in scene)."""
    p = Path(path) if path is not None else builtin_scene_path()
    try:
        with open(p, "rb") as f:
            data = f.read(MAX_SCENE_BYTES + 1)
    except OSError as e:
        raise SceneError("scene", f"cannot read {p}: {e.strerror}") from None
    if len(data) > MAX_SCENE_BYTES:
        raise SceneError("scene", f"{p} is larger than {MAX_SCENE_BYTES // 1000} kB: not a scene file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise SceneError("scene", f"{p} is not UTF-8 text: not a scene file") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SceneError("scene", f"{p} is not valid TOML: {e}") from None


def load(path: str | Path | None = None, overrides: list[str] | None = None) -> SceneBase:
    """Read a scene TOML (None = the built-in seed-paper Table 1 scene)."""
    return from_dict(read(path), overrides)


def set_values(raw: dict[str, Any], values: dict[str, Any]) -> dict[str, Any]:
    """{"laser.power": 4, "laser.radius": "150 um"} set into a copy of raw tables; numpy scalars
    become Python numbers (the scene's types are strict)."""
    raw = copy.deepcopy(raw)
    for key, value in values.items():
        path = str(key).split(".")
        if not all(path):
            raise SceneError(str(key), "empty key in override")
        node = raw
        for p in path[:-1]:
            nxt = node.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise SceneError(str(key), f"{p} is not a table")
            node = nxt
        node[path[-1]] = plain(value)
    return raw


def plain(value: Any) -> Any:
    """numpy scalars and arrays as Python numbers and lists (the scene's types are strict)."""
    if hasattr(value, "dtype") and hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    return value
