"""Command line: `slswf run | sweep | converge | compare | deck | check` and the Slurm verbs. Units:
SI everywhere; scene values may be given with units ("200 um", "173 degC"). Bad input exits with
status 2 and one message naming the field; nothing is written.

The commands import their modules when they run, on purpose: those pull in pandas, scipy,
matplotlib and pydantic (about 1.7 s), and `slswf --help` should answer at once. This is the top
layer, so these imports cannot hide a cycle (tests/test_architecture.py checks)."""
from __future__ import annotations

import sys
from pathlib import Path

import click

from . import __version__
from .core.errors import Interrupted, SceneError

SCENE_ARG = click.argument("scene", required=False, type=click.Path(dir_okay=False))
SET_OPT = click.option("--set", "overrides", multiple=True, metavar="KEY.PATH=VALUE",
                       help="Override a scene field, e.g. --set laser.power=4 --set 'laser.radius=\"150 um\"'. Repeatable.")


def _fail(e: SceneError) -> None:
    click.echo(f"Error: {e.field}: {e.message}", err=True)
    sys.exit(2)


def _stopped(e: Interrupted) -> None:
    """A signal stopped the command (SIGTERM while a bed was made: nothing of it kept): exit 1."""
    click.echo(f"stopped: {e}", err=True)
    sys.exit(1)


def _prepare(scene_path, overrides, progress: bool = False, engine: str = "lammps"):
    """Scene, model and time step, or exit 2 naming the field (bad input, an unstable step, an
    effect the engine cannot run); exit 1 if a signal stopped the bed's making."""
    from . import case

    s = _load(scene_path, overrides)
    try:
        model, ts = case.prepare(s, progress=progress, engine=engine)
    except SceneError as e:
        _fail(e)
    except Interrupted as e:  # SIGTERM while the bed was made
        _stopped(e)
    return s, model, ts


def _load(scene_path, overrides):
    from . import scene as scene_mod

    try:
        return scene_mod.load(scene_path, list(overrides))
    except SceneError as e:
        _fail(e)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="slswf")
def main() -> None:
    """Selective laser sintering of polymer powder with DEM on LAMMPS.

    SCENE is a TOML file (see README "Scene format"); without one, the built-in seed-paper
    Table 1 scene (PA12, 5 W, 0.5 m/s, 200 um beam, 50 um particles) is used.
    Beds are cached in ~/.cache/slswf (or $SLSWF_CACHE).
    """


@main.command()
@SCENE_ARG
@click.option("--out", type=click.Path(file_okay=False), default=None, help="Case folder [default: runs/<scene name>].")
@SET_OPT
@click.option("--engine", type=click.Choice(["lammps", "reference", "liggghts"]), default="lammps", show_default=True,
              help="lammps: in-process LAMMPS; reference: numpy implementation of the paper's equations; liggghts: LIGGGHTS 3.8.")
@click.option("--quiet", is_flag=True, help="No progress bars.")
def run(scene, out, overrides, engine, quiet):
    """Run one case and write its case folder (summary.json, timeseries.csv, dumps, figures). A
    build of several layers (layers.count > 1) writes one case folder per layer, layer_<k>/, and
    the build's merged files beside them.

    A case stopped by SIGUSR1/SIGTERM, or killed after a checkpoint (numerics.checkpoint_interval,
    seconds of wall time), continues from its last checkpoint when run again into the same folder
    with the same scene. A build that did not finish keeps the layers it finished and goes on from
    the next one."""
    from . import api

    stopped = None
    try:
        result = api.run(scene, out, overrides=list(overrides), engine=engine, progress=not quiet, check=False)
    except SceneError as e:  # bad input, an unstable step, an unsupported effect; the output folder
        _fail(e)
    except Interrupted as e:  # a signal: the case folder is written (failed with a checkpoint, or finished)
        stopped = e
        result = api.Case(e.folder) if e.folder is not None else None
        if result is None or not result.ok:
            click.echo(f"case stopped: {e}", err=True)
            sys.exit(1)
    out, summary = result.folder, result.summary
    if summary["status"] == "worker":  # another MPI rank: rank 0 reports
        return
    if summary["status"] != "ok":
        click.echo(f"case failed: {summary['error']}", err=True)
        sys.exit(1)
    f, e = summary["fused"], summary["energy"]
    what = "fully molten" if "melt" in summary else "reached T_s"
    bead = "a continuous bead" if f.get("continuous") else f"{f.get('segments', 0)} separate groups"
    click.echo(
        f"{out}: {summary['particles']} particles, {summary['steps']} steps of {summary['timestep_s']:.3g} s, "
        f"wall {summary['wall_time_s']:.2f} s\n"
        f"  peak {summary['peak_temperature_K']:.1f} K ({summary['peak_temperature_C']:.1f} C) at {summary['time_of_peak_s'] * 1e3:.2f} ms\n"
        f"  fused ({what}) {f['particles']} particles, {f['area_m2'] * 1e6:.3f} mm2 (width {f['width_m'] * 1e3:.3f} mm, depth {f['depth_m'] * 1e3:.3f} mm) at {f['taken_at_s'] * 1e3:.1f} ms, {bead}\n"
        f"  energy: absorbed {e['laser_absorbed_J'] * 1e3:.3f} mJ, balance error {e['balance_error']:.1e}"
    )
    if "layers" in summary:
        click.echo(f"  layers {len(summary['layers'])}: fused per powder layer {f['layers']}, of which touching fused "
                   f"particles of the layer below {f['interlayer_bonded']}; every track joined the one before: {f['tracks_joined']}")
    resumed = result.run_info.get("resumed_from_step")
    if resumed:
        click.echo(f"  continued from the checkpoint at step {resumed} of {summary['steps']}")
    if stopped is not None:
        click.echo(f"note: {stopped}", err=True)
    for w in summary.get("warnings", []):
        click.echo(f"warning: {w}", err=True)


