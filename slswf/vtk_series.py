"""`output.vtk`: the dump frames as a VTK series that ParaView opens as one time-dependent dataset.

vtk/particles.pvd (the collection: one entry per frame with its simulated time) and
vtk/particles_NNNN.vtu (VTK XML, one vertex per particle) with the point arrays

    radius (m), temperature (K), fused (1 once the particle has fused, at any step up to the
    frame), id, and the enabled effects' fields (melting: melt_fraction).

meshio writes the .vtu files (pure Python, a few hundred kB; pyvista would bring the 140 MB VTK
wheel for the same files); the .pvd is a short XML list written here. In ParaView open
particles.pvd and show it as "Point Gaussian" with the radius array as the Gaussian radius. The
LAMMPS dump stays beside it for OVITO."""
from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

import meshio
import numpy as np

from .analysis import Case
from .core.errors import RunError

FOLDER = "vtk"
COLLECTION = "particles.pvd"
ARRAYS = {"radius_m": "radius", "temperature_K": "temperature", "fused": "fused", "id": "id"}  # frame field -> VTK array


def point_arrays(fields: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    out = {}
    for k, v in fields.items():
        if k in ("x_m", "y_m", "z_m"):
            continue
        v = np.asarray(v)
        out[ARRAYS.get(k, k)] = v.astype(np.uint8) if v.dtype == bool else v.astype(np.int64 if v.dtype.kind in "iu" else np.float64)
    return out


def write(case: Case) -> list[Path]:
    """Write the series of `case` (one .vtu per dump frame) into case/vtk, replacing an old one
    whole: the folder is built under a temporary name and renamed."""
    frames = case.frames
    if not frames:
        return []
    target = case.folder / FOLDER
    tmp = Path(tempfile.mkdtemp(prefix=f".{FOLDER}.", dir=case.folder))
    try:
        entries = []
        cells = [("vertex", np.arange(len(case.particles)).reshape(-1, 1))]
        for k, frame in enumerate(frames):
            fields = case.frame_fields(frame)
            points = np.column_stack([fields["x_m"], fields["y_m"], fields["z_m"]])
            name = f"particles_{k:04d}.vtu"
            meshio.write(tmp / name, meshio.Mesh(points, cells, point_data=point_arrays(fields)), file_format="vtu", binary=True)
            entries.append(f'    <DataSet timestep="{frame.time!r}" group="" part="0" file={quoteattr(name)}/>')
        (tmp / COLLECTION).write_text('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
                                      "  <Collection>\n" + "\n".join(entries) + "\n  </Collection>\n</VTKFile>\n")
        remove(case.folder, building=tmp)
        if target.exists():
            raise RunError(f"{target} holds files slswf did not write: move them away to write the VTK series")
        tmp.rename(target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return [target / COLLECTION]


def remove(folder: Path, building: Path | None = None) -> None:
    """Remove a series of ours (its .vtu files and collection) and any half-built one a killed run
    left (.vtk.*); a folder holding anything else stays."""
    for half in Path(folder).glob(f".{FOLDER}.*"):
        if half.is_dir() and not half.is_symlink() and half != building:
            shutil.rmtree(half, ignore_errors=True)
    target = Path(folder) / FOLDER
    if target.is_symlink():
        target.unlink()
        return
    if not target.is_dir():
        return
    for p in target.iterdir():
        if p.is_file() and (p.name == COLLECTION or (p.name.startswith("particles_") and p.suffix == ".vtu")):
            p.unlink()
    try:
        target.rmdir()
    except OSError:  # not ours alone: leave it
        pass
