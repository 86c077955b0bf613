"""The native step kernels (fixes/step_kernels.c, slswf/core/native.py): built at first use, the
same numbers as numpy to the bit, and the numpy path where no compiler is found."""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from slswf import case
from slswf.core import native
from slswf.core import deposition
from slswf.core.deposition import deposit
from slswf.core.geometry import Grid, ray_cast, ray_cast_numpy
from slswf.effects import Sparse, dense
from slswf.effects.laser import SurfaceExposure
from slswf.engines import build_bed
from slswf.engines.lammps.engine import LammpsEngine
from slswf.engines.records import NOT_FUSED, Tracker
from slswf.model import Model

from .conftest import make_scene

HAVE_CC = shutil.which(native.compiler()[0]) is not None
needs_cc = pytest.mark.skipif(not HAVE_CC, reason=f"no C compiler {native.compiler()[0]!r}: the kernels cannot be built here "
                                                  f"(.ci/run installs gcc)")
A = 0.9


@pytest.fixture
def kernels_on(monkeypatch):
    """The kernels as a run gets them by default (built into the session's private cache)."""
    monkeypatch.delenv("SLSWF_NATIVE", raising=False)
    native.reset()
    lib = native.kernels()
    if HAVE_CC:
        assert lib is not None, "a compiler is here but the kernels were not built: the tests would compare numpy with numpy"
    yield lib
    native.reset()