@main.command()
@SCENE_ARG
@click.option("--power", default=None, metavar="W1,W2,...", help="Laser powers in W, e.g. 2,4,5.")
@click.option("--speed", default=None, metavar="V1,V2,...", help="Scan speeds in m/s, e.g. 0.5,1.")
@click.option("--grid", "grids", multiple=True, metavar="KEY.PATH=V1,V2", help="Any other scene field to sweep. Repeatable.")
@click.option("--out", type=click.Path(file_okay=False), default=None, help="Sweep folder [default: sweeps/<scene name>].")
@click.option("--jobs", type=click.IntRange(min=1), default=None, help="Cases run at once [default: number of cores].")
@click.option("--force", is_flag=True, help="Rerun finished cases too.")
@click.option("--all-case-figures", is_flag=True,
              help="Draw all of a case's figures in each case folder, finished ones too. By default a case leaves out "
                   "temperature_field.png, temperature_vs_time.png, melt_pool_vs_time.png, fused_region.png and "
                   "absorption_vs_depth.png, whose main content the sweep's figures show for every case. (A Slurm "
                   "batch's cases always draw all of theirs.)")
@click.option("--scheduler", type=click.Choice(["local", "slurm"]), default="local",
              help="local: a process pool here [default]; slurm: write a batch folder with a job-array script and submit it.")
@click.option("--partition", default=None, help="Slurm partition [default: the cluster's default].")
@click.option("--time", "time_limit", default="01:00:00", show_default=True, help="Slurm time limit per case.")
@click.option("--account", default=None, help="Slurm account.")
@click.option("--ranks", type=click.IntRange(min=1), default=1, show_default=True, help="MPI ranks per case (Slurm).")
@click.option("--dry-run", is_flag=True, help="Slurm: write the batch folder, do not submit.")
@SET_OPT
@click.option("--quiet", is_flag=True, help="No progress bars.")
def sweep(scene, power, speed, grids, out, jobs, force, all_case_figures, scheduler, partition, time_limit, account, ranks, dry_run, overrides, quiet):
    """Run a grid of cases (power x speed x ...) and write sweep.csv and comparison figures.

    Rerunning into the same folder skips finished cases and reruns failed or missing ones.
    Exit status 0 when every case succeeded, 1 otherwise. With --scheduler slurm: prints the
    job id; follow with `slswf status DIR`, `slswf collect DIR`, `slswf resubmit DIR`.
    """
    from . import api
    from . import sweeps as sweep_mod

    try:
        axes = sweep_mod.axes(power, speed, list(grids))
        points = sweep_mod.points(axes)
        scenes = sweep_mod.resolve(scene, list(overrides), points)
    except SceneError as e:
        _fail(e)
    if scheduler == "slurm":
        from .hpc import slurm

        out = Path(out or Path("batches") / scenes[0].name)
        try:
            opts = slurm.SlurmOptions(partition, time_limit, account, ranks).validate()
            batch = slurm.write_batch(scene, list(overrides), points, scenes, out, opts, progress=not quiet)
        except SceneError as e:
            _fail(e)
        click.echo(f"batch folder {batch}: {len(points)} cases; script {batch / 'submit.sh'}")
        if not dry_run:
            click.echo(f"submitted job {slurm.submit(batch)}")
        return
    try:
        result = api.sweep(scene, grid=dict(axes), out=out, overrides=list(overrides), jobs=jobs, force=force, progress=not quiet,
                           all_case_figures=all_case_figures)
    except SceneError as e:
        _fail(e)
    except Interrupted as e:
        click.echo(f"sweep stopped by a signal: {e}\nrun the same command again to continue (finished cases are kept; "
                   f"a case stopped while it ran continues from its checkpoint)", err=True)
        sys.exit(1)
    out, table = result.folder, result.table
    cols = ["power_W", "speed_m_s", "status", "peak_temperature_C", "fused_particles", "fused_area_m2", "energy_balance_error", "wall_time_s"]
    click.echo(table[cols].to_string(index=False))
    degraded = table[table["degraded_particles"].fillna(0) > 0]
    if len(degraded):
        click.echo(f"warning: {len(degraded)} case(s) heat particles above the degradation temperature: "
                   + ", ".join(f"{r.case_dir} ({int(r.degraded_particles)})" for r in degraded.itertuples()), err=True)
    click.echo(f"\n{out / 'sweep.csv'}; figures in {out / 'figures'}")
    sys.exit(0 if (table["status"] == "ok").all() else 1)


