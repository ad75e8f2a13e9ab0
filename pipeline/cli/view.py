"""``view``: the rerun timeline of a run, written to RUN_DIR/run.rrd or streamed to a viewer."""

from __future__ import annotations

import argparse
from pathlib import Path

from pipeline.cli.options import EPILOG, add_connect, not_for_sweeps, path_arg

NAME = "view"
ALIASES: tuple[str, ...] = ()


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        NAME,
        help="write the rerun timeline RUN_DIR/run.rrd (and open it with --spawn)",
        description="Write RUN_DIR/run.rrd for the rerun viewer: a trial and a sample-time timeline, every design's "
        "signals, per-trial metrics and identified matrices.  Open it with `rerun RUN_DIR/run.rrd`.",
        epilog=EPILOG,
    )
    p.add_argument("run_dir", metavar="RUN_DIR", type=path_arg)
    p.add_argument(
        "--out",
        metavar="FILE",
        type=path_arg,
        help="the .rrd file to write (default RUN_DIR/run.rrd); a file already there is replaced only "
        "when it is a rerun recording",
    )
    p.add_argument("--spawn", action="store_true", help="open the viewer on the file when a display exists")
    add_connect(p, how="instead of writing the file, ")
    return p


def run(args: argparse.Namespace) -> int:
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

    not_for_sweeps(args.run_dir, "view")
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
