"""Progress fits where it is written: a bar on a terminal, a line per tenth (or per case) in a file."""
from __future__ import annotations

import io
import shutil
import subprocess
import sys
from pathlib import Path

from slswf.core.progress import LineProgress, Silent, bar

from .test_sweep import BASE


def test_a_file_gets_one_line_per_tenth():
    out = io.StringIO()
    p = LineProgress(1.0, "pouring bed", "s", file=out)
    for _ in range(1000):
        p.update(0.001)
    p.close()
    lines = out.getvalue().splitlines()
    assert len(lines) == 10
    assert lines[0].startswith("pouring bed:  10% ") and "elapsed" in lines[0] and "left" in lines[0]
    assert lines[-1].startswith("pouring bed: 100% ")
    assert "\r" not in out.getvalue()


def test_an_early_stop_says_where_it_ended():
    out = io.StringIO()
    p = LineProgress(1.0, "pouring bed", "s", file=out)
    p.update(0.37)
    p.close()
    assert out.getvalue().splitlines()[-1].startswith("pouring bed:  37% ")


def test_a_limit_is_not_a_length():
    """A settle that stops at rest, far short of its time limit: how far it got and the limit, no
    share done and no time left (which would count down to the limit)."""
    out = io.StringIO()
    p = LineProgress(0.5, "settling deposited bed", "s simulated", file=out, cap=True)
    p.set_postfix_str("fastest particle 1.9e-05 m/s")
    p.update(0.0178)
    p.close()
    (line,) = out.getvalue().splitlines()
    assert line.startswith("settling deposited bed: 0.0178 s simulated (at most 0.5), ") and line.endswith("fastest particle 1.9e-05 m/s")
    assert "%" not in line and "left" not in line


def test_items_get_a_line_each():
    out = io.StringIO()
    p = LineProgress(3, "sweep", "case", file=out)
    for _ in range(3):
        p.update(1)
    p.close()
    assert [ln.split(",")[0] for ln in out.getvalue().splitlines()] == ["sweep:  33% 1/3 case", "sweep:  67% 2/3 case", "sweep: 100% 3/3 case"]


def test_not_a_terminal_means_lines_and_quiet_means_nothing():
    assert isinstance(bar(10, "x", "s"), LineProgress)  # pytest captures stderr: not a TTY
    assert isinstance(bar(10, "x", "s", enabled=False), Silent)


def test_a_cold_sweep_piped_to_a_file_writes_a_few_lines(tmp_path):
    """The whole progress of a cold sweep (bed and cases) in a log: at most ~10 lines for the bed and one
    per case, no carriage-return redraws."""
    slswf = shutil.which("slswf", path=str(Path(sys.executable).parent)) or "slswf"
    env = {"SLSWF_CACHE": str(tmp_path / "cache"), "PATH": str(Path(sys.executable).parent) + ":/usr/bin:/bin", "HOME": str(tmp_path)}
    args = [slswf, "sweep", "--jobs", "1", "--out", str(tmp_path / "s"), "--power", "2,5", "--speed", "1",
            *sum((["--set", b] for b in BASE), [])]
    res = subprocess.run(args, capture_output=True, text=True, timeout=600, env=env)
    assert res.returncode == 0, res.stderr
    lines = res.stderr.splitlines()
    assert "\r" not in res.stderr
    assert any(ln.startswith("settling deposited bed:") for ln in lines), res.stderr  # the default packing
    assert [ln.split(",")[0] for ln in lines if ln.startswith("sweep:")] == ["sweep:  50% 1/2 case", "sweep: 100% 2/2 case"]
    assert len(lines) <= 13, res.stderr


def test_time_left_after_a_resume_counts_only_this_process_work(monkeypatch):
    """A run resumed at half way: the rate comes from the outputs done here, not from the start."""
    import io

    from slswf.core import progress

    clock = iter([100.0, 101.0])
    monkeypatch.setattr(progress.time, "monotonic", lambda: next(clock))
    buf = io.StringIO()
    bar = progress.LineProgress(10, "case", "output", initial=5, file=buf)
    bar.update(1)  # one output in one second, four left
    assert "1.0 s elapsed, 4.0 s left" in buf.getvalue(), buf.getvalue()
