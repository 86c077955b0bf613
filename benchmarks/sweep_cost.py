"""The README's main command against time: the default sweep (`slswf sweep --power 2,4,5 --speed
0.5,1`, the built-in Table 1 scene) from an empty bed cache and again with the cache filled, each in
a fresh process, with the bed's generation time (bed.json) and the six cases' mean engine, analysis
and figure times (their summary.json `timing`; a sweep's cases leave the figures the sweep's own
show for every case to those); then one Table 1 case alone (`case.run` with the bed cached, best of
3 after a warm-up, its five figures drawn): analysis + figures against the engine, for the sweep's
cases and for the case alone (issue 15's targets: a cold sweep under 15 s, analysis + figures at
most the engine).

    python benchmarks/sweep_cost.py [--repeats K] [--baseline DIR]

--baseline DIR measures another checkout too (e.g. `git worktree add --detach DIR REV`), imported
through PYTHONPATH, interleaved with this one (this, baseline, this, ...): a change in the machine's
load falls on both. The table gives medians of the repeats."""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import OUT, echo, table

HERE = Path(__file__).resolve().parent
SWEEP = ["sweep", "--power", "2,4,5", "--speed", "0.5,1", "--quiet"]


def _env(tree: Path, cache: Path) -> dict:
    return {**os.environ, "PYTHONPATH": str(tree), "SLSWF_CACHE": str(cache)}


def sweep_once(tree: Path, cache: Path, folder: Path) -> float:
    """Wall time of the default sweep run by `tree`'s slswf in a fresh process, in `folder`."""
    folder.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    res = subprocess.run([sys.executable, "-c", "from slswf.cli import main; main()", *SWEEP], cwd=folder,
                         env=_env(tree, cache), capture_output=True, text=True)
    wall = time.perf_counter() - t
    if res.returncode != 0:
        raise RuntimeError(f"{tree}: {res.stderr[-2000:]}")
    return wall


def case_timing(tree: Path, cache: Path) -> dict:
    res = subprocess.run([sys.executable, str(HERE / "sweep_cost.py"), "--case-worker"], cwd=HERE,
                         env=_env(tree, cache), capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"{tree}: {res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def case_worker() -> None:
    """One Table 1 case, 4 runs in this process, the best of the last 3 for each timing field."""
    from slswf import case, scene
    from slswf.engines import build_bed

    s = scene.load(None)
    b = build_bed(s)
    runs = []
    for k in range(4):
        with tempfile.TemporaryDirectory() as d:
            t = case.run(s, Path(d) / "c", bed=b)["timing"]
        if k:
            runs.append(t)
    print(json.dumps({key: min(r[key] for r in runs) for key in ("prepare_s", "engine_s", "analysis_s", "figures_s")}))


def one_round(tree: Path, work: Path) -> dict:
    cache, folder = Path(tempfile.mkdtemp(dir=work)), Path(tempfile.mkdtemp(dir=work))
    cold = sweep_once(tree, cache, folder / "cold")
    cached = sweep_once(tree, cache, folder / "cached")
    bed = json.loads(next((cache / "beds").glob("*/bed.json")).read_text())
    timings = [json.loads(p.read_text())["timing"] for p in (folder / "cold" / "sweeps").glob("*/*/summary.json")]
    one = case_timing(tree, cache)
    return {"cold_s": cold, "cached_s": cached, "bed_s": bed["generation_wall_s"]["total"],
            **{f"cases_{k}": statistics.mean(t[k] for t in timings) for k in ("engine_s", "analysis_s", "figures_s")},
            **{f"case_{k}": v for k, v in one.items()}}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--baseline", type=Path, help="a checkout of another slswf revision, measured in the same run")
    ap.add_argument("--case-worker", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.case_worker:
        case_worker()
        return
    OUT.mkdir(exist_ok=True)
    trees = {"this": HERE.parent, **({"baseline": a.baseline.resolve()} if a.baseline else {})}
    got: dict[str, list[dict]] = {k: [] for k in trees}
    with tempfile.TemporaryDirectory(dir=OUT) as work:
        for _ in range(a.repeats):
            for name, tree in trees.items():  # interleaved
                got[name].append(one_round(tree, Path(work)))
                echo(name, {k: round(v, 3) for k, v in got[name][-1].items()})
    rows = []
    for name, runs in got.items():
        row = {"tree": name, **{k: statistics.median(r[k] for r in runs) for k in runs[0]}}
        row["cases_analysis_figures_over_engine"] = (row["cases_analysis_s"] + row["cases_figures_s"]) / row["cases_engine_s"]
        row["case_analysis_figures_over_engine"] = (row["case_analysis_s"] + row["case_figures_s"]) / row["case_engine_s"]
        rows.append(row)
    echo(f"default sweep and one Table 1 case (medians of {a.repeats} interleaved rounds; s)")
    echo(table(rows, list(rows[0])))
    import pandas as pd

    pd.DataFrame(rows).to_csv(OUT / "sweep_cost.csv", index=False)


if __name__ == "__main__":
    main()
