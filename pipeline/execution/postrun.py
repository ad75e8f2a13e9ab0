"""What ``python -m pipeline run`` writes after the logs: tables, figures, timeline.

:func:`run_and_derive` runs the designs (:func:`pipeline.execution.trials.run`) and then
writes the analysis tables (:mod:`pipeline.analysis.tables`), the figures
(:mod:`pipeline.outputs.figures`) and ``run.rrd`` (:mod:`pipeline.outputs.timeline`), each from the
logs as the separate commands would.  On two or more cores it forks two helper
processes before the first trial (:class:`pipeline.execution.helper_processes.Helper`): while the
trials run here, one imports matplotlib and the other rerun and matplotlib, and
each design's analysis starts in one of them as soon as its log is complete;
then one draws fig7 while the other writes the timeline and draws the other
figures.  The tables, figures and timeline are the same as those of ``analyse``,
``figures`` and ``view`` (every job is computed single-threaded, as it would be
alone); should a helper die, the run finishes the work itself.
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pipeline.errors import PipelineWarning
from pipeline.store.reading import sources_digest
from pipeline.store.rundir import FIGURES_DIR

log = logging.getLogger(__name__)

#: modules each helper imports while the trials run
FIGURE_MODULES = ("polars", "matplotlib.figure", "matplotlib.backends.backend_agg", "matplotlib.collections")
VIEW_MODULES = ("polars", "rerun", "pipeline.outputs.timeline")
#: the figures the second helper draws after the timeline, while the first draws the rest (fig7, of
#: twelve panels): the two take about as long
BESIDE_VIEW = ("fig2_output.png", "fig3_error.png", "fig4_cost.png", "fig5_modelling_error.png", "fig6_rmse.png")


def run_and_derive(
    config,
    source: str,
    *,
    force: bool = False,
    resume: bool = False,
    show_progress: bool = True,
    derive: bool = True,
    figures: bool = True,
    view: bool = True,
    on_run_done: Callable[[], None] | None = None,
):
    """Run the designs of ``config``, then (with ``derive``) write the tables and, as asked, the
    figures and the timeline, all under the run's lock; returns ``(manifest, tables or None)``.
    ``on_run_done()`` is called between the two."""
    from pipeline.execution.trials import run

    helpers = _Helpers.start(config, figures, view) if derive else None
    tables = None

    def derive_all(_manifest) -> None:
        nonlocal tables
        if on_run_done is not None:
            on_run_done()
        if derive:
            tables = derive_outputs(Path(config.out), figures, view, helpers)

    try:
        manifest = run(
            config,
            source,
            force=force,
            show_progress=show_progress,
            resume=resume,
            on_design_done=helpers.analyse if helpers else None,
            after=derive_all,
        )
    finally:
        if helpers is not None:
            helpers.close()
    return manifest, tables


def derive_outputs(run_dir: Path, figures: bool = True, view: bool = True, helpers: _Helpers | None = None):
    """Write the tables, then (optionally) the figures and run.rrd; print what was written.

    With ``helpers``, in them; should one of them die (killed, out of memory), with a
    warning, here instead (in this process alone: nothing may be forked beside their
    threads).
    """
    from pipeline.analysis.tables import analyse, write_tables
    from pipeline.errors import HelperDied

    run_dir = Path(run_dir)
    tables, done = None, None
    if helpers is not None:
        try:
            tables = helpers.tables(run_dir)
        except HelperDied as exc:
            _instead(exc, "analysing")
    if tables is None:
        tables = analyse(run_dir, workers=1 if helpers is not None else None)
    write_tables(run_dir, tables)
    log.info(f"tables: {run_dir}/{{metrics,samples,bounds}}.parquet")
    if helpers is not None and not helpers.failed:
        try:
            done = helpers.derive(run_dir, figures, view)
        except HelperDied as exc:
            _instead(exc, "drawing and writing the timeline")
    paths, path = done if done is not None else _derive_here(run_dir, tables, figures, view)
    if paths is not None:
        log.info(f"figures: {len(paths)} PNG files in {run_dir / 'figures'}")
    if path is not None:
        log.info(f"timeline: {path}  (open with: rerun {path})")
    return tables


def _instead(exc: Exception, what: str) -> None:
    warnings.warn(f"{exc}; {what} in this process instead", PipelineWarning, stacklevel=3)


def _derive_here(run_dir: Path, tables, figures: bool, view: bool) -> tuple[list[Path] | None, Path | None]:
    """The figures, drawn here, and the timeline, written in a second (spawned) process meanwhile."""
    from pipeline.execution.helper_processes import background

    wait_view = background(write_view_of, run_dir) if view else None
    try:
        paths = draw_figures_of(run_dir, tables) if figures else None
    except BaseException:  # (Ctrl-C among them) never leave the timeline's process behind, nor hide what ended this
        if wait_view is not None:
            try:
                wait_view()
            except Exception:
                pass
        raise
    path = wait_view() if wait_view is not None else None
    return paths, path


class _Helpers:
    """The two helper processes of a run.  Each design's analysis goes to the one with fewer jobs
    waiting; then the first draws fig7 while the second writes the timeline and draws the other
    figures (:data:`BESIDE_VIEW`)."""

    def __init__(self, run_dir: Path, first, second):
        self._run_dir = run_dir
        self.first, self.second = first, second
        self._analyses: dict[str, Any] = {}  # design -> the helper computing its tables
        self.failed: Exception | None = None  # a helper died: derive_outputs does the rest itself

    @classmethod
    def start(cls, config, figures: bool, view: bool) -> _Helpers | None:
        """Fork the helpers, or None where they would not help or could not be forked safely: one
        core, ``POILC_WORKERS=1``, long trials (whose analysis uses every core for one design at a
        time), or a process that already has threads or imported polars or rerun (say, a
        notebook: :func:`pipeline.execution.helper_processes.fork_is_safe`)."""
        from pipeline.execution.helper_processes import Helper, fork_is_safe
        from pipeline.resources import BLAS_THREADS_FROM, workers

        if workers(2) < 2 or config.N >= BLAS_THREADS_FROM or not fork_is_safe():
            return None
        import importlib

        importlib.import_module("pipeline.analysis.tables")  # imported once here, inherited by both helpers

        first = Helper("first helper", FIGURE_MODULES if figures else ())
        try:
            second = Helper("second helper", (VIEW_MODULES if view else ()) + (FIGURE_MODULES if figures else ()))
        except BaseException:
            first.close()
            raise
        return cls(Path(config.out), first, second)

    def analyse(self, name: str) -> None:
        """Start the analysis of design ``name`` (its log is complete)."""
        from pipeline.analysis.tables import design_job
        from pipeline.errors import HelperDied

        if self.failed is not None:
            return
        helper = min((self.first, self.second), key=lambda h: h.pending)
        try:
            helper.submit(design_job, self._run_dir, name)
        except HelperDied as exc:  # the trials go on; the analysis is done after them, here
            self.failed = exc
            return
        self._analyses[name] = helper

    def tables(self, run_dir: Path):
        """The tables of every design of the run, from the helpers' analyses (started here for the
        designs that were finished before a resume)."""
        import importlib

        from pipeline.analysis.tables import assemble
        from pipeline.errors import HelperDied
        from pipeline.store.manifest import read_manifest
        from pipeline.store.reading import finished_designs

        names = finished_designs(run_dir, read_manifest(run_dir))
        for name in names:
            if name not in self._analyses:
                self.analyse(name)
        importlib.import_module("polars")  # for assemble: imported while the helpers finish, not after
        results: dict[str, Any] = {}
        try:
            if self.failed is not None:
                raise self.failed
            for helper in (self.first, self.second):  # each helper's results come in the order asked for
                for name in [n for n, h in self._analyses.items() if h is helper]:
                    results[name] = helper.result()
        except HelperDied as exc:
            self.failed = exc
            raise
        return assemble([results[name] for name in names])

    def derive(self, run_dir: Path, figures: bool, view: bool) -> tuple[list[Path] | None, Path | None]:
        """The figures and the timeline of the run (as asked) from its written tables: the paths of
        the figures (in figure order) and of run.rrd, None for what was not asked for."""
        from pipeline.outputs.figures import FILES

        if figures:
            self.first.submit(draw_figures_of, run_dir, None, [f for f in FILES if f not in BESIDE_VIEW])
        if view:
            self.second.submit(write_view_of, run_dir)
        if figures:
            self.second.submit(draw_figures_of, run_dir, None, list(BESIDE_VIEW))
        path = self.second.result() if view else None
        if not figures:
            return None, path
        paths = self.second.result() + self.first.result()
        return sorted(paths, key=lambda p: FILES.index(p.name)), path

    def close(self) -> None:
        for helper in (self.first, self.second):
            helper.close()


def draw_figures_of(run_dir: Path, tables=None, names=None) -> list[Path]:
    """The figures (of ``names`` only, when given) of the run at ``run_dir`` from its tables (its
    parquet files, :func:`pipeline.analysis.load_tables`, when ``tables`` is None)."""
    from pipeline.analysis.tables import load_tables
    from pipeline.outputs.figures import draw_figures

    if tables is None:
        tables = load_tables(run_dir)
    return draw_figures(
        tables.metrics, tables.samples, tables.bounds, Path(run_dir) / FIGURES_DIR, names, sources_digest(run_dir)
    )


def write_view_of(run_dir: Path) -> Path:
    """``run.rrd`` from the run's logs and its (just written) metrics table."""
    import polars as pl

    from pipeline.store.rundir import table_path

    return write_view(run_dir, pl.read_parquet(table_path(run_dir, "metrics"), glob=False))


def write_view(run_dir: Path, metrics, path: Path | None = None) -> Path:
    """``run.rrd`` (or ``path``) of the run at ``run_dir`` from its logs and ``metrics``."""
    from pipeline.analysis.restore import read_restored_run
    from pipeline.outputs.timeline import write_rrd

    manifest, logs = read_restored_run(run_dir)
    return write_rrd(Path(run_dir), logs, metrics, path, manifest=manifest, sources=sources_digest(run_dir, manifest))