@main.command()
@SCENE_ARG
@click.option("--vary", default=None, metavar="KEY.PATH=V1,V2,...",
              help="Field and values, coarse to fine; the last is the reference [default: the time step at "
                   "0.9, 0.5, 0.25, 0.125, 0.0625 x its stable limit].")
@click.option("--out", type=click.Path(file_okay=False), default=None, help="Folder [default: converge/<scene name>].")
@SET_OPT
@click.option("--quiet", is_flag=True, help="No progress bars.")
def converge(scene, vary, out, overrides, quiet):
    """Refinement ladder: what accuracy costs in time (converge.csv, error_vs_cost.png)."""
    from . import converge as conv

    s = _load(scene, overrides)
    try:
        key, values = conv.ladder(scene, list(overrides), vary)
        out = Path(out or Path("converge") / s.name)
        table = conv.run(scene, list(overrides), key, values, out, progress=not quiet)
    except SceneError as e:
        _fail(e)
    except Interrupted as e:
        _stopped(e)
    click.echo(table.to_string(index=False))
    click.echo(f"\n{out / 'converge.csv'}; {out / 'error_vs_cost.png'}")


def _batch(path):
    from .hpc import slurm

    try:
        slurm.load_manifest(Path(path))
    except SceneError as e:
        _fail(e)
    return slurm


@main.command()
@click.argument("batch_dir", type=click.Path(file_okay=False))
def submit(batch_dir):
    """Submit a batch folder written with `sweep --scheduler slurm --dry-run` (its submit.sh)."""
    slurm = _batch(batch_dir)
    click.echo(f"submitted job {slurm.submit(Path(batch_dir))}")


@main.command()
@click.argument("batch_dir", type=click.Path(file_okay=False))
def status(batch_dir):
    """Per-case state of a Slurm batch: ok, failed, PENDING, RUNNING or missing. Exit 0 when all ok."""
    slurm = _batch(batch_dir)
    rows = slurm.status(Path(batch_dir))
    for r in rows:
        click.echo(f"{r['index']:>4}  {r['state']:<9} {r['job']:<12} {r['case']}" + (f"  ({r['error']})" if r["error"] else ""))
    counts = {}
    for r in rows:
        counts[r["state"]] = counts.get(r["state"], 0) + 1
    click.echo("  ".join(f"{k}: {v}" for k, v in sorted(counts.items())))
    sys.exit(0 if all(r["state"] == "ok" for r in rows) else 1)


@main.command()
@click.argument("batch_dir", type=click.Path(file_okay=False))
def collect(batch_dir):
    """sweep.csv and comparison figures of a Slurm batch, as a local sweep writes them."""
    slurm = _batch(batch_dir)
    table = slurm.collect(Path(batch_dir))
    click.echo(table[["power_W", "speed_m_s", "status", "peak_temperature_C", "fused_particles", "fused_area_m2"]].to_string(index=False))
    click.echo(f"\n{Path(batch_dir) / 'sweep.csv'}")
    sys.exit(0 if (table["status"] == "ok").all() else 1)


@main.command()
@click.argument("batch_dir", type=click.Path(file_okay=False))
def resubmit(batch_dir):
    """Submit the failed or missing cases of a Slurm batch again, as a new array over just those."""
    slurm = _batch(batch_dir)
    job, indices = slurm.resubmit(Path(batch_dir))
    if job is None:
        click.echo("nothing to resubmit: every case is ok, pending or running")
    else:
        click.echo(f"submitted job {job} for cases {','.join(map(str, indices))}")


@main.command()
@SCENE_ARG
@click.option("--engines", default="lammps,reference", show_default=True,
              help="Comma-separated: lammps (in-process LAMMPS), reference (numpy, the paper's equations), liggghts (LIGGGHTS 3.8).")
