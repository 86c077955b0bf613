"""The effect registry: the only list of effects. Every module of this package (but `base`) is one
effect and names it `EFFECT`; they are found here, ordered by `Effect.order`. The scene's
[effects] table, the deck's fragments, the ledger's columns, `slswf check` and the tests'
parametrisation are all derived from `REGISTRY`: adding an effect is adding its module (and its
fragment in fixes/ and its tests), nothing else."""
from __future__ import annotations

import importlib
import pkgutil
from typing import Any

from .base import (Effect, EngineAccess, Law, Limit, LimitContext, OnRank, SegmentWork, Sparse, StepState, Storage, dense,
                   fusion_temperature_of, thermal_limit)


def _discover() -> dict[str, Effect]:
    found = []
    for info in pkgutil.iter_modules(__path__):
        if info.name == "base" or info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        effect = getattr(module, "EFFECT", None)
        if not isinstance(effect, Effect):
            raise TypeError(f"slswf.effects.{info.name} must define EFFECT, an Effect instance")
        if effect.name != info.name:
            raise TypeError(f"slswf.effects.{info.name}: EFFECT.name is {effect.name!r}; an effect is named for its module")
        found.append(effect)
    found.sort(key=lambda e: (e.order, e.name))
    return {e.name: e for e in found}


REGISTRY: dict[str, Effect] = _discover()
NAMES: tuple[str, ...] = tuple(REGISTRY)
LEDGER_TERMS: tuple[str, ...] = tuple(e.ledger_term for e in REGISTRY.values() if e.ledger_term)
LOSSES: tuple[str, ...] = tuple(e.ledger_term for e in REGISTRY.values() if e.ledger_term and e.ledger_loss)
SOURCES: tuple[str, ...] = tuple(t for t in LEDGER_TERMS if t not in LOSSES)
SIDE_TERMS: tuple[str, ...] = tuple(t for e in REGISTRY.values() for t in e.side_terms)
# ledger.csv: cumulative energies (J) of every registered term (zero when its effect is off)
LEDGER_COLUMNS: tuple[str, ...] = ("time_s", *LEDGER_TERMS, "stored_J", "max_temperature_K", "mean_temperature_K", *SIDE_TERMS)


def enabled(scene: Any) -> list[Effect]:
    """The effects a scene calls for, and nothing else, in registry order."""
    return [REGISTRY[n] for n in scene.effects.enabled]


def fusion_temperature(scene: Any) -> float:
    """The temperature at which a particle counts as fused: an enabled effect's (melting: the melt
    fraction reached), else the material's sintering temperature."""
    return fusion_temperature_of(enabled(scene), scene)


def record_threshold(scene: Any) -> float:
    """The lowest temperature a timeseries column counts from: the melt pool's (the sintering
    temperature) and the fusion temperature (melting's molten_particles). The particles at or above
    it are recorded at every output (melt.lammpstrj), so the timeseries needs no full dump."""
    return min(scene.material.sintering_temperature, fusion_temperature(scene))


def record_cut(scene: Any) -> float:
    """Where the melt record is cut: record_threshold less 1e-9 of it, so that a particle a hair
    below the threshold, which a full frame's 10 digits would round up to it, is recorded too (the
    columns compare the recorded values with the threshold again)."""
    return record_threshold(scene) * (1.0 - 1e-9)


__all__ = ["REGISTRY", "NAMES", "LEDGER_TERMS", "LOSSES", "SOURCES", "SIDE_TERMS", "LEDGER_COLUMNS", "Effect", "EngineAccess",
           "Law", "Limit", "LimitContext", "OnRank", "SegmentWork", "Sparse", "StepState", "Storage", "dense", "enabled", "fusion_temperature", "record_cut", "record_threshold", "thermal_limit"]
