"""What a build costs: the hatched layer of examples/pa12_hatch.toml, and builds of 1, 2 and 3
such layers (examples/pa12_two_layers_hatch.toml with layers.count set), each with an empty bed
cache (the bed and every spread layer made) and again with the cache filled, with the summary's
timing split: bed, spreads, engine, analysis, figures. One run, in this process.

    python benchmarks/build_cost.py [--layers 1,2,3] [--set key.path=value ...]"""
from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

import pandas as pd

from _common import OUT, echo, table

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def run(path: Path, overrides: list[str], out: Path) -> tuple[dict, float]:
    from slswf import case, scene

    t0 = time.perf_counter()
    summary = case.run(scene.load(path, overrides), out)
    assert summary["status"] == "ok", summary["error"]
    return summary, time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--layers", default="1,2,3")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    a = ap.parse_args(argv)
    OUT.mkdir(exist_ok=True)
    rows = []
    old = os.environ.get("SLSWF_CACHE")
    for count in [int(x) for x in a.layers.split(",")]:
        cache = Path(tempfile.mkdtemp(prefix="slswf-build-cost-"))
        os.environ["SLSWF_CACHE"] = str(cache)
        try:
            over = a.overrides + [f"layers.count={count}"]
            for cold in (True, False):
                summary, wall = run(EXAMPLES / "pa12_two_layers_hatch.toml", over, OUT / f"build-{count}")
                t = summary.get("timing", {})
                f = summary["fused"]
                rows.append({"layers": count, "cache": "empty" if cold else "filled", "particles": summary["particles"],
                             "steps": summary["steps"], "wall_s": wall, "bed_s": t.get("bed_s") or 0.0, "spread_s": t.get("spread_s", 0.0),
                             "engine_s": t.get("engine_s"), "analysis_s": t.get("analysis_s"), "figures_s": t.get("figures_s"),
                             "fused": f["particles"], "per_layer": f.get("layers", [f["particles"]]),
                             "bonded_below": f.get("interlayer_bonded", [])})
        finally:
            shutil.rmtree(cache, ignore_errors=True)
    if old is None:
        os.environ.pop("SLSWF_CACHE", None)
    else:
        os.environ["SLSWF_CACHE"] = old
    echo("builds of the two-layer example's hatched layer (4 lines, 2 x 2 mm, 50 um PA12, melting): wall time by part")
    echo(table(rows, ["layers", "cache", "particles", "steps", "wall_s", "bed_s", "spread_s", "engine_s", "analysis_s", "figures_s",
                      "fused", "per_layer", "bonded_below"]))
    pd.DataFrame(rows).to_csv(OUT / "build_cost.csv", index=False)


if __name__ == "__main__":
    main()
