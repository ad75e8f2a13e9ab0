"""What several commands share: their common options, the path type, the epilog, and the check
that a command takes a run directory and not a sweep directory.

Each common option is added by a small function of its own (``add_params(parser)``, ...), called
by each command where the option belongs among its own; the help text is written here once, and a
command gives only the words that differ (what ``--set`` overrides, what ``--log-only`` keeps, ...).
An argparse parent parser (``parents=[...]``) would not do: it adds its options to a command before
the command's own, which would reorder the usage lines and help of ``run`` (``--out`` and
``--force | --resume`` come between ``--set`` and ``--no-progress``), ``sweep`` (``--seeds`` before
``--params``) and ``record`` (``--design`` first), and it shares one action, and so one help text,
between every command that takes it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

EPILOG = (
    "Exit codes: 0 success; 1 a design or a sweep's run failed, a replayed stage differs from its log, or "
    "check found a problem; 2 bad input."
)
STAGE_NAMES = ("identify", "design", "update")
#: where ``--connect`` without a URL streams to: the address a ``rerun`` viewer started with no arguments serves
VIEWER_URL = "rerun+http://127.0.0.1:9876/proxy"


def path_arg(value: str) -> Path:
    """A path argument: an empty one (``--out ''``) is refused, not read as the current directory."""
    if not value.strip():
        raise argparse.ArgumentTypeError("an empty path; name a file or directory")
    return Path(value)


def add_params(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--params", metavar="FILE", help="parameter file (default: ./params.yaml, else the built-in defaults)"
    )


def add_overrides(p: argparse.ArgumentParser, what: str = "") -> None:
    """``--set KEY=VALUE`` (repeatable) into ``args.overrides``; ``what`` says which parameters it overrides."""
    p.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        dest="overrides",
        help=f"override one parameter{what}; dotted KEY, YAML VALUE (repeatable), e.g. --set poilc.gamma=0.9",
    )


def add_no_progress(p: argparse.ArgumentParser, note: str = "") -> None:
    p.add_argument("--no-progress", action="store_true", help=f"no progress bar{note}")


def add_no_figures(p: argparse.ArgumentParser, what: str = "the figures") -> None:
    p.add_argument("--no-figures", action="store_true", help=f"do not draw {what}")


def add_no_view(p: argparse.ArgumentParser) -> None:
    p.add_argument("--no-view", action="store_true", help="do not write run.rrd")


def add_log_only(p: argparse.ArgumentParser, kept: str) -> None:
    """``--log-only``: write only ``kept`` (what the command writes besides the derived files)."""
    p.add_argument("--log-only", action="store_true", help=f"only {kept}: no tables, figures or run.rrd")


def add_connect(p: argparse.ArgumentParser, *, how: str, when: str = "", note: str = "") -> None:
    """``--connect [URL]`` (default :data:`VIEWER_URL`): ``how`` and ``when`` the timeline is streamed, and a ``note``."""
    p.add_argument(
        "--connect",
        metavar="URL",
        nargs="?",
        const=VIEWER_URL,
        help=f"{how}stream the timeline to the rerun viewer at URL{when} (default "
        f"{VIEWER_URL}; start one with: rerun){note}",
    )


def not_for_sweeps(path: Path, command: str) -> None:
    """Refuse a sweep directory as the RUN_DIR of ``command``, naming one of its runs instead."""
    from pipeline.store.sweeps import is_sweep

    if is_sweep(path):
        from pipeline.errors import RunDirError

        raise RunDirError(f"{path}: is a sweep directory; {command} takes one of its runs, e.g. {path}/seed-0000")
