"""``record``: a trial measured on the machine becomes the next trial of a campaign.

It records through the Python API a rig script uses, :meth:`pipeline.campaign.Campaign.record`,
printing what was recorded from its ``on_recorded`` hook (before the tables, figures and timeline
are written) and what to do next."""

from __future__ import annotations

import argparse
import sys

from pipeline.cli.options import add_connect, add_log_only, add_no_figures, add_no_view, path_arg

NAME = "record"
ALIASES: tuple[str, ...] = ()


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        NAME,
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
    p.add_argument("run_dir", metavar="CAMPAIGN_DIR", type=path_arg, help="the campaign's run directory")
    p.add_argument(
        "file", metavar="FILE", type=path_arg, help="the measured trial: .csv, .mcap, or a ROS 2 bag directory"
    )
    p.add_argument(
        "--design", metavar="D", help="the design the trial was run with (needed when the campaign has several)"
    )
    add_no_figures(p)
    add_no_view(p)
    add_log_only(p, "the log, the manifest and the next input")
    add_connect(p, how="also ", when=" after the trial", note="; checked before anything is recorded")
    return p


def run(args: argparse.Namespace) -> int:
    from pipeline.campaign import Campaign
    from pipeline.execution.recording import next_steps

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
        for line in result.notes:  # a bag's: the clock its signals were timed by
            print(line)
        shown = ", ".join(f"{j}: {v:.4g}" for j, v in list(enumerate(result.rmse))[-5:])
        print(
            f"RMSE by trial ({len(result.rmse)} of {result.trials}): {'..., ' if len(result.rmse) > 5 else ''}{shown}"
        )

    campaign = Campaign(args.run_dir)
    result = campaign.record(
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
        print(next_steps(args.run_dir, result.design, k + 1, len(campaign.designs) > 1))
    return 0
