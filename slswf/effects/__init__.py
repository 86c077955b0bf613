"""The effect registry: one entry per effect, in the order their fragments appear in the deck."""
from __future__ import annotations

from ..scene import Scene
from .base import Effect, Hook, Limit, StepState
from .conduction import Conduction
from .convection import Convection
from .laser import Laser, LaserSource
from .mechanics import Mechanics, contact_law
from .plate import Plate
from .radiation import Radiation
from .sintering import Sintering

REGISTRY: dict[str, Effect] = {e.name: e for e in (Conduction(), Plate(), Laser(), Convection(), Radiation(), Mechanics(), Sintering())}


def enabled(scene: Scene) -> list[Effect]:
    """The effects a scene calls for, and nothing else."""
    return [e for name, e in REGISTRY.items() if name in scene.effects.enabled]


__all__ = ["REGISTRY", "Effect", "Hook", "Limit", "StepState", "enabled", "LaserSource", "contact_law"]