@pytest.fixture
def fresh(monkeypatch, tmp_path):
    """A cache of this test's own, the kernels switched on (the default), and none loaded yet in
    this process (as in a new one); forgotten again after the test."""
    monkeypatch.setenv("SLSWF_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("SLSWF_NATIVE", raising=False)
    native.reset()
    yield tmp_path / "cache"
    native.reset()


def quiet_kernels():
    """native.kernels(), failing the test on any warning."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return native.kernels()


def library_path() -> Path:
    """Where the library of this source and the current CC lies."""
    return native.library_path(native.sources(), native.compiler_identity(native.compiler()))


def _script(path: Path, body: str) -> str:
    path.write_text("#!/bin/sh\n" + body)
    path.chmod(0o755)
    return str(path)


@needs_cc
def test_the_kernels_are_built_once_and_kept(kernels_on):
    """The first use builds the library into the cache, named by its source and compiler; a new
    process (here: the cache of loaded kernels forgotten) loads that file instead of building again."""
    assert kernels_on is not None
    path = library_path()
    assert path.exists() and path.parent == native.cache_folder() and path.with_suffix(".sha256").exists()
    before = path.stat().st_mtime_ns
    native.reset()
    assert native.kernels() is not None and path.stat().st_mtime_ns == before


@needs_cc
@pytest.mark.parametrize("damage", ["garbage", "truncated"])
def test_a_damaged_library_is_built_again(kernels_on, fresh, damage):
    """A file in the library's place that is not the one built (a disk that filled up, a copy cut
    short: loading a truncated library can kill the process) is built again, without a warning.
    (A fresh cache: dlopen must not hand back the fixture's library.)"""
    path = library_path()
    path.parent.mkdir(parents=True, exist_ok=True)
    good = Path(kernels_on._name).read_bytes()
    path.write_bytes(b"not a shared library" if damage == "garbage" else good[: len(good) // 3])
    path.with_suffix(".sha256").write_text(hashlib.sha256(good).hexdigest())
    assert quiet_kernels() is not None
    assert path.read_bytes()[:4] == b"\x7fELF" and len(path.read_bytes()) == len(good)


@needs_cc
@pytest.mark.parametrize("flags", [("-ffast-math",), ("-mfma", "-ffp-contract=fast")])
def test_a_compiler_that_rounds_otherwise_is_not_used(monkeypatch, fresh, flags):
    """Code built with fast math or fused multiply-adds would give other last bits than numpy (and
    a library built with fast math can set the whole process to flush tiny numbers to zero when it
    is loaded): the trial process finds it before this process loads it, says so, and slswf runs
    numpy; this process's arithmetic is untouched."""
    if "-mfma" in flags and "fma" not in Path("/proc/cpuinfo").read_text():
        pytest.skip("this CPU has no fused multiply-add")
    monkeypatch.setattr(native, "FLAGS", ("-O2", "-std=c99", "-fPIC", "-shared", *flags))
    with pytest.warns(RuntimeWarning, match="does not keep .*use another CC"):
        assert native.kernels() is None
    assert (2.0 ** -1000) * (2.0 ** -60) != 0.0  # this process still keeps numbers below 2^-1022
    assert not list(fresh.rglob("*.so"))  # never put in place


@needs_cc
def test_a_compiler_named_with_its_options_is_found(monkeypatch, fresh):
    monkeypatch.setenv("CC", f"{shutil.which(native.compiler()[0])} -DSLSWF_UNUSED=1")
    assert quiet_kernels() is not None


def test_without_a_compiler_the_loops_run_in_numpy(monkeypatch, fresh, tmp_path):
    """No compiler and nothing built: one warning that says why and what to do, and the numpy path."""
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    with pytest.warns(RuntimeWarning, match="no C compiler .*no-such-cc.*install one.*CC.*in numpy"):
        assert native.kernels() is None
    assert quiet_kernels() is None  # said once per process
    assert not any(tmp_path.rglob("*.so"))


@pytest.mark.parametrize("value", ["0", "false", "OFF", "no"])
def test_slswf_native_off_values(monkeypatch, fresh, value):
    monkeypatch.setenv("SLSWF_NATIVE", value)
    assert quiet_kernels() is None


def _observe_both(lib, temperature, t, t_fuse, peak, t_peak, t_fused):
    """(numpy's result, the kernel's) of one Tracker.observe on copies of the same arrays."""
    out = []
    for use in (None, lib):
        tr = Tracker.__new__(Tracker)
        tr.t_fuse, tr._lib = t_fuse, use
        arrays = [peak.copy(), t_peak.copy(), t_fused.copy()]
        tr.observe(temperature, t, *arrays)
        out.append(arrays)
    return out


@needs_cc
def test_observe_in_c_is_numpys_to_the_bit(kernels_on):
    """Peaks, their times and the first times fused: the kernel gives numpy's arrays exactly, over
    steps that heat, cool, tie with the peak, cross the fusion temperature, and hold a NaN (no
    particle is stamped fused on that step, as numpy's max is NaN)."""
    rng = np.random.default_rng(7)
    n = 5000
    t_fuse = 450.0
    peak = rng.uniform(400, 460, n)
    t_peak = np.zeros(n)
    t_fused = np.where(peak >= t_fuse, 0.0, NOT_FUSED)
    for k in range(40):
        temperature = peak + rng.normal(0.0, 3.0, n)
        temperature[rng.integers(0, n, 50)] = peak[rng.integers(0, n, 50)]  # ties
        temperature[:10] = peak[:10]  # equal to its own peak: not hotter
        if k == 20:
            temperature[123] = np.nan
        if k == 30:
            temperature[:] = 300.0  # all below t_fuse: nothing to stamp
        (p_np, tp_np, tf_np), (p_c, tp_c, tf_c) = _observe_both(kernels_on, temperature, 1e-5 * k, t_fuse, peak, t_peak, t_fused)
        for x, y in ((p_np, p_c), (tp_np, tp_c), (tf_np, tf_c)):
            assert x.tobytes() == y.tobytes()
        if k == 20:
            assert not np.any(tf_c == 1e-5 * k)
        peak, t_peak, t_fused = p_c, tp_c, tf_c
    assert np.sum(t_fused > 0) > 100  # the steps did stamp fusion times


@needs_cc
@pytest.mark.parametrize("on_rank", [False, True])
def test_the_beams_split_in_c_is_numpys_to_the_bit(kernels_on, on_rank):
    """The surface split of a separable beam, whole bed and a rank's half in its own order: the
    kernel gives numpy's absorbed powers, transmitted and reflected to the bit, also for windows
    cut by the bed's edges and for one over no particle."""
    s = make_scene(bed={"length": 0.8e-3, "width": 0.6e-3, "thickness": 0.3e-3},
                   laser={"path": [[0.65e-3, 0.3e-3], [0.15e-3, 0.3e-3]], "radius": 100e-6})
    b = build_bed(s)
    m = Model(s, b)
    g = m.grid
    rng = np.random.default_rng(3)
    rows = rng.permutation(b.n)[: b.n // 2] if on_rank else None
    numpy_way, c_way = SurfaceExposure(m.owner, A, b.n), SurfaceExposure(m.owner, A, b.n)
    numpy_way._lib = None
    assert c_way._lib is kernels_on
    for i0, i1, j0, j1 in [(0, g.nx, 0, g.ny), (0, 7, g.ny - 9, g.ny), (g.nx // 3, g.nx // 2, 2, g.ny // 2), (5, 5, 0, g.ny)]:
        gx, gy = rng.uniform(0.1, 1.0, i1 - i0), rng.uniform(0.1, 1.0, j1 - j0)
        (a_np, t_np, r_np), (a_c, t_c, r_c) = (w.split_separable(i0, i1, j0, j1, gx, gy, rows) for w in (numpy_way, c_way))
        assert a_c.tobytes() == a_np.tobytes() and t_c == t_np and r_c == r_np
        # the particles the window reaches only (a narrow beam): the same numbers, the others 0
        q, t_s, r_s = c_way.split_separable(i0, i1, j0, j1, gx, gy, rows, sparse=True)
        assert isinstance(q, Sparse) and len(set(q.at.tolist())) == len(q.at)
        assert dense(q, len(a_np)).tobytes() == a_np.tobytes() and t_s == t_np and r_s == r_np
        runs = c_way._runs(rows)
        assert not runs.acc.any() and not runs.mark.any()  # left zeroed for the next step
        q_again, _, _ = c_way.split_separable(i0, i1, j0, j1, gx[::-1].copy(), gy, rows, sparse=True)
        assert dense(q, len(a_np)).tobytes() == a_np.tobytes()  # a Sparse is the caller's: the next split leaves it


@needs_cc
def test_the_ray_cast_in_c_is_numpys_to_the_bit(kernels_on):
    """What the beam sees from above: the kernel gives numpy's owners on polydisperse beds with
    spheres over the grid's edges, centres on pixel corners and exact ties (a sphere twice: the
    larger index owns), whatever numpy's chunk; non-finite centres and empty beds take numpy's way."""
    rng = np.random.default_rng(7)
    g = Grid.for_bed(1e-3, 0.7e-3, 20e-6)
    for trial in range(12):
        n = int(rng.integers(1, 300))
        r = rng.uniform(20e-6, 80e-6, n)
        xyz = np.c_[rng.uniform(-0.1e-3, 1.1e-3, n), rng.uniform(-0.1e-3, 0.8e-3, n), rng.uniform(0.0, 0.3e-3, n)]
        if trial % 3 == 0:
            xyz, r = np.r_[xyz, xyz[: n // 2 + 1]], np.r_[r, r[: n // 2 + 1]]
        if trial % 4 == 0:
            xyz[:, :2] = np.round(xyz[:, :2] / g.h) * g.h
        c_way = ray_cast(g, xyz, r)
        assert np.array_equal(c_way, ray_cast_numpy(g, xyz, r, chunk=int(rng.integers(1, 60))))
        assert (c_way >= 0).any() and (c_way == -1).any()
    twice = ray_cast(g, np.array([[0.5e-3, 0.35e-3, 0.1e-3]] * 2), np.array([50e-6] * 2))
    assert set(np.unique(twice).tolist()) == {-1, 1}
    xyz[0, 2] = np.nan
    with np.errstate(invalid="ignore"):  # numpy's maximum of a NaN height
        assert np.array_equal(ray_cast(g, xyz, r), ray_cast_numpy(g, xyz, r))
    assert (ray_cast(g, np.zeros((0, 3)), np.zeros(0)) == -1).all()
    with pytest.raises(MemoryError):  # a disc of 4e10 pixels: numpy's error, not hours of a C loop
        ray_cast(g, np.array([[0.5e-3, 0.35e-3, 0.1e-3]]), np.array([1e5 * g.h]))


@needs_cc
def test_a_surface_laws_heat_added_in_c_is_numpys_to_the_bit(kernels_on, monkeypatch):
    """A Sparse rate into the heat flow and its ledger term: the kernel gives what numpy's dense
    `heatflow += q; ledger += q * dt` gives (q zero off the surface), and what the engine's numpy
    path (fancy indexing) gives; with no heat flow (the deck applies the heat) the ledger only."""
    rng = np.random.default_rng(5)
    n, dt = 3000, 3.7e-6
    at = np.sort(rng.choice(n, 600, replace=False)).astype(np.int64)
    q = Sparse(at, rng.normal(0.0, 1e-3, len(at)))
    hf0, led0 = rng.normal(0.0, 1e-3, n), rng.normal(0.0, 1e-9, n)
    dense_q = dense(q, n)
    want_hf, want_led = hf0 + dense_q, led0 + dense_q * dt
    engine = LammpsEngine.__new__(LammpsEngine)
    engine.ts = type("TS", (), {"dt": dt})()
    for lib in (kernels_on, None):
        engine._lib = lib
        hf, led = hf0.copy(), led0.copy()
        engine._add_at(hf, led, q)
        assert hf.tobytes() == want_hf.tobytes() and led.tobytes() == want_led.tobytes()
        led = led0.copy()
        engine._add_at(None, led, q)
        assert led.tobytes() == want_led.tobytes()


def _files(folder: Path) -> dict[str, str]:
    return {f: hashlib.sha256((folder / f).read_bytes()).hexdigest() for f in ("particles.csv", "ledger.csv", "timeseries.csv")}


def _deposited(monkeypatch, flag: str, radii: np.ndarray, length: float, width: float, base=None) -> tuple[np.ndarray, dict]:
    monkeypatch.setenv("SLSWF_NATIVE", flag)
    native.reset()
    try:
        report: dict = {}
        xyz = deposit(radii, length, width, np.random.default_rng(11), base=base, report=report)
        assert (native.kernels() is not None) == (flag == "1")
        return xyz, report
    finally:
        native.reset()


@needs_cc
@pytest.mark.parametrize("bed", ["monodisperse", "ten to one", "narrow", "on a layer"])
def test_the_deposition_in_c_is_pythons_to_the_bit(monkeypatch, bed):
    """fixes/deposition.c and slswf/core/deposition.py give the same centres to the bit: on one
    size, on radii 10 to 100 um (the columns hold many small spheres), in a channel two diameters
    wide (rolls along the side walls), and dropped onto a layer already there (as a recoat is)."""
    rng = np.random.default_rng(5)
    length, width, base = 1.0e-3, 0.6e-3, None
    if bed == "monodisperse":
        radii = np.full(400, 50e-6)
    elif bed == "ten to one":
        radii = rng.uniform(10e-6, 100e-6, 400)
    elif bed == "narrow":
        length, width, radii = 1.5e-3, 0.2e-3, np.full(150, 50e-6)
    else:
        first = np.full(200, 50e-6)
        below, _ = _deposited(monkeypatch, "0", first, length, width)
        below[:, 2] -= 1e-6  # as if settled: overlapping by 1 um (the base's overlaps are its contacts)
        base, radii = (below, first), rng.uniform(40e-6, 60e-6, 200)
    xyz_c, report_c = _deposited(monkeypatch, "1", radii, length, width, base)
    xyz_py, report_py = _deposited(monkeypatch, "0", radii, length, width, base)
    native.reset()
    assert xyz_c.shape == (len(radii), 3) and np.isfinite(xyz_c).all()
    assert np.array_equal(xyz_c, xyz_py), f"{int((xyz_c != xyz_py).any(axis=1).sum())} centres differ"
    assert report_c == report_py
    i, j = np.triu_indices(len(radii), 1)
    assert (np.linalg.norm(xyz_c[i] - xyz_c[j], axis=1) - radii[i] - radii[j]).min() > -1e-6 * radii.min()


@needs_cc
@pytest.mark.parametrize("poly", [False, True])
def test_spheres_dropped_again_in_c_land_where_they_do_in_python(kernels_on, poly):
    """A deposition's re-drops (a sphere taken out of its column and dropped at a new point) give the
    same centres and the same at-rest flags in C as in Python, over rounds of 40 re-drops each."""
    rng = np.random.default_rng(9)
    radii = rng.uniform(20e-6, 60e-6, 300) if poly else np.full(300, 50e-6)
    length, width = 0.8e-3, 0.5e-3
    deps = [deposition._NativeDeposit(kernels_on, length, width, radii), deposition._Deposit(length, width, radii)]
    xy = rng.uniform([radii.max()] * 2, [length - radii.max(), width - radii.max()], (300, 2))
    flags = [d.drop_many(0, radii, xy) for d in deps]
    for _ in range(3):
        again = rng.choice(300, 40, replace=False)
        points = rng.uniform([radii.max()] * 2, [length - radii.max(), width - radii.max()], (40, 2))
        for d in deps:
            for i in again:
                d.remove(int(i))
        flags += [[d.drop(int(i), float(radii[i]), x, y) for i, (x, y) in zip(again, points.tolist())] for d in deps]
        np.testing.assert_array_equal(deps[0].centres(), deps[1].centres())
    assert flags[0::2] == flags[1::2]


@needs_cc
def test_a_case_gives_the_same_files_with_and_without_the_kernels(tmp_path, monkeypatch):
    """The kernels change how fast a run goes, not what it gives: the same particles, ledger and
    timeseries files to the byte."""
    s = make_scene(laser={"radius": 100e-6})
    b = build_bed(s)
    got = {}
    for flag in ("1", "0"):
        monkeypatch.setenv("SLSWF_NATIVE", flag)
        native.reset()
        summ = case.run(s, tmp_path / flag, bed=b)
        assert summ["status"] == "ok", summ.get("error")
        got[flag] = _files(tmp_path / flag)
    native.reset()
    assert got["1"] == got["0"]


@needs_cc
def test_a_cache_that_cannot_be_written_falls_back_to_numpy(monkeypatch, fresh, tmp_path):
    """A cache folder that cannot be made (here a file stands where it should be; a read-only home
    on a cluster does the same): a warning naming it and what to do, and the numpy path, not a crash."""
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("")
    monkeypatch.setenv("SLSWF_CACHE", str(blocker))
    with pytest.warns(RuntimeWarning, match="cannot write .*not-a-folder.*set SLSWF_CACHE to a writable folder"):
        assert native.kernels() is None


@pytest.mark.parametrize("hangs_on", ["everything", "the build"])
def test_a_compiler_that_hangs_is_stopped_and_not_tried_again(monkeypatch, fresh, tmp_path, hangs_on):
    """A compiler that never answers (a wrapper waiting for a licence server), asked its version or
    only when it builds, is stopped after the timeout with everything it started, and the failure
    is kept: the next process (the cache of loaded kernels forgotten) does not wait again, and
    says how to retry."""
    answer = "" if hangs_on == "everything" else 'case "$1" in --version|-dumpmachine) echo slow-cc 1.0; exit 0;; esac\n'
    nap = f"sleep 30.{os.getpid()}"  # a command line of this test's own (another test run may share the machine)
    monkeypatch.setenv("CC", _script(tmp_path / "slow-cc", f"{answer}{nap} &\n{nap}\n"))
    monkeypatch.setattr(native, "COMPILE_TIMEOUT", 1)
    monkeypatch.setattr(native, "IDENTITY_TIMEOUT", 1)
    t = time.perf_counter()
    with pytest.warns(RuntimeWarning, match="no answer to --version after 1 s|did not finish a build in 1 s"):
        assert native.kernels() is None
    assert time.perf_counter() - t < 10
    assert subprocess.run(["pgrep", "-f", nap], capture_output=True).returncode != 0  # nothing left running
    native.reset()
    t = time.perf_counter()
    with pytest.warns(RuntimeWarning, match="an earlier try; tried again 60 minutes after it, or delete .*hung"):
        assert native.kernels() is None
    assert time.perf_counter() - t < 0.9


@needs_cc
def test_a_compiler_that_refuses_the_source_is_remembered_and_a_good_library_wins(monkeypatch, fresh, tmp_path):
    """A build the compiler refuses is remembered beside the library it would have made (the next
    process does not build again, and says how to retry); a marker never outranks an intact
    library of that key (one rank failed while another built it)."""
    cc = _script(tmp_path / "bad-cc", 'case "$1" in --version|-dumpmachine) echo bad-cc 1.0; exit 0;; esac\necho "no" >&2; exit 1\n')
    monkeypatch.setenv("CC", cc)
    with pytest.warns(RuntimeWarning, match="bad-cc failed: no; check CC"):
        assert native.kernels() is None
    assert len(list((fresh / "native").glob("*.failed"))) == 1
    native.reset()
    with pytest.warns(RuntimeWarning, match="an earlier build; delete .*failed to try again"):
        assert native.kernels() is None
    # a good compiler of the same key: its library in place, a stale marker beside it
    monkeypatch.setenv("CC", shutil.which("cc") or "gcc")
    native.reset()
    lib = native.kernels()
    assert lib is not None
    Path(lib._name).with_suffix(".failed").write_text("a failure of another rank")
    native.reset()
    assert quiet_kernels() is not None


def test_a_cc_that_cannot_be_split_falls_back_to_numpy(monkeypatch, fresh):
    monkeypatch.setenv("CC", "gcc 'unbalanced")
    with pytest.warns(RuntimeWarning, match="cannot be split into words .*fix CC"):
        assert native.kernels() is None


@needs_cc
def test_the_trial_load_is_not_fooled_by_what_python_prints(monkeypatch, fresh):
    """The trial process is an isolated Python: start-up chatter (here every import's time on
    stderr) is not taken for a failed check."""
    monkeypatch.setenv("PYTHONPROFILEIMPORTTIME", "1")
    assert quiet_kernels() is not None
