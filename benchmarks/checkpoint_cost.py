"""What checkpoints cost: the Table 1 case (or any scene, with --set) without checkpoints and with
one after every output (`numerics.checkpoint_interval = 0`: the most they can cost), engine wall
time for the same simulated time, same process, after a warm-up run, the variants interleaved,
medians of --repeats; the cost of one checkpoint and its size on disk.

    python benchmarks/checkpoint_cost.py [--repeats 3] [--set key.path=value ...]"""
from __future__ import annotations

import statistics

import pandas as pd

from _common import OUT, echo, run_variants, table, variant_parser
from slswf import case, scene
from slswf.engines import CHECKPOINT_FOLDER

VARIANTS = [("no checkpoints", []), ("checkpoint every output", ["numerics.checkpoint_interval=0"])]


def main(argv=None):
    a = variant_parser(__doc__).parse_args(argv)
    walls, last = run_variants(VARIANTS, a.overrides, a.repeats, "checkpoint")
    keep, case.remove_checkpoint = case.remove_checkpoint, lambda folder: None  # keep the last checkpoint to weigh it
    try:
        out = OUT / "checkpoint-kept"
        case.run(scene.load(None, a.overrides + VARIANTS[1][1]), out)
    finally:
        case.remove_checkpoint = keep
    size = sum(p.stat().st_size for p in (out / CHECKPOINT_FOLDER).iterdir())
    outputs = len(pd.read_csv(out / "ledger.csv")) - 1
    base, every = (statistics.median(walls[label]) for label, _ in VARIANTS)
    s = last[VARIANTS[0][0]]
    echo(f"{s['particles']} particles, {s['steps']} steps, {outputs} outputs ({outputs - 1} checkpoints when every output writes one)")
    echo(table([{"variant": label, "wall_time_s": statistics.median(walls[label]),
                 "wall_ratio": statistics.median(walls[label]) / base} for label, _ in VARIANTS],
               ["variant", "wall_time_s", "wall_ratio"]))
    echo(f"one checkpoint: {1e3 * (every - base) / max(1, outputs - 1):.2f} ms, {size / 1e6:.2f} MB on disk "
         f"({size / s['particles']:.0f} bytes per particle)")
    keep(out)


if __name__ == "__main__":
    main()
