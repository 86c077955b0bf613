"""What output costs on a large bed: the whole case (engine, analysis, figures) per step at about
1e5 particles, with a dump frame and a timeseries row after every step (the old default whenever
the stable step reached the output interval) against the default cadence (numerics.output_interval
= "auto": 100 outputs per run, at least 2 steps apart) with a full dump frame at every output, with
the default dump cadence (output.dump_interval = "auto": at most 2e6 particle-frames; the melt
record at every output either way), and without dumps.

    python benchmarks/output_cost.py [N] [--steps STEPS]   (default 100000 particles, 200 steps)"""
from __future__ import annotations

import argparse

from _common import OUT, echo, table
from slswf import case
from throughput import lattice_case


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("n", nargs="?", type=int, default=100_000)
    ap.add_argument("--steps", type=int, default=200)
    a = ap.parse_args(argv)
    OUT.mkdir(exist_ok=True)
    s, b = lattice_case(a.n, OUT)
    dt = float(s.numerics.timestep)
    k = a.steps / round(s.total_time / dt)
    s = s.model_copy(update={"laser": s.laser.model_copy(update={"speed": s.laser.speed / k})})
    auto = case.prepare(s.model_copy(update={"numerics": s.numerics.model_copy(update={"output_interval": "auto"})}), bed=b)[1]
    variants = {
        "every step, dumps every output": {"numerics": {"output_interval": dt}, "output": {"dumps": True, "dump_interval": dt}},
        "auto, dumps every output": {"numerics": {"output_interval": "auto"}, "output": {"dumps": True, "dump_interval": auto.output_interval}},
        "auto, auto dumps": {"numerics": {"output_interval": "auto"}, "output": {"dumps": True, "dump_interval": "auto"}},
        "auto, no dumps": {"numerics": {"output_interval": "auto"}, "output": {"dumps": False}},
    }
    rows = []
    for name, upd in variants.items():
        v = s.model_copy(update={t: getattr(s, t).model_copy(update=fields) for t, fields in upd.items()})
        prep = case.prepare(v, bed=b)
        summ = case.run(v, OUT / f"output-{name.replace(', ', '-').replace(' ', '_')}", bed=b, prepared=prep)
        assert summ["status"] == "ok", summ["error"]
        t = summ["timing"]
        whole = t["engine_s"] + t["analysis_s"] + t["figures_s"]
        rows.append({"output": name, "particles": summ["particles"], "steps": summ["steps"], "outputs": len(prep[1].segments()),
                     "steps_per_dump": prep[1].steps_per_dump if v.output.dumps else None,
                     "engine_s": t["engine_s"], "analysis_s": t["analysis_s"], "figures_s": t["figures_s"],
                     "whole_ms_per_step": 1e3 * whole / summ["steps"], "engine_ms_per_step": 1e3 * t["engine_s"] / summ["steps"],
                     "peak_K": summ["peak_temperature_K"]})
        echo(table(rows[-1:], list(rows[-1])))
    echo("a case's cost per step by output cadence")
    echo(table(rows, list(rows[0])))


if __name__ == "__main__":
    main()
