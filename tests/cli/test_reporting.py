"""The library reports through ``warnings`` and ``logging``; the command line prints the reports.

A program that imports the package gets :class:`~pipeline.errors.PipelineWarning` as Python
warnings and no INFO output; while a command runs (:func:`pipeline.cli.reporting`), each warning
is one line ``warning: MESSAGE`` on standard error, every time, and INFO lines go to standard
output as they are.
"""

from __future__ import annotations

import contextlib
import io
import logging
import warnings

import pytest

from pipeline.cli import reporting
from pipeline.errors import PipelineWarning
from tests.helpers import cli


def _report() -> None:
    logging.getLogger("pipeline.execution.postrun").info("tables: somewhere")
    warnings.warn("a derived file rebuilt", PipelineWarning, stacklevel=1)


def test_while_a_command_runs_warnings_go_to_stderr_every_time_and_info_to_stdout():
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        for _ in range(2):  # the same warning from the same line, twice: printed twice
            with reporting():
                _report()
    assert out.getvalue() == "tables: somewhere\n" * 2
    assert err.getvalue() == "warning: a derived file rebuilt\n" * 2
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), reporting():
        for _ in range(3):  # within one command, from one line: Python's default would show it once
            _report()
    assert err.getvalue() == "warning: a derived file rebuilt\n" * 3


def test_other_warnings_go_to_the_handler_there_was():
    seen = []
    before = warnings.showwarning
    warnings.showwarning = lambda message, category, *rest, **kw: seen.append((str(message), category))
    try:
        err = io.StringIO()
        with contextlib.redirect_stderr(err), reporting():
            warnings.warn_explicit("not ours", RuntimeWarning, "somefile.py", 7)
    finally:
        warnings.showwarning = before
    assert seen == [("not ours", RuntimeWarning)] and err.getvalue() == ""


def test_outside_a_command_the_library_only_warns_and_logs(caplog):
    out, err = io.StringIO(), io.StringIO()
    with (
        contextlib.redirect_stdout(out),
        contextlib.redirect_stderr(err),
        caplog.at_level(logging.INFO, logger="pipeline"),
        pytest.warns(PipelineWarning, match="^a derived file rebuilt$"),
    ):
        _report()
    assert out.getvalue() == "" and err.getvalue() == ""
    assert [r.getMessage() for r in caplog.records] == ["tables: somewhere"]


def test_reporting_leaves_the_logger_and_the_warning_filters_as_they_were():
    logger = logging.getLogger("pipeline")
    before = (logger.level, logger.propagate, list(logger.handlers), warnings.showwarning, list(warnings.filters))
    with reporting():
        assert logger.level == logging.INFO and not logger.propagate
    after = (logger.level, logger.propagate, list(logger.handlers), warnings.showwarning, list(warnings.filters))
    assert after == before


def test_a_command_prints_a_library_warning_as_one_line(tmp_path):
    # a run whose table is unreadable: figures rebuilds the tables from the logs, warning
    done = cli("run", "--out", tmp_path / "run", "--set", "trials=2", "--set", "N=20", "--no-figures", "--no-view")
    assert done.returncode == 0, done.stderr
    (tmp_path / "run" / "samples.parquet").write_bytes(b"")
    done = cli("figures", tmp_path / "run")
    assert done.returncode == 0, done.stderr
    lines = [line for line in done.stderr.splitlines() if line.startswith("warning: ")]
    assert (
        len(lines) == 1 and "samples.parquet" in lines[0] and lines[0].endswith("rebuilding the tables from the logs")
    )
