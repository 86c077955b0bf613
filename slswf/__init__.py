"""slswf: selective laser sintering of polymer powder with DEM on LAMMPS.

The Python API (slswf.api): load_scene, run, sweep, Case, Sweep, and the errors SceneError (bad
input, naming the field) and RunError (a run a guard stopped). They are imported when first used,
so that `import slswf` and `slswf --help` stay quick."""
from __future__ import annotations

from importlib import import_module
from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING, Any

try:
    __version__ = version("slswf")
except PackageNotFoundError:  # running from a source tree without install
    __version__ = "0.0.0+source"

_API = {"load_scene": "slswf.api", "run": "slswf.api", "sweep": "slswf.api", "Case": "slswf.api", "Sweep": "slswf.api",
        "Scene": "slswf.scene", "SceneError": "slswf.core.errors", "RunError": "slswf.core.errors",
        "Interrupted": "slswf.core.errors"}
__all__ = ["__version__", *_API]

if TYPE_CHECKING:
    from .api import Case, Sweep, load_scene, run, sweep  # noqa: F401
    from .core.errors import Interrupted, RunError, SceneError  # noqa: F401
    from .scene import Scene  # noqa: F401


def __getattr__(name: str) -> Any:
    if name in _API:
        return getattr(import_module(_API[name]), name)
    raise AttributeError(f"module 'slswf' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_API))
