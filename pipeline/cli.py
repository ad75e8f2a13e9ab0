"""Command line: ``python -m pipeline COMMAND ...`` (see ``--help`` of each command).

Commands: ``run`` (simulate and log, then analyse, figures and view; ``--resume``
continues an interrupted run; with ``plant.name: external`` it starts a campaign on a machine),
``record`` (a campaign's next measured trial), ``sweep`` (one run per seed and grid point on
Dask), ``analyse`` (tables and bound checks from the logs; statistics of a
sweep), ``figures``, ``view`` (rerun), ``stage`` (re-run one stage from its
logged inputs), ``replay`` (every stage) and ``check`` (verify a run or sweep directory).

Exit codes: 0 success; 1 a result is not what it should be (a design failed
during the run, a replayed stage differs from its log, check found a problem); 2 bad input
(parameters, files, run directory, damaged logs), reported in one line.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import sys
import warnings
from collections.abc import Iterator
from pathlib import Path

from pipeline import __version__
from pipeline.cores import single_threaded_blas_by_default
from pipeline.errors import PipelineError, PipelineWarning
from stages.errors import StageError

EPILOG = (
    "Exit codes: 0 success; 1 a design or a sweep's run failed, a replayed stage differs from its log, or "
    "check found a problem; 2 bad input."
)
STAGE_NAMES = ("identify", "design", "update")


def _path(value: str) -> Path:
    """A path argument: an empty one (``--out ''``) is refused, not read as the current directory."""
    if not value.strip():
        raise argparse.ArgumentTypeError("an empty path; name a file or directory")
    return Path(value)


def _overrides(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        dest="overrides",
        help=f"override one parameter{what}; dotted KEY, YAML VALUE (repeatable), e.g. --set poilc.gamma=0.9",
    )


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m pipeline",
        description="Koopman-based predictive optimal ILC (POILC): run the case study, log it to MCAP, "
        "and analyse, plot, view and replay the logs.",
        epilog=EPILOG,
    )
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = sub.add_parser(
        "run",
        help="run every design of params.yaml, log it, then analyse, draw and view it",
        description="Run the designs listed in the parameters for `trials` trials each, logging every "
        "artifact to RUN_DIR/<design>.mcap and writing RUN_DIR/manifest.json; then (unless told not to) "
        "write the analysis tables (metrics/samples/bounds.parquet), the figures (RUN_DIR/figures/*.png) "
        "and the rerun timeline (RUN_DIR/run.rrd), and print RMSE per design.  With --set plant.name=external "
        "(and plant.n, plant.l, plant.m) it starts a campaign on a machine instead: it writes the first input "
        "RUN_DIR/inputs/<design>/u_0000.csv and stops; `record` adds each measured trial (docs/rig.md).",
        epilog=EPILOG,
    )
    run.add_argument(
        "--params", metavar="FILE", help="parameter file (default: ./params.yaml, else the built-in defaults)"
    )
    _overrides(run, "")
    run.add_argument(
        "--out",
        metavar="DIR",
        type=lambda v: str(_path(v)),
        help="run directory (same as --set out=DIR; default data/runs/paper)",
    )
    again = run.add_mutually_exclusive_group()
    again.add_argument(
        "--force",
        action="store_true",
        help="replace an existing run directory (only one holding nothing but a run's own files)",
    )
    again.add_argument(
        "--resume",
        action="store_true",
        help="continue the interrupted run in the run directory after the last complete trial of each "
        "design (the parameters must be the run's, except trials, which may grow: --set trials=K2 "
        "extends a finished run)",
    )
    run.add_argument(
        "--no-progress", action="store_true", help="no progress bar (it is off anyway when stderr is not a terminal)"
    )
    run.add_argument("--no-figures", action="store_true", help="do not draw the figures")
    run.add_argument("--no-view", action="store_true", help="do not write run.rrd")
    run.add_argument(
        "--log-only", action="store_true", help="only the logs and the manifest: no tables, figures or run.rrd"
    )

    rc = sub.add_parser(
        "record",
        help="record a trial measured on the machine as the next trial of a campaign",
        description="Record the measured trial in FILE (a .csv, a ROS 2 bag's .mcap file or its directory) as the "
        "next trial of DESIGN in the campaign CAMPAIGN_DIR (started with `run --set plant.name=external ...`): "
        "check it, log it with its provenance (file name, SHA-256, topics, time span), identify, design and "
        "update, write the next input CAMPAIGN_DIR/inputs/DESIGN/u_KKKK.csv (and .npy), then the tables, figures "
        "and timeline; print the RMSE so far and what to do next.  A file already recorded, out of order, or not "
        "a measured trial of this campaign is refused and nothing changes.  See docs/rig.md.",
        epilog="Exit codes: 0 recorded (or the campaign completed); 1 the design's stages failed on this trial; "
        "2 bad input (the file, the campaign directory), nothing recorded.",
    )
    rc.add_argument("run_dir", metavar="CAMPAIGN_DIR", type=_path, help="the campaign's run directory")
    rc.add_argument(
        "file", metavar="FILE", type=_path, help="the measured trial: .csv, .mcap, or a ROS 2 bag directory"
    )
    rc.add_argument(
        "--design", metavar="D", help="the design the trial was run with (needed when the campaign has several)"
    )
    rc.add_argument("--no-figures", action="store_true", help="do not draw the figures")
    rc.add_argument("--no-view", action="store_true", help="do not write run.rrd")
    rc.add_argument(
        "--log-only",
        action="store_true",
        help="only the log, the manifest and the next input: no tables, figures or run.rrd",
    )
    rc.add_argument(
        "--connect",
        metavar="URL",
        nargs="?",
        const="rerun+http://127.0.0.1:9876/proxy",
        help="also stream the timeline to the rerun viewer at URL after the trial (default "
        "rerun+http://127.0.0.1:9876/proxy; start one with: rerun); checked before anything is recorded",
    )

    sw = sub.add_parser(
        "sweep",
        help="one independent run per seed (and grid point) on Dask, then their statistics",
        description="Run the parameters (params.yaml's sweep section, overridden by these options) once per seed, "
        "and per point of the --grid product, each run in SWEEP_DIR/[POINT/]seed-NNNN with spawn_key [i] below the "
        "root seed, on a local Dask cluster (one worker per core) or the one at --scheduler.  A failed run is "
        "recorded in SWEEP_DIR/sweep.json and does not stop the others; running the same sweep again runs only what "
        "is missing.  Then write the statistics (sweep_*.parquet) and the figures (SWEEP_DIR/figures).",
        epilog=EPILOG,
    )
    sw.add_argument("--seeds", type=int, metavar="N", help="runs per grid point (default: sweep.seeds)")
    sw.add_argument(
        "--params", metavar="FILE", help="parameter file (default: ./params.yaml, else the built-in defaults)"
    )
    _overrides(sw, " of every run")
    sw.add_argument(
        "--grid",
        metavar="KEY=V1,V2,...",
        action="append",
        default=None,
        help="run every value of a parameter (repeatable: the Cartesian product); replaces sweep.grid",
    )
    sw.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="the Dask scheduler to use, e.g. tcp://10.0.0.5:8786 "
        "(its workers must see the sweep directory); default a local cluster",
    )
    sw.add_argument(
        "--workers", type=int, metavar="N", help="size of the local cluster (default: sweep.workers, else one per core)"
    )
    sw.add_argument("--out", metavar="DIR", type=_path, help="sweep directory (default: sweep.out, data/sweeps/seeds)")
    sw.add_argument(
        "--force",
        action="store_true",
        help="replace a sweep directory that holds another sweep (only one holding nothing but the sweep's own files)",
    )
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")
    sw.add_argument("--no-figures", action="store_true", help="do not draw the sweep figures")

    an = sub.add_parser(
        "analyse",
        aliases=["analyze"],
        help="metrics, modelling error and bound checks from the logs alone",
        description="Read RUN_DIR's logs (never the simulator), write RUN_DIR/metrics.parquet (design x trial), "
        "samples.parquet (design x trial x sample) and bounds.parquet (design x convergence-theorem check), "
        "and print a summary.  What it computed is kept in RUN_DIR/<design>.cache.npz, keyed by each logged "
        "trial's SHA-256: a log that has grown since (an extended run, a campaign's record) is analysed only where "
        "it is new; deleting the cache changes no result.  The bound checks form the products of spans of up to "
        "analysis.horizon trials (default 100) and bound longer ones above, saying so in the report.  Given a sweep "
        "directory, combine its runs' tables into per design x trial statistics "
        "(sweep_metrics/sweep_bounds/sweep_runs.parquet).",
        epilog=EPILOG,
    )
    an.add_argument("run_dir", metavar="RUN_DIR", type=_path, help="a run directory, or a sweep directory")
    an.add_argument(
        "--format",
        choices=("table", "json"),
        default="table",
        help="table (readable summary, default) or json (the per-trial rows as a JSON array on stdout, nothing else)",
    )
    an.add_argument(
        "--bounds",
        action="store_true",
        help="print the bound-check report of Theorems 4.1 and 4.2 (every hypothesis, holds or fails, with its margin)",
    )

    fg = sub.add_parser(
        "figures",
        help="draw fig2-fig6 of the paper and the bound-check figure",
        description="Draw PNG figures under RUN_DIR/figures/ from the analysis tables (built from the logs if missing); "
        "for a sweep directory, fig6 and fig5 with median lines and inter-quartile bands, and for a one-parameter "
        "grid fig_grid_rmse.png (the RMSE at trials 20 and the last against the parameter).",
        epilog=EPILOG,
    )
    fg.add_argument("run_dir", metavar="RUN_DIR", type=_path, help="a run directory, or a sweep directory")
    fg.add_argument(
        "--out",
        metavar="DIR",
        type=_path,
        help="directory for the PNG files (default RUN_DIR/figures); a file there by a figure's name "
        "is replaced only when it is a PNG",
    )

    vw = sub.add_parser(
        "view",
        help="write the rerun timeline RUN_DIR/run.rrd (and open it with --spawn)",
        description="Write RUN_DIR/run.rrd for the rerun viewer: a trial and a sample-time timeline, every design's "
        "signals, per-trial metrics and identified matrices.  Open it with `rerun RUN_DIR/run.rrd`.",
        epilog=EPILOG,
    )
    vw.add_argument("run_dir", metavar="RUN_DIR", type=_path)
    vw.add_argument(
        "--out",
        metavar="FILE",
        type=_path,
        help="the .rrd file to write (default RUN_DIR/run.rrd); a file already there is replaced only "
        "when it is a rerun recording",
    )
    vw.add_argument("--spawn", action="store_true", help="open the viewer on the file when a display exists")
    vw.add_argument(
        "--connect",
        metavar="URL",
        nargs="?",
        const="rerun+http://127.0.0.1:9876/proxy",
        help="instead of writing the file, stream the timeline to the rerun viewer at URL (default "
        "rerun+http://127.0.0.1:9876/proxy; start one with: rerun)",
    )

    st = sub.add_parser(
        "stage",
        help="re-run one stage of one trial from its logged inputs and compare",
        description="Decode the logged inputs of STAGE for trial --trial of design --design, run the stage again "
        "with the run's parameters (and --set overrides) and report whether the output equals the logged one bit "
        "for bit, or how far it is from it.",
        epilog="Exit codes: 0 identical (or, with --set, replayed and compared); 1 differs without --set; 2 bad input.",
    )
    st.add_argument("stage", choices=STAGE_NAMES, metavar="STAGE", help="identify, design or update")
    st.add_argument("run_dir", metavar="RUN_DIR", type=_path)
    st.add_argument("--design", required=True, help="design name, e.g. poilc")
    st.add_argument("--trial", required=True, type=int, help="trial index k")
    _overrides(st, " for the replayed stage (e.g. --set poilc.solver=iteration)")

    ck = sub.add_parser(
        "check",
        help="verify a run directory: files readable, checksums, trial sequence, manifest",
        description="Verify RUN_DIR without changing it: the manifest, every log (all checksums, trials in "
        "sequence, as many as the manifest says, finished), and the derived files (tables, figures, run.rrd: "
        "of the right kind and schema, and made from these logs), links or foreign files in the directory. "
        "With --against OTHER_RUN, also compare the decoded logs of the two runs bit for bit (and warn when "
        "they were made in different environments).",
        epilog="Exit codes: 0 no problem (warnings allowed); 1 a problem found; 2 no such run directory.",
    )
    ck.add_argument(
        "run_dir", metavar="RUN_DIR", type=_path, help="a run directory, or a sweep directory (each run checked)"
    )
    ck.add_argument("--against", metavar="OTHER_RUN", type=_path, help="a run to compare the decoded logs with")
    ck.add_argument("--quiet", "-q", action="store_true", help="print only warnings and problems")

    rp = sub.add_parser(
        "replay",
        help="reproducibility audit: replay every stage of every trial and compare bit for bit",
        description="Replay every stage of every trial of every design of RUN_DIR from its logged inputs; "
        "print one line per design and a verdict; exit 1 on any mismatch.",
        epilog=EPILOG,
    )
    rp.add_argument("run_dir", metavar="RUN_DIR", type=_path)
    rp.add_argument("--design", action="append", dest="designs", metavar="D", help="only this design (repeatable)")
    return p


def cmd_run(args) -> int:
    from pipeline.analysis.report import rmse_summary
    from pipeline.config import EXTERNAL, load_config
    from pipeline.execution.postrun import run_and_derive

    # --out as a JSON string (valid YAML): the path exactly as given, never read as YAML (`#`, `~`, newlines)
    overrides = list(args.overrides) + ([f"out={json.dumps(args.out)}"] if args.out else [])
    config, source = load_config(args.params, overrides)
    if config.plant.name == EXTERNAL:
        return _start_campaign(args, config, source)
    manifest, tables = run_and_derive(
        config,
        source,
        force=args.force,
        resume=args.resume,
        show_progress=not args.no_progress,
        derive=not args.log_only,
        figures=not args.no_figures,
        view=not args.no_view,
        on_run_done=lambda: print(f"run directory: {config.out}  ({source})"),
    )
    if tables is not None and len(tables.metrics):
        print(rmse_summary(tables.metrics))
    errors = [entry.error for entry in manifest.designs.values() if entry.error]
    for message in errors:
        print(f"error: {message}", file=sys.stderr)
    return 1 if errors else 0


def _start_campaign(args, config, source: str) -> int:
    from pipeline.errors import UserError
    from pipeline.execution.recording import next_steps, start

    if args.resume:
        raise UserError(
            f"{config.out}: --resume continues a simulated run; a campaign (plant.name: external) "
            "continues with python -m pipeline record"
        )
    manifest = start(config, source, force=args.force)
    names = list(manifest.designs)
    print(f"campaign directory: {config.out}  ({source})")
    print(
        f"  {', '.join(names)}: {config.trials} trials each of N = {config.N} samples (dt = {config.plant.dt:g} s), "
        f"n = {config.plant.n} measured states, l = {config.plant.l} inputs, m = {config.plant.m} outputs"
    )
    for name in names:
        print(next_steps(Path(config.out), name, 0, len(names) > 1))
    return 0


def cmd_record(args) -> int:
    from pipeline.execution.recording import next_steps, record_and_derive

    def recorded(result) -> None:  # printed before the tables, figures and timeline are written
        for line in result.repaired:
            print(f"repaired: {line}")
        k = result.trial
        if result.error:
            return
        if result.completed_interrupted:
            print(
                f"trial {k} of {result.design!r} was recorded from this file by a record that was interrupted; "
                "completed it"
            )
        else:
            print(f"recorded trial {k} of {result.design!r} from {args.file}")
        shown = ", ".join(f"{j}: {v:.4g}" for j, v in list(enumerate(result.rmse))[-5:])
        print(
            f"RMSE by trial ({len(result.rmse)} of {result.trials}): {'..., ' if len(result.rmse) > 5 else ''}{shown}"
        )

    result = record_and_derive(
        args.run_dir,
        args.file,
        args.design,
        derive=not args.log_only,
        figures=not args.no_figures,
        view=not args.no_view,
        connect=args.connect,
        on_recorded=recorded,
    )
    k = result.trial
    if result.error:
        print(f"error: {result.error}", file=sys.stderr)
        print(f"design {result.design!r} failed on trial {k + 1}; its {k + 1} earlier trials stay in the log")
        return 1
    if result.complete:
        print(
            f"campaign complete: {result.trials} of {result.trials} trials of {result.design!r} recorded; "
            f"analyse, figures, view, replay and check take {args.run_dir}"
        )
    else:
        from pipeline.store.manifest import read_manifest

        several = len(read_manifest(args.run_dir).designs) > 1
        print(next_steps(args.run_dir, result.design, k + 1, several))
    return 0


def cmd_sweep(args) -> int:
    from pipeline.config import load_sweep_params
    from pipeline.execution.sweep import parse_grid, plan_sweep, run_sweep

    defaults = load_sweep_params(args.params)
    grid = parse_grid(args.grid) if args.grid is not None else defaults.grid
    seeds = args.seeds if args.seeds is not None else defaults.seeds
    if seeds < 1:
        from pipeline.errors import ConfigError

        raise ConfigError(f"--seeds {seeds}: at least one seed is needed")
    workers = args.workers if args.workers is not None else defaults.workers
    if workers is not None and workers < 1:
        from pipeline.errors import ConfigError

        raise ConfigError(f"--workers {workers}: at least one worker is needed")
    if workers is not None and args.scheduler is None:
        from pipeline.cores import cores
        from pipeline.errors import ConfigError

        if workers > cores():
            raise ConfigError(
                f"--workers {workers}: a local cluster has at most {cores()} here (one single-threaded "
                "worker per core: more only compete for the cores and each takes memory)"
            )
    out = args.out if args.out is not None else Path(defaults.out)
    plan = plan_sweep(args.params, list(args.overrides), grid, seeds, out)
    _require_dask()
    result = run_sweep(
        plan, scheduler=args.scheduler, workers=workers, force=args.force, show_progress=not args.no_progress
    )
    ran = result.total - result.skipped
    print(
        f"sweep directory: {result.out}  ({result.total} runs: {result.skipped} already complete, {ran} run "
        f"on {result.workers or '-'} worker(s) in {result.seconds:.1f} s)"
    )
    for name, error in result.failed.items():
        print(f"failed: {name}: {error}", file=sys.stderr)
    _sweep_products(result.out, figures=not args.no_figures)
    return 1 if result.failed else 0


def _require_dask() -> None:
    import importlib.util

    if importlib.util.find_spec("distributed") is None:
        from pipeline.errors import UserError

        raise UserError(
            "sweep needs Dask distributed: pip install 'dask[distributed]' (it is a dependency of this "
            "package; reinstall it with pip install -e .)"
        )


def _sweep_products(sweep_dir: Path, figures: bool = True):
    from pipeline.analysis.report import sweep_summary
    from pipeline.analysis.sweep_stats import aggregate, write_sweep_tables
    from pipeline.store.sweeps import writing_to_sweep

    with writing_to_sweep(sweep_dir):
        tables = aggregate(sweep_dir)
        write_sweep_tables(sweep_dir, tables)
        print(f"tables: {sweep_dir}/{{sweep_metrics,sweep_bounds,sweep_runs}}.parquet")
        if figures and tables.metrics.height:
            from pipeline.outputs.figures import draw_sweep_figures

            paths = draw_sweep_figures(tables.metrics, Path(sweep_dir) / "figures", _sweep_grid(sweep_dir))
            print(f"figures: {len(paths)} PNG files in {Path(sweep_dir) / 'figures'}")
    print(sweep_summary(tables))
    return tables


def _sweep_grid(sweep_dir: Path) -> dict[str, dict]:
    """Each grid point's parameter values, ``{point: {key: value}}``, from the sweep's record."""
    from pipeline.store.sweeps import read_sweep

    return {e.get("point", ""): e.get("grid") or {} for e in read_sweep(sweep_dir)["runs"].values()}


def _not_for_sweeps(path: Path, command: str) -> None:
    from pipeline.store.sweeps import is_sweep

    if is_sweep(path):
        from pipeline.errors import RunDirError

        raise RunDirError(f"{path}: is a sweep directory; {command} takes one of its runs, e.g. {path}/seed-0000")


def cmd_analyse(args) -> int:
    from pipeline.analysis.report import bounds_report, json_rows, run_summary
    from pipeline.analysis.tables import analyse, write_tables
    from pipeline.store.rundir import writing_to
    from pipeline.store.sweeps import is_sweep

    if is_sweep(args.run_dir):
        return _analyse_sweep(args)
    with writing_to(args.run_dir):
        tables = analyse(args.run_dir)
        write_tables(args.run_dir, tables)
    if args.format == "json":
        json.dump(json_rows(tables.metrics), sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
        return 0
    if args.bounds:
        print(bounds_report(tables.bounds.to_dicts()))
        return 0
    print(run_summary(tables))
    print(
        f"\ntables written: {args.run_dir}/{{metrics,samples,bounds}}.parquet; "
        "`--bounds` prints the bound-check report, `--format json` every row"
    )
    return 0


def _analyse_sweep(args) -> int:
    from pipeline.analysis.report import json_rows, sweep_summary
    from pipeline.analysis.sweep_stats import aggregate, write_sweep_tables
    from pipeline.store.sweeps import writing_to_sweep

    with writing_to_sweep(args.run_dir):
        tables = aggregate(args.run_dir)
        write_sweep_tables(args.run_dir, tables)
    if args.format == "json":
        json.dump(json_rows(tables.bounds if args.bounds else tables.metrics), sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
        return 0
    print(sweep_summary(tables))
    print(f"\ntables written: {args.run_dir}/{{sweep_metrics,sweep_bounds,sweep_runs}}.parquet")
    return 0


def cmd_figures(args) -> int:
    from pipeline.analysis.tables import load_tables
    from pipeline.outputs.figures import draw_figures
    from pipeline.store.rundir import (
        FIGURE_FILES,
        FIGURES_DIR,
        PNG_MAGIC,
        refuse_output_inside_a_run,
        refuse_replacing_other_files,
        sources_digest,
        writing_to,
    )
    from pipeline.store.sweeps import SWEEP_FIGURES, is_sweep

    if is_sweep(args.run_dir):
        from pipeline.analysis.sweep_stats import load_sweep_tables
        from pipeline.outputs.figures import draw_sweep_figures
        from pipeline.store.sweeps import writing_to_sweep

        if args.out is not None:
            refuse_output_inside_a_run(args.out, Path(args.run_dir) / FIGURES_DIR)
            refuse_replacing_other_files([Path(args.out) / name for name in SWEEP_FIGURES], PNG_MAGIC, "a PNG image")
        with writing_to_sweep(args.run_dir):
            paths = draw_sweep_figures(
                load_sweep_tables(args.run_dir).metrics,
                args.out or Path(args.run_dir) / "figures",
                _sweep_grid(args.run_dir),
            )
        for path in paths:
            print(path)
        return 0
    if args.out is not None:
        refuse_output_inside_a_run(args.out, Path(args.run_dir) / FIGURES_DIR)
        refuse_replacing_other_files([Path(args.out) / name for name in FIGURE_FILES], PNG_MAGIC, "a PNG image")
    with writing_to(args.run_dir):
        tables = load_tables(args.run_dir)
        out = args.out or Path(args.run_dir) / FIGURES_DIR
        paths = draw_figures(tables.metrics, tables.samples, tables.bounds, out, sources=sources_digest(args.run_dir))
    for path in paths:
        print(path)
    return 0


def cmd_view(args) -> int:
    from pipeline.analysis.tables import load_tables
    from pipeline.execution.postrun import write_view
    from pipeline.outputs.viewer import spawn_viewer
    from pipeline.store.rundir import (
        RRD_FILE,
        RRD_MAGIC,
        refuse_output_inside_a_run,
        refuse_replacing_other_files,
        writing_to,
    )

    _not_for_sweeps(args.run_dir, "view")
    if args.connect:
        from pipeline.outputs.timeline import probe_viewer, stream_view

        probe_viewer(args.connect)
        with writing_to(args.run_dir):
            address = stream_view(args.run_dir, load_tables(args.run_dir).metrics, args.connect)
        print(f"streamed {args.run_dir} to the rerun viewer at {address}")
        return 0
    if args.out is not None:
        refuse_output_inside_a_run(args.out, Path(args.run_dir) / RRD_FILE)
        refuse_replacing_other_files([args.out], RRD_MAGIC, "a rerun recording")
    with writing_to(args.run_dir):
        path = write_view(args.run_dir, load_tables(args.run_dir).metrics, args.out)
    print(f"wrote {path}")
    if args.spawn:
        print(spawn_viewer(path).message)
    else:
        print(f"open it with: rerun {path}")
    return 0


def cmd_stage(args) -> int:
    from pipeline.audit.replay import stage

    _not_for_sweeps(args.run_dir, "stage")
    result = stage(args.run_dir, args.stage, args.design, args.trial, args.overrides)
    print(result.describe())
    if not result.equal and not result.error:
        for f in result.fields:
            mark = "=" if f.equal else "≠"
            detail = f"max |diff| {f.max_abs:.3g}, relative {f.max_rel:.3g}" if f.max_abs is not None else f.note
            print(f"  {mark} {f.field}" + (f": {detail}" if not f.equal else ""))
    if result.error:
        return 1
    return 0 if result.equal or args.overrides else 1


def cmd_replay(args) -> int:
    from pipeline.audit.replay import replay

    _not_for_sweeps(args.run_dir, "replay")
    results = replay(args.run_dir, args.designs)
    bad = [r for r in results if not r.equal]
    for design in dict.fromkeys(r.design for r in results):
        mine = [r for r in results if r.design == design]
        wrong = [r for r in mine if not r.equal]
        trials = len({r.trial for r in mine})
        print(
            f"{design}: {trials} trials x {len(STAGE_NAMES)} stages: "
            + ("identical bit for bit" if not wrong else f"{len(wrong)} differ")
        )
    for r in bad[:20]:
        print(f"  {r.describe()}")
    if len(bad) > 20:
        print(f"  ... and {len(bad) - 20} more")
    if bad:
        print(f"replay: MISMATCH in {len(bad)} of {len(results)} stage outputs")
        return 1
    if not results:
        print("replay: no complete trial to replay")
        return 0
    print(f"replay: all {len(results)} stage outputs identical bit for bit")
    return 0


def cmd_check(args) -> int:
    from pipeline.audit.check import check, check_sweep, compare_runs
    from pipeline.store.sweeps import is_sweep

    if is_sweep(args.run_dir):
        if args.against is not None:
            from pipeline.errors import UserError

            raise UserError("check --against compares two runs, not sweep directories")
        findings = check_sweep(args.run_dir)
    else:
        findings = check(args.run_dir)
    if args.against is not None:
        if not Path(args.against).is_dir():
            from pipeline.errors import RunDirError

            raise RunDirError(f"{args.against}: run directory not found")
        try:
            findings += compare_runs(args.run_dir, args.against)
        except PipelineError as exc:
            from pipeline.audit.check import Finding

            findings.append(Finding("problem", f"cannot compare: {exc}"))
    for finding in findings:
        if finding.level != "ok" or not args.quiet:
            print(finding)
    problems = sum(f.level == "problem" for f in findings)
    warnings = sum(f.level == "warning" for f in findings)
    print(f"check: {problems} problem(s), {warnings} warning(s)")
    return 1 if problems else 0


COMMANDS = {
    "check": cmd_check,
    "record": cmd_record,
    "run": cmd_run,
    "sweep": cmd_sweep,
    "analyse": cmd_analyse,
    "analyze": cmd_analyse,
    "figures": cmd_figures,
    "view": cmd_view,
    "stage": cmd_stage,
    "replay": cmd_replay,
}


@contextlib.contextmanager
def reporting() -> Iterator[None]:
    """While a command runs, the library's reports reach the terminal: each
    :class:`~pipeline.errors.PipelineWarning` as ``warning: MESSAGE`` on standard error (every
    time, not once per place), the ``pipeline`` loggers' INFO messages as they are on standard
    output (the streams of the moment: a caller's redirection holds).  A program that imports
    the package sees the warnings as Python shows them and no INFO unless it configures logging."""
    logger = logging.getLogger("pipeline")
    handler = logging.StreamHandler(sys.stdout)
    handler.setFormatter(logging.Formatter("%(message)s"))
    level, propagate = logger.level, logger.propagate
    shown = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None) -> None:
        if issubclass(category, PipelineWarning):
            print(f"warning: {message}", file=sys.stderr)
        else:
            shown(message, category, filename, lineno, file, line)

    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    logger.propagate = False
    with warnings.catch_warnings():
        warnings.simplefilter("always", PipelineWarning)
        warnings.showwarning = show
        try:
            yield
        finally:
            handler.flush()
            logger.removeHandler(handler)
            logger.setLevel(level)
            logger.propagate = propagate


def main(argv: list[str] | None = None) -> int:
    single_threaded_blas_by_default()
    # the figures are drawn on matplotlib's Agg canvas, never through pyplot: the backend variable
    # is of no use here, and a value matplotlib does not know would make its import fail (also in
    # the helper processes, which import it ahead)
    os.environ.pop("MPLBACKEND", None)
    args = _parser().parse_args(argv)
    try:
        with reporting():
            return COMMANDS[args.command](args)
    except (PipelineError, StageError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return getattr(exc, "exit_code", 1)
    except BrokenPipeError:  # the reader of our output went away (e.g. `| head`): not an error of ours
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as exc:  # a file the user named or a directory we must write to
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
