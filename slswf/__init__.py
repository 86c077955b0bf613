"""slswf: selective laser sintering of polymer powder with DEM on LAMMPS."""
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("slswf")
except PackageNotFoundError:  # running from a source tree without install
    __version__ = "0.0.0+source"
