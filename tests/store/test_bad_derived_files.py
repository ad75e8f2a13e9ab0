"""Derived files and records of the wrong kind: a table of another schema, a FIFO or a device where a
file belongs, a malformed sweep record, run names that lead out of the sweep, ``MPLBACKEND``.

Every case gives one line naming the file (exit 2), a ``check`` problem (exit 1), or a table rebuilt
from the logs with a warning naming the file and why; never a traceback, never a hang."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import polars as pl
import pytest

from pipeline.analysis.tables import load_tables, read_table, table_problem
from pipeline.cli import main
from pipeline.errors import ManifestError, PipelineWarning, RunDirError, TableError
from pipeline.outputs.figures import FILES as FIGURE_FILES
from pipeline.store.manifest import MANIFEST, read_manifest
from pipeline.store.sweeps import SWEEP_FILE, read_sweep
from tests.helpers import ROOT, no_hang, run_cli


@pytest.fixture(scope="module")
def derived_run(small_run, tmp_path_factory):
    """A copy of ``small_run`` with every derived file: tables, figures, ``run.rrd``."""
    out = tmp_path_factory.mktemp("derived") / "run"
    shutil.copytree(small_run, out, symlinks=True)
    for command in ("analyse", "figures", "view"):
        assert main([command, str(out)]) == 0
    return out


def copy_run(small_run: Path, tmp_path: Path, name: str = "run") -> Path:
    dst = tmp_path / name
    shutil.copytree(small_run, dst, symlinks=True)
    return dst


def one_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# --- tables of the wrong schema ---------------------------------------------------------------


def _wrong_columns(frame):
    return pl.DataFrame({"a": [1, 2]})


def _wrong_dtype(frame):
    return frame.with_columns(pl.col("trial").cast(pl.String))


def _no_rows(frame):
    return frame.head(0)


def _other_trials(frame):
    return frame.filter(pl.col("trial") > 0)


def _missing_bound_columns(frame):
    return frame.drop("product_42")


WRONG_TABLES = {
    "wrong columns": ("metrics", _wrong_columns, "no column 'design'"),
    "a column of another type": ("metrics", _wrong_dtype, "column 'trial' is String, expected Int64"),
    "right columns, no rows": ("metrics", _no_rows, "design 'poilc' has no rows"),
    "trials missing": ("samples", _other_trials, "design 'poilc' has 3 trials (1 to 3)"),
    "no bound-check column": ("metrics", _missing_bound_columns, "no column 'product_42'"),
    "bounds of another schema": ("bounds", _wrong_columns, "no column 'design'"),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(WRONG_TABLES))
def test_a_table_of_the_wrong_schema_is_rebuilt_with_a_warning_and_check_reports_it(
    derived_run, tmp_path, capsys, case
):
    name, damage, message = WRONG_TABLES[case]
    run_dir = copy_run(derived_run, tmp_path)
    path = run_dir / f"{name}.parquet"
    damage(pl.read_parquet(path)).write_parquet(path)
    assert table_problem(name, pl.read_parquet(path), read_manifest(run_dir)).startswith(message)

    assert main(["check", str(run_dir), "-q"]) == 1
    out = capsys.readouterr().out
    assert f"problem: {path}: {message}" in out, out

    assert main(["figures", str(run_dir)]) == 0
    captured = capsys.readouterr()
    assert (
        f"warning: {path}: {message}" in one_line(captured.err)
        and "rebuilding the tables from the logs" in captured.err
    )
    assert sorted(p.name for p in (run_dir / "figures").glob("*.png")) == sorted(FIGURE_FILES)  # all six, not two
    assert table_problem(name, pl.read_parquet(path), read_manifest(run_dir)) is None  # rebuilt from the logs
    assert pl.read_parquet(path).equals(pl.read_parquet(derived_run / f"{name}.parquet"))
    assert main(["check", str(run_dir), "-q"]) == 0


def test_view_rebuilds_a_metrics_table_of_the_wrong_schema(derived_run, tmp_path, capsys):
    run_dir = copy_run(derived_run, tmp_path)
    pl.DataFrame({"a": [1]}).write_parquet(run_dir / "metrics.parquet")  # ColumnNotFoundError before
    assert main(["view", str(run_dir)]) == 0
    assert "metrics.parquet: no column 'design'" in one_line(capsys.readouterr().err)
    assert (run_dir / "run.rrd").is_file()


@pytest.mark.parametrize("content", [b"", b"PAR1 not parquet at all PAR1", b"\x00" * 100])
def test_an_unreadable_table_is_rebuilt_like_a_stale_one(derived_run, tmp_path, content):
    run_dir = copy_run(derived_run, tmp_path)
    (run_dir / "samples.parquet").write_bytes(content)
    with pytest.warns(PipelineWarning, match="rebuilding the tables from the logs") as warned:
        tables = load_tables(run_dir)  # before: LogError "delete them to rebuild"
    assert "samples.parquet: not a readable parquet table" in one_line(str(warned[0].message))
    assert tables.samples.equals(pl.read_parquet(derived_run / "samples.parquet"))


# --- files of the wrong kind --------------------------------------------------------------------


def _fifo(path: Path) -> None:
    path.unlink(missing_ok=True)
    os.mkfifo(path)


def _dev_zero(path: Path) -> None:
    path.unlink(missing_ok=True)
    path.symlink_to("/dev/zero")


def _directory(path: Path) -> None:
    if path.is_dir():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)
    path.mkdir()


def _plain_file(path: Path) -> None:
    shutil.rmtree(path)
    path.write_text("not a directory")


KINDS = {"a FIFO": _fifo, "a character device": _dev_zero, "a directory": _directory}


@pytest.mark.parametrize("kind", list(KINDS))
@pytest.mark.parametrize("where", ["metrics.parquet", "figures/fig6_rmse.png", "run.rrd"])
def test_check_reports_a_derived_file_of_the_wrong_kind_without_opening_it(derived_run, tmp_path, capsys, where, kind):
    run_dir = copy_run(derived_run, tmp_path)
    (run_dir / "figures").mkdir(exist_ok=True)
    KINDS[kind](run_dir / where)
    with no_hang():  # before: a FIFO or /dev/zero PNG blocked or read without end; others were "missing" or not seen
        assert main(["check", str(run_dir), "-q"]) == 1
    out = capsys.readouterr().out
    assert f"problem: {run_dir / where}: {kind}, not a regular file" in out, out


def test_check_reports_a_figures_directory_that_is_a_file(derived_run, tmp_path, capsys):
    run_dir = copy_run(derived_run, tmp_path)
    (run_dir / "figures").mkdir(exist_ok=True)
    _plain_file(run_dir / "figures")
    assert main(["check", str(run_dir), "-q"]) == 1
    assert f"problem: {run_dir / 'figures'}: a regular file, not the figures directory" in capsys.readouterr().out


@pytest.mark.parametrize("kind", list(KINDS))
def test_a_table_that_is_not_a_regular_file_is_refused_unopened(derived_run, tmp_path, kind):
    run_dir = copy_run(derived_run, tmp_path)
    KINDS[kind](run_dir / "bounds.parquet")
    with no_hang(), pytest.raises(TableError, match=f"bounds.parquet: {kind}, not a regular file"):
        read_table(run_dir / "bounds.parquet")


@pytest.mark.parametrize("kind", ["a FIFO", "a character device"])
def test_a_manifest_that_is_not_a_regular_file_is_refused_unopened(derived_run, tmp_path, capsys, kind):
    run_dir = copy_run(derived_run, tmp_path)
    KINDS[kind](run_dir / MANIFEST)
    with no_hang(), pytest.raises(ManifestError, match=f"manifest.json: the manifest is {kind}, not a regular file"):
        read_manifest(run_dir)  # before: a FIFO blocked for ever, /dev/zero was read without end
    with no_hang():
        assert main(["check", str(run_dir)]) == 1
        assert f"the manifest is {kind}, not a regular file" in capsys.readouterr().out
        assert main(["analyse", str(run_dir)]) == 2
    assert "manifest.json" in one_line(capsys.readouterr().err)


# --- MPLBACKEND -------------------------------------------------------------------------------


@pytest.mark.slow
def test_an_unknown_mplbackend_is_ignored_by_figures(derived_run, tmp_path):
    run_dir = copy_run(derived_run, tmp_path)
    shutil.rmtree(run_dir / "figures", ignore_errors=True)
    done = run_cli("figures", str(run_dir), env={"MPLBACKEND": "garbage"})  # before: ValueError traceback
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr
    assert sorted(p.name for p in (run_dir / "figures").glob("*.png")) == sorted(FIGURE_FILES)
    code = (
        "import os, sys; from pipeline.analysis.tables import load_tables; from pipeline.outputs.figures import draw_figures;"
        f"t = load_tables({str(run_dir)!r}); print(len(draw_figures(t.metrics, t.samples, t.bounds, sys.argv[1])));"
        "print(os.environ['MPLBACKEND'])"
    )
    done = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path / "lib")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**os.environ, "MPLBACKEND": "garbage"},
        timeout=120,
    )
    assert done.returncode == 0 and done.stdout.split() == ["6", "garbage"], (
        done.stderr
    )  # the environment left as it was


# --- sweep records -----------------------------------------------------------------------------


def make_sweep(small_run: Path, tmp_path: Path, grid: bool = False) -> Path:
    """A sweep directory of one complete run (a copy of ``small_run``), as the sweep writes it."""
    out = tmp_path / "sweep"
    name = "ptype.alpha=0.02/seed-0000" if grid else "seed-0000"
    (out / name).parent.mkdir(parents=True, exist_ok=True)
    shutil.copytree(small_run, out / name, symlinks=True)
    designs = json.loads((small_run / MANIFEST).read_text())["params"]["designs"]
    entry = {
        "point": "ptype.alpha=0.02" if grid else "",
        "grid": {"ptype.alpha": 0.02} if grid else {},
        "seed_index": 0,
        "spawn_key": [0],
        "status": "complete",
        "error": None,
        "designs_complete": designs,
        "seconds": 1.0,
    }
    record = {
        "format": 1,
        "spec": {"params": {}, "grid": {"ptype.alpha": [0.02]} if grid else {}},
        "runs": {name: entry},
        "outside_plan": {},
    }
    (out / SWEEP_FILE).write_text(json.dumps(record))
    return out


def _edit_record(out: Path, edit) -> None:
    record = json.loads((out / SWEEP_FILE).read_text())
    record = edit(record) or record
    (out / SWEEP_FILE).write_text(json.dumps(record))


def _rename(new: str):
    def edit(record):
        record["runs"][new] = record["runs"].pop("seed-0000")

    return edit


def _set(key, value):
    def edit(record):
        record["runs"]["seed-0000"][key] = value

    return edit


BAD_RECORDS = {
    "a run entry that is a list": (lambda r: r["runs"].__setitem__("seed-0000", [1]), "run 'seed-0000': a JSON array"),
    "a run entry that is a string": (
        lambda r: r["runs"].__setitem__("seed-0000", "done"),
        "run 'seed-0000': a JSON string",
    ),
    "a run named ../c0": (_rename("../c0"), "run '../c0': not a run name"),
    "a run named by an absolute path": (_rename("/tmp/c0"), "run '/tmp/c0': not a run name"),
    "a run named .": (_rename("."), "run '.': not a run name"),
    "a run named ''": (_rename(""), "run '': not a run name"),
    "a run name with a NUL": (_rename("seed-0000\x00"), "not a run name"),
    "a run name of two parts without a grid": (_rename("x/seed-0000"), "run 'x/seed-0000': not a run name"),
    "a run name through ..": (_rename("seed-0000/../../c0"), "not a run name"),
    "status 12": (_set("status", 12), "run 'seed-0000': status 12, expected one of complete"),
    "seed_index 'x'": (_set("seed_index", "x"), "run 'seed-0000': seed_index 'x', expected an integer"),
    "designs_complete a string": (_set("designs_complete", "poilc"), "designs_complete 'poilc'"),
    "a record that is a list": (lambda r: [r], "a JSON array, expected an object"),
    "runs: null": (lambda r: r.__setitem__("runs", None), "'runs' is a JSON null"),
    "outside_plan a list": (lambda r: r.__setitem__("outside_plan", []), "'outside_plan' is a JSON array"),
}


@pytest.mark.parametrize("case", list(BAD_RECORDS))
def test_a_malformed_sweep_record_is_one_line_naming_the_file_and_the_run(derived_run, tmp_path, capsys, case):
    edit, message = BAD_RECORDS[case]
    out = make_sweep(derived_run, tmp_path)
    outside = tmp_path / "c0"  # what ../c0 and /tmp/c0-like names would read
    shutil.copytree(derived_run, outside, symlinks=True)
    _edit_record(out, edit)
    with pytest.raises(RunDirError, match=message.replace("(", r"\(").replace(".", r"\.")):
        read_sweep(out)
    before = sorted(p.name for p in out.iterdir())
    for command in ("analyse", "figures", "check"):  # before: AttributeError, or the run outside read
        assert main([command, str(out)]) == 2, command
        line = one_line(capsys.readouterr().err)
        assert f"{out / SWEEP_FILE}: " in line and message in line, (command, line)
    assert sorted(p.name for p in out.iterdir()) == before  # nothing written


def test_run_names_of_grid_points_are_two_plain_parts(derived_run, tmp_path, capsys):
    out = make_sweep(derived_run, tmp_path, grid=True)
    assert list(read_sweep(out)["runs"]) == ["ptype.alpha=0.02/seed-0000"]
    assert main(["check", str(out), "-q"]) == 0
    capsys.readouterr()
    for bad in ("../seed-0000", "./seed-0000", "seed-0000", "ptype.alpha=0.02/seed-0000/x", "ptype.alpha=0.02/.."):
        _edit_record(out, lambda r, bad=bad: {**r, "runs": {bad: next(iter(r["runs"].values()))}})
        with pytest.raises(RunDirError, match="not a"):
            read_sweep(out)


def test_a_sweep_record_that_is_not_a_regular_file_is_refused_unopened(tmp_path):
    out = tmp_path / "sweep"
    out.mkdir()
    os.mkfifo(out / SWEEP_FILE)
    with no_hang(), pytest.raises(RunDirError, match="sweep.json: the sweep record is a FIFO, not a regular file"):
        read_sweep(out)


@pytest.mark.slow
def test_a_run_of_the_sweep_behind_a_symbolic_link_is_not_read(derived_run, tmp_path, capsys):
    out = make_sweep(derived_run, tmp_path)
    elsewhere = tmp_path / "elsewhere"
    (out / "seed-0000").rename(elsewhere)
    (out / "seed-0000").symlink_to(elsewhere)
    assert main(["analyse", str(out)]) == 2
    assert "seed-0000 is a symbolic link" in one_line(capsys.readouterr().err)
    assert main(["check", str(out), "-q"]) == 1
    assert f"problem: seed-0000: {out / 'seed-0000'} is a symbolic link" in capsys.readouterr().out


def test_sweep_tables_of_the_wrong_schema_are_rebuilt_and_reported(derived_run, tmp_path, capsys):
    out = make_sweep(derived_run, tmp_path)
    assert main(["analyse", str(out)]) == 0
    assert main(["check", str(out), "-q"]) == 0
    capsys.readouterr()
    path = out / "sweep_metrics.parquet"
    pl.DataFrame({"a": [1]}).write_parquet(path)  # newer than sweep.json: taken as current before
    assert main(["check", str(out), "-q"]) == 1
    assert f"problem: {path}: no column 'point'" in capsys.readouterr().out
    assert main(["figures", str(out), "--out", str(tmp_path / "f")]) == 0
    assert "sweep_metrics.parquet: no column 'point'" in one_line(capsys.readouterr().err)
    assert sorted(p.name for p in (tmp_path / "f").iterdir()) == [
        "fig5_modelling_error_sweep.png",
        "fig6_rmse_sweep.png",
    ]
    (out / "figures").mkdir(exist_ok=True)
    _fifo(out / "figures" / "fig6_rmse_sweep.png")
    _dev_zero(out / "figures" / "fig5_modelling_error_sweep.png")
    with no_hang():
        assert main(["check", str(out), "-q"]) == 1
    found = capsys.readouterr().out
    assert "fig5_modelling_error_sweep.png: a character device, not a regular file" in found
    assert "fig6_rmse_sweep.png: a FIFO, not a regular file" in found
