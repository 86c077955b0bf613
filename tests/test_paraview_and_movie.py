"""output.vtk (a VTK series ParaView opens, read back here with meshio) and output.movie (a GIF)."""
from __future__ import annotations

import xml.etree.ElementTree as ET

import meshio
import numpy as np
import pytest
from PIL import Image

import slswf
from slswf.analysis import read_dump

from .test_api import SMALL


@pytest.fixture(scope="module")
def with_outputs(tmp_path_factory):
    out = tmp_path_factory.mktemp("vtk") / "c"
    scene = slswf.load_scene(overrides={**SMALL, "output.vtk": True, "output.movie": True, "effects.melting": True})
    return slswf.run(scene, out, progress=False), out


def test_the_series_has_every_frame_with_the_right_arrays(with_outputs):
    case, out = with_outputs
    dump = read_dump(out / "dump.lammpstrj", case.summary["timestep_s"])
    entries = ET.parse(out / "vtk" / "particles.pvd").getroot().find("Collection").findall("DataSet")
    assert len(entries) == len(dump) > 2
    assert case.summary["vtk"] == ["vtk/particles.pvd"]
    fused_time = case.particles["time_fused_s"].to_numpy()
    for e, f in zip(entries, dump):
        assert float(e.get("timestep")) == pytest.approx(f.time, rel=1e-12)
        mesh = meshio.read(out / "vtk" / e.get("file"))
        assert set(mesh.point_data) == {"radius", "temperature", "fused", "id", "melt_fraction"}
        np.testing.assert_allclose(mesh.points, f.xyz, rtol=0, atol=0)
        np.testing.assert_array_equal(mesh.point_data["temperature"], f.temperature)
        np.testing.assert_array_equal(mesh.point_data["radius"], case.particles["radius_m"].to_numpy())
        np.testing.assert_array_equal(mesh.point_data["fused"], (fused_time <= f.time + 1e-12).astype(np.uint8))
        m = case.scene.material
        expect = np.clip((f.temperature - m.melting_onset) / (m.melting_end - m.melting_onset), 0, 1)
        np.testing.assert_allclose(mesh.point_data["melt_fraction"], expect, atol=1e-12)
        assert mesh.cells[0].type == "vertex" and len(mesh.cells[0].data) == len(f.temperature)
    last = meshio.read(out / "vtk" / entries[-1].get("file"))
    assert int(last.point_data["fused"].sum()) == case.summary["fused"]["particles"]


def test_the_movie_has_a_picture_per_frame(with_outputs):
    case, out = with_outputs
    gif = Image.open(out / "figures" / "temperature_field.gif")
    assert gif.n_frames == len(list(case.frames()))
    assert "figures/temperature_field.gif" in case.summary["figures"]


def test_both_are_off_unless_asked_and_a_rerun_replaces_them(with_outputs, tmp_path):
    case, out = with_outputs
    plain = slswf.run(slswf.load_scene(overrides=SMALL), out, progress=False)  # the same folder, outputs off
    assert not (out / "vtk").exists() and not (out / "figures" / "temperature_field.gif").exists()
    assert "vtk" not in plain.summary


@pytest.mark.parametrize("field", ["vtk", "movie"])
def test_they_need_the_dumps(field):
    with pytest.raises(slswf.SceneError) as e:
        slswf.load_scene(overrides={f"output.{field}": True, "output.dumps": False})
    assert e.value.field == f"output.{field}"


def test_files_of_someone_elses_in_vtk_are_not_overwritten(tmp_path):
    vtk = {**SMALL, "output.vtk": True}
    slswf.run(slswf.load_scene(overrides=vtk), tmp_path / "c", progress=False)
    (tmp_path / "c" / "vtk" / "notes.txt").write_text("mine")
    case = slswf.run(slswf.load_scene(overrides=vtk), tmp_path / "c", progress=False, check=False)
    assert not case.ok and "did not write" in case.error
    assert (tmp_path / "c" / "vtk" / "notes.txt").read_text() == "mine"
    assert not list((tmp_path / "c").glob(".vtk.*"))  # the half-built series is gone
