"""Engines run a case and write the same case folder (shared/DESIGN.md principle 4)."""
from __future__ import annotations

from ..errors import SceneError

ENGINES = ("lammps", "reference", "liggghts")


def runner_class(engine: str):
    if engine == "lammps":
        from .lammps_engine import Runner

        return Runner
    if engine == "reference":
        from .reference import ReferenceRunner

        return ReferenceRunner
    if engine == "liggghts":
        from .liggghts import LiggghtsRunner

        return LiggghtsRunner
    raise SceneError("--engine", f"unknown engine {engine!r} (known: {', '.join(ENGINES)})")
