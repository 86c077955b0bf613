"""The scene: one TOML file describing one case, validated once into an immutable SI object.

Field names are a contract (shared/DESIGN.md): add fields, never rename.
"""
from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import tomli_w
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from .errors import SceneError
from .materials import PRESETS, preset
from .units import to_si

EFFECT_NAMES = ("conduction", "laser", "convection", "radiation", "plate", "mechanics", "sintering")


def _si(dim: str):
    return BeforeValidator(lambda v: to_si(v, dim))


Length = Annotated[float, _si("length"), Field(gt=0, allow_inf_nan=False)]
Temperature = Annotated[float, _si("temperature"), Field(gt=0, allow_inf_nan=False)]
Time = Annotated[float, _si("time"), Field(ge=0, allow_inf_nan=False)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=False)


class Material(_Model):
    """preset = "none" fills nothing: every property an enabled effect needs must then be given."""

    preset: Literal["PA12", "none"] = "PA12"
    density: Annotated[float, _si("density"), Field(gt=0, allow_inf_nan=False)]
    specific_heat: Annotated[float, _si("specific_heat"), Field(gt=0, allow_inf_nan=False)]
    conductivity: Annotated[float | None, _si("conductivity"), Field(ge=0, allow_inf_nan=False)] = None
    absorptivity: Annotated[float | None, Field(ge=0, le=1, allow_inf_nan=False)] = None
    emissivity: Annotated[float | None, Field(ge=0, le=1, allow_inf_nan=False)] = None
    sintering_temperature: Annotated[float, _si("temperature"), Field(gt=0, allow_inf_nan=False)]
    contact_radius_ratio: Annotated[float | None, Field(gt=0, le=1, allow_inf_nan=False)] = None


class Bed(_Model):
    length: Length = 3.0e-3
    width: Length = 1.0e-3
    thickness: Length = 0.5e-3
    particle_radius: Length = 50e-6
    radius_distribution: Literal["monodisperse", "uniform", "lognormal"] = "monodisperse"
    radius_min: Annotated[float | None, _si("length"), Field(gt=0)] = None
    radius_max: Annotated[float | None, _si("length"), Field(gt=0)] = None
    radius_sigma: Annotated[float, Field(ge=0, le=2)] = 0.0  # std of ln(r), lognormal only
    packing: Literal["poured"] = "poured"
    temperature: Temperature = 446.15
    max_particles: Annotated[int, Field(gt=0)] = 200_000  # guard against a bed that cannot run here

    @model_validator(mode="after")
    def _radii(self) -> "Bed":
        r = self.particle_radius
        if self.radius_distribution == "uniform":
            if self.radius_min is None or self.radius_max is None:
                raise ValueError("radius_min and radius_max are required for a uniform distribution")
        lo = self.radius_min if self.radius_min is not None else r
        hi = self.radius_max if self.radius_max is not None else r
        if self.radius_distribution != "monodisperse" and not lo <= r <= hi:
            raise ValueError("need radius_min <= particle_radius <= radius_max")
        if 2 * max(hi, r) >= min(self.length, self.width, self.thickness):
            raise ValueError("particles are larger than the bed: particle diameter must be below length, width and thickness")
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


Point = tuple[Annotated[float, _si("length"), Field(allow_inf_nan=False)], Annotated[float, _si("length"), Field(allow_inf_nan=False)]]


class Laser(_Model):
    power: Annotated[float, _si("power"), Field(ge=0, allow_inf_nan=False)] = 5.0
    radius: Length = 200e-6
    speed: Annotated[float, _si("speed"), Field(gt=0, allow_inf_nan=False)] = 0.5
    path: list[Point] = Field(default_factory=lambda: [(2.5e-3, 0.5e-3), (0.5e-3, 0.5e-3)], min_length=2)

    @field_validator("path")
    @classmethod
    def _distinct(cls, v: list[tuple[float, float]]):
        if sum(math.dist(a, b) for a, b in zip(v, v[1:])) <= 0:
            raise ValueError("path has zero length")
        return v

    @property
    def path_length(self) -> float:
        return sum(math.dist(a, b) for a, b in zip(self.path, self.path[1:]))

    @property
    def scan_time(self) -> float:
        return self.path_length / self.speed


class Environment(_Model):
    chamber_temperature: Temperature = 446.15
    plate_temperature: Temperature = 446.15
    convection_coefficient: Annotated[float, _si("htc"), Field(ge=0, allow_inf_nan=False)] = 10.0


class Effects(_Model):
    conduction: bool = True
    laser: bool = True
    convection: bool = True
    radiation: bool = True
    plate: bool = True
    mechanics: bool = False
    sintering: bool = False

    @property
    def enabled(self) -> tuple[str, ...]:
        return tuple(n for n in EFFECT_NAMES if getattr(self, n))


