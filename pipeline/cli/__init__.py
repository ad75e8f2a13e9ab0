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

One module per command (``run.py``, ``record.py``, ...), each with ``NAME`` (and ``ALIASES``),
``add_parser(subparsers)``, which adds the command and its arguments, and ``run(args) -> int``,
which calls the Python functions a program would (``pipeline.execution``, ``pipeline.analysis``,
``pipeline.audit``, ...), prints, and returns the exit code; the options several commands take are
in ``options.py``.  A new command is a new module here and one line in :data:`COMMAND_MODULES`
(its place there is its place in ``--help``).  This package prints; the library below it warns
and logs, and :func:`reporting` shows that while a command runs.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import sys
import threading
import warnings
from collections.abc import Callable, Iterator
from typing import NoReturn

from pipeline import __version__
from pipeline.cli import analyse, check, figures, record, replay, run, stage, sweep, view
from pipeline.cli.options import EPILOG
from pipeline.errors import PipelineWarning, PoilcError
from pipeline.resources import single_threaded_blas_by_default

#: the commands, in the order of ``--help``
COMMAND_MODULES = (run, record, sweep, analyse, figures, view, stage, check, replay)
#: command name or alias -> the function that executes it
COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    name: module.run for module in COMMAND_MODULES for name in (module.NAME, *module.ALIASES)
}


class _Parser(argparse.ArgumentParser):
    """argparse's parser, its usage errors in one line (``PROG: error: WHY; see PROG --help``), not
    the usage block and the error; exit code 2 as argparse's.  The commands' parsers are of this
    class too (``add_subparsers`` makes them of the parent's)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}; see {self.prog} --help\n")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="python -m pipeline",
        description="Koopman-based predictive optimal ILC (POILC): run the case study, log it to MCAP, "
        "and analyse, plot, view and replay the logs.",
        epilog=EPILOG,
    )
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMAND_MODULES:
        module.add_parser(sub)
    return p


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


class Terminated(KeyboardInterrupt):
    """SIGTERM (``kill``, systemd, docker, ``timeout``) while a command runs: it ends the command as
    Ctrl-C does (its temporary files removed, its helper processes closed, the lock released), with
    exit code 143."""


@contextlib.contextmanager
def terminated_as_interrupted() -> Iterator[None]:
    """While a command runs, SIGTERM raises :class:`Terminated` in this process (the main thread); a
    process forked from it meanwhile (a job pool's worker) takes SIGTERM's default action."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    me = os.getpid()

    def terminated(signum, frame) -> None:
        if os.getpid() != me:  # a forked child: end as SIGTERM ends a process
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            os.kill(os.getpid(), signal.SIGTERM)
            return
        raise Terminated

    previous = signal.signal(signal.SIGTERM, terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def main(argv: list[str] | None = None) -> int:
    single_threaded_blas_by_default()
    # the figures are drawn on matplotlib's Agg canvas, never through pyplot: the backend variable
    # is of no use here, and a value matplotlib does not know would make its import fail (also in
    # the helper processes, which import it ahead)
    os.environ.pop("MPLBACKEND", None)
    args = _parser().parse_args(argv)
    try:
        with reporting(), terminated_as_interrupted():
            return COMMANDS[args.command](args)
    except PoilcError as exc:  # the package's own errors (pipeline.errors draws the tree): one line
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    except BrokenPipeError:  # the reader of our output went away (e.g. `| head`): not an error of ours
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as exc:  # a file the user named or a directory we must write to
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except Terminated:
        print("terminated", file=sys.stderr)
        return 128 + signal.SIGTERM
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
