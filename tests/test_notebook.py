"""The tutorial notebook runs from top to bottom against this checkout, so it cannot rot."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat", reason="the notebook test needs nbformat (pip install '.[test]')")
nbclient = pytest.importorskip("nbclient", reason="the notebook test needs nbclient (pip install '.[test]')")

NOTEBOOK = Path(__file__).resolve().parents[1] / "examples" / "tutorial.ipynb"


@pytest.mark.slow
def test_tutorial_notebook_executes_and_shows_its_figures(tmp_path, bed_cache):
    work = tmp_path / "nb"
    work.mkdir()
    shutil.copy(NOTEBOOK, work / NOTEBOOK.name)
    nb = nbformat.read(work / NOTEBOOK.name, as_version=4)
    for cell in nb.cells:  # start from a clean notebook: outputs must come from this run
        if cell.cell_type == "code":
            cell.outputs, cell.execution_count = [], None
    # The kernel inherits this process's environment, so it uses the test's bed cache.
    nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                            resources={"metadata": {"path": str(work)}}).execute()

    code = [c for c in nb.cells if c.cell_type == "code"]
    errors = [o for c in code for o in c.outputs if o.output_type == "error"]
    assert not errors, errors
    images = [c for c in code if any("image/png" in o.get("data", {}) for o in c.outputs)]
    # temperature_vs_time, the top-layer scatter, fused_region, power_speed_map, temperature_field
    assert len(images) >= 5, [c.source[:40] for c in images]
    assert (work / "runs" / "tutorial" / "summary.json").is_file()
    assert (work / "sweeps" / "tutorial" / "sweep.csv").is_file()