@click.option("--out", type=click.Path(file_okay=False), default=None, help="Folder [default: compare/<scene name>].")
@SET_OPT
@click.option("--quiet", is_flag=True, help="No progress bars.")
def compare(scene, engines, out, overrides, quiet):
    """Run several engines on the same scene and bed; write compare.csv and compare.png."""
    from . import compare as cmp

    s = _load(scene, overrides)
    try:
        names = cmp.parse_engines(engines)
        out = Path(out or Path("compare") / s.name)
        table = cmp.run(s, names, out, progress=not quiet)
    except SceneError as e:
        _fail(e)
    except Interrupted as e:
        _stopped(e)
    click.echo(table.drop(columns=["error"]).to_string(index=False))
    click.echo(f"\n{out / 'compare.csv'}; {out / 'compare.png'}")
    sys.exit(0 if (table["status"] == "ok").all() else 1)


@main.command()
@SCENE_ARG
@SET_OPT
def deck(scene, overrides):
    """Print the heating run's LAMMPS deck for SCENE (builds or reuses the cached bed)."""
    from .deck import run_deck

    _, model, ts = _prepare(scene, overrides)
    click.echo(run_deck(model, ts, __version__), nl=False)


@main.command()
@SCENE_ARG
@SET_OPT
def check(scene, overrides):
    """Validate SCENE and print the resolved scene, the effects (on/off), where the material values
    come from, the bed, the scan (tracks, beam-on and scan time, line energy P/v in J/m and for a
    hatch the area energy density P/(v h_s) in J/cm2), the layers of a build, the time-step limit
    of every enabled effect and an estimate of cost."""
    from . import stability
    from .effects import REGISTRY
    from .scene import SPECS

    s, model, ts = _prepare(scene, overrides)
    st = model.bed.info.get("stats", {})
    click.echo(s.to_toml())
    click.echo("# effects")
    for name, e in REGISTRY.items():
        click.echo(f"#   {'on ' if name in s.effects.enabled else 'off'} {name:<11} {e.doc}")
    mat = s.material
    if mat.preset != "none":
        click.echo(f"# material values of preset {mat.preset} (a value you set yourself has no source here)")
        for k, spec in SPECS["material"].items():
            src = spec.presets.get(mat.preset)
            if src is not None and getattr(mat, k) == src.value:
                click.echo(f"#   {k} = {src.value:g} {spec.unit}: {src.source}")
    click.echo(f"# bed: {model.bed.n} particles, packing {st.get('packing_fraction', float('nan')):.3f}, "
               f"coordination {st.get('mean_coordination', float('nan')):.2f}")
    if s.effects.conduction or s.effects.plate:
        c = model.calibration
        target = f", measured powder {c['powder_conductivity_W_mK']:.3g}" if c["powder_conductivity_W_mK"] else ""
        click.echo(f"# contact conductance: contact radius ratio {c['contact_radius_ratio']:.4g} (from {c['contact_radius_ratio_from']}); "
                   f"bed conductivity {c['network_conductivity_W_mK']:.3g} W/(m K) (network solve{target}; "
                   f"mean field {model.effective_conductivity():.3g})")
    if s.effects.laser:
        L = s.laser
        click.echo(f"# scan: {len(L.tracks)} track{'s' * (len(L.tracks) > 1)}, {L.path_length * 1e3:.4g} mm with the beam on for "
                   f"{L.on_time * 1e3:.4g} ms, {L.scan_time * 1e3:.4g} ms from the first start to the last end")
        energy = f"# energy input: line energy P/v = {L.power / L.speed:.4g} J/m"
        if L.pattern == "hatch" and len(L.tracks) > 1:
            energy += f", area energy density P/(v h_s) = {L.power / (L.speed * L.hatch_spacing) / 1e4:.4g} J/cm2 (Andrew number)"
        click.echo(energy)
    if s.layers.count > 1:
        from .layered import check_blade

        y = s.layers
        try:
            fastest = check_blade(s, model.bed)
        except SceneError as e:
            _fail(e)
        click.echo(f"# layers: {y.count}, each {y.thickness * 1e6:.4g} um (the blade's edge that far above the layer below), "
                   f"spread at {y.recoater_speed:g} m/s (this bed's contacts take at most {fastest:.3g} m/s), "
                   f"{y.interlayer_time:g} s of cooling between a layer's scan and the next; each layer is a case of its own "
                   f"(its limits and cost below are the first layer's)")
    click.echo("# time-step limits")
    click.echo("\n".join("# " + ln for ln in stability.table(ts).splitlines()))
    n, outputs = model.bed.n, len(ts.segments())
    wall = stability.estimated_wall(ts.steps, outputs, n)
    click.echo(f"# estimated cost: {n * ts.steps:.3g} particle-steps in {outputs} output{'s' if outputs != 1 else ''}, "
               f"about {wall:.2g} s wall on one core")


if __name__ == "__main__":
    main()