class Numerics(_Model):
    timestep: Union[Literal["auto"], Annotated[float, _si("time"), Field(gt=0, allow_inf_nan=False)]] = "auto"
    safety_factor: Annotated[float, Field(gt=0, le=1)] = 0.5
    cooldown: Time = 2e-3
    output_interval: Annotated[float, _si("time"), Field(gt=0, allow_inf_nan=False)] = 1e-4
    max_steps: Annotated[int, Field(gt=0)] = 5_000_000


class Sintering(_Model):
    """Bond formation (seed paper section 2.5): a bond forms between two particles in contact when
    both are at or above material.sintering_temperature, their normal contact force is at most
    critical_force and both speeds are at most critical_speed."""

    critical_force: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 1e-6  # N [A]; pour contacts carry ~1e-8 N
    critical_speed: Annotated[float, _si("speed"), Field(gt=0, allow_inf_nan=False)] = 1e-2  # m/s [A]
    bond_stiffness: Annotated[float | None, Field(gt=0, allow_inf_nan=False)] = None  # N/m; default: the contact kn


class Output(_Model):
    dumps: bool = True  # LAMMPS dump every output interval (OVITO reads it)


class Scene(_Model):
    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")] = "pa12-table1"
    seed: Annotated[int, Field(ge=0, lt=2**31)] = 1
    material: Material
    bed: Bed = Bed()
    laser: Laser = Laser()
    environment: Environment = Environment()
    effects: Effects = Effects()
    numerics: Numerics = Numerics()
    sintering: Sintering = Sintering()
    output: Output = Output()

    @model_validator(mode="after")
    def _path_inside_bed(self) -> "Scene":
        for i, (x, y) in enumerate(self.laser.path):
            if not (0 <= x <= self.bed.length and 0 <= y <= self.bed.width):
                raise SceneError(
                    f"laser.path[{i}]",
                    f"point ({x:g}, {y:g}) m lies outside the bed top (0..{self.bed.length:g}, 0..{self.bed.width:g}) m",
                )
        return self

    @property
    def total_time(self) -> float:
        scan = self.laser.scan_time if self.effects.laser else 0.0
        return scan + self.numerics.cooldown

    def to_dict(self) -> dict[str, Any]:
        return _drop_none(self.model_dump(mode="json"))

    def to_toml(self) -> str:
        return "# resolved scene written by slswf (SI units)\n" + tomli_w.dumps(self.to_dict())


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
    for k, v in preset(name).items():
        mat.setdefault(k, v)


def _check_required(raw: dict[str, Any]) -> None:
    """Each enabled effect's declared fields (effects registry, DESIGN.md principle 2) must be given."""
    from .effects import REGISTRY  # late: the effects module imports this one

    effects = raw.get("effects", {}) or {}
    if not isinstance(effects, dict):
        return  # the validator reports the type error
    for eff, effect in REGISTRY.items():
        if not effects.get(eff, Effects.model_fields[eff].default):
            continue
        for f in effect.requires:
            table, key = f.split(".")
            sect = raw.get(table, {})
            if isinstance(sect, dict) and sect.get(key) is None and key not in _DEFAULTED.get(table, ()):
                raise SceneError(f, f"missing: required by the enabled effect {eff!r} (give a value or disable the effect)")


_DEFAULTED = {"environment": ("convection_coefficient",)}


def _format_validation_error(err: ValidationError) -> SceneError:
    e = err.errors()[0]
    loc = ".".join(str(p) for p in e["loc"] if not (isinstance(p, str) and p.startswith(("function-", "tagged-union"))))
    ctx_err = e.get("ctx", {}).get("error")
    if isinstance(ctx_err, SceneError):
        return ctx_err
    msg = e["msg"]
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


def from_dict(raw: dict[str, Any], overrides: list[str] | None = None) -> Scene:
    raw = apply_overrides(raw, overrides or [])
    _fill_material(raw)
    _check_required(raw)
    try:
        return Scene.model_validate(raw)
    except ValidationError as err:
        raise _format_validation_error(err) from None
    except SceneError:
        raise


def builtin_scene_path() -> Path:
    from .datafiles import folder

    return folder("examples") / "pa12_table1.toml"


def load(path: str | Path | None = None, overrides: list[str] | None = None) -> Scene:
    """Read a scene TOML (None = the built-in seed-paper Table 1 scene)."""
    p = Path(path) if path is not None else builtin_scene_path()
    try:
        text = p.read_text()
    except OSError as e:
        raise SceneError("scene", f"cannot read {p}: {e.strerror}") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SceneError("scene", f"{p} is not valid TOML: {e}") from None
    return from_dict(raw, overrides)
