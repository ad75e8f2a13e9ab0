"""File safety: a run never deletes what is not its own, never writes through a symbolic link,
deletes nothing before everything that can fail has run, holds its lock to the last derived file,
and every reader checks that a log belongs to the run's parameters (docs/reliability.md, "File
safety")."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.cli import main
from tests.helpers import ROOT, cli, run_cli

SMALL = ["--set", "trials=2", "--set", "designs=[ptype]", "--set", "N=5"]


def snapshot(root: Path) -> dict[str, bytes | str]:
    """Every entry below ``root`` (not following links): file bytes, link targets, directories."""
    out: dict[str, bytes | str] = {}
    for p in sorted(root.rglob("*")):
        key = str(p.relative_to(root))
        out[key] = f"-> {os.readlink(p)}" if p.is_symlink() else "<dir>" if p.is_dir() else p.read_bytes()
    return out


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    """A finished run of ptype, 2 trials of N=5, with its tables, figures and timeline: made once,
    never changed (each test gets a copy, :func:`small`)."""
    out = tmp_path_factory.mktemp("finished") / "small"
    assert main(["run", "--out", str(out), *SMALL, "--no-progress"]) == 0
    return out


@pytest.fixture()
def small(finished, tmp_path):
    """A copy of :func:`finished` of this test's own, every file's bytes and times as the run left them."""
    return Path(shutil.copytree(finished, tmp_path / "small", symlinks=True))


# --- 1, 2: only our own files are ever deleted --------------------------------------------------


def test_force_refuses_a_directory_that_only_names_its_file_manifest_json(tmp_path, capsys):
    d = tmp_path / "d"
    (d / "src").mkdir(parents=True)
    (d / "thesis.tex").write_text("x")
    (d / "src" / "main.c").write_text("x")
    (d / "manifest.json").write_text('{"name": "ext"}')
    before = snapshot(d)
    assert main(["run", "--out", str(d), *SMALL, "--log-only", "--force"]) == 2
    err = capsys.readouterr().err
    assert "not a run directory" in err and "refusing to delete anything" in err and len(err.splitlines()) == 1
    assert snapshot(d) == before


@pytest.mark.slow
def test_force_refuses_a_run_directory_holding_a_file_of_the_user(small, capsys):
    (small / "thesis.tex").write_text("mine")
    (small / "figures" / "my_plot.png").write_bytes(b"mine")
    (small / "notes").mkdir()
    before = snapshot(small)
    assert main(["run", "--out", str(small), *SMALL, "--log-only", "--force"]) == 2
    err = capsys.readouterr().err
    assert (
        "figures/my_plot.png" in err and "notes" in err and "thesis.tex" in err and "refusing to delete anything" in err
    )
    assert snapshot(small) == before


@pytest.mark.slow
def test_force_replaces_a_run_directory_of_ours(small):
    assert (
        main(
            [
                "run",
                "--out",
                str(small),
                "--set",
                "trials=3",
                "--set",
                "designs=[ptype]",
                "--set",
                "N=5",
                "--force",
                "--no-progress",
            ]
        )
        == 0
    )
    assert json.loads((small / "manifest.json").read_text())["params"]["trials"] == 3


def test_a_file_named_like_one_of_ours_with_tmp_is_not_taken_for_our_temporary(tmp_path, capsys):
    h = tmp_path / "h"
    h.mkdir()
    (h / ".metrics.parquet.tmp").write_text("the user's")  # ours are .<name>.<pid>.<random>.tmp
    assert main(["run", "--out", str(h), *SMALL, "--log-only"]) == 2
    assert "run directory exists" in capsys.readouterr().err
    assert (h / ".metrics.parquet.tmp").read_text() == "the user's"


def test_temporaries_that_are_not_ours_are_kept(tmp_path, capsys):
    h = tmp_path / "h"
    (h / ".cache.tmp").mkdir(parents=True)
    (h / ".cache.tmp" / "blob").write_text("a")
    (h / ".notes.tmp").write_text("b")
    (h / ".manifest.json.1.0123abcd.tmp").mkdir()  # our temporary's name, but a directory
    before = snapshot(h)
    assert main(["run", "--out", str(h), *SMALL, "--log-only"]) == 2
    assert "run directory exists" in capsys.readouterr().err
    assert main(["run", "--out", str(h), *SMALL, "--log-only", "--force"]) == 2
    assert snapshot(h) == before


# --- 3: everything that can fail fails before anything is deleted --------------------------------


@pytest.mark.parametrize(
    "setting", ["poilc.max_condition=.inf", "initial_input.file=/nonexistent/u0.npy", "plant.name=no_such_module:Plant"]
)
def test_a_failing_configuration_deletes_nothing(small, setting, capsys):
    before = snapshot(small)
    assert main(["run", "--out", str(small), "--set", "trials=3", "--set", setting, "--force"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert snapshot(small) == before


def test_a_manifest_that_cannot_be_written_is_refused_before_clearing(small, monkeypatch):
    """Even a value that validation let through: the new manifest is encoded before anything is deleted."""
    from pipeline.store import manifest as mf

    before = snapshot(small)
    real = mf.new_manifest

    def with_inf(*args, **kwargs):
        m = real(*args, **kwargs)
        m.params["poilc"] = {**m.params.get("poilc", {}), "max_condition": float("inf")}
        return m

    monkeypatch.setattr("pipeline.execution.trials.new_manifest", with_inf)
    assert main(["run", "--out", str(small), *SMALL, "--force"]) == 2
    assert snapshot(small) == before


# --- 4: the lock covers the derived files, and check compares them with the logs -----------------


@pytest.mark.slow
def test_the_lock_is_held_until_the_last_derived_file(tmp_path):
    from pipeline.config import load_config
    from pipeline.errors import RunDirError
    from pipeline.execution.postrun import run_and_derive
    from pipeline.store.rundir import RunLock

    out = tmp_path / "run"
    config, source = load_config(None, ["trials=2", "designs=[ptype]", "N=5", f"out={out}"])
    seen = []

    def second_run() -> None:  # between the logs and the derived files
        with pytest.raises(RunDirError, match="another run or sweep is writing there now"):
            with RunLock(out):
                pass
        seen.append(True)

    run_and_derive(config, source, show_progress=False, on_run_done=second_run)
    assert seen == [True]
    with RunLock(out):  # released at the end
        pass


@pytest.mark.slow
def test_check_finds_derived_files_made_from_other_logs(small, tmp_path, capsys):
    other = tmp_path / "other"
    assert (
        main(
            [
                "run",
                "--out",
                str(other),
                "--set",
                "trials=3",
                "--set",
                "designs=[ptype]",
                "--set",
                "N=5",
                "--no-progress",
            ]
        )
        == 0
    )
    assert main(["check", str(small)]) == 0
    for name in ("metrics.parquet", "figures/fig6_rmse.png", "run.rrd"):
        shutil.copy2(other / name, small / name)
    capsys.readouterr()
    assert main(["check", str(small)]) == 1
    out = capsys.readouterr().out
    for name in ("metrics.parquet", "fig6_rmse.png", "run.rrd"):
        assert f"{name}: made from other logs" in out, (name, out)
    assert "samples.parquet: made from other logs" not in out


# --- 5: never through a symbolic link ----------------------------------------------------------


def test_a_symlinked_lock_is_not_followed(tmp_path, capsys):
    lk = tmp_path / "lk"
    lk.mkdir()
    victim = tmp_path / "victim"
    victim.write_text("mine")
    (lk / ".lock").symlink_to(victim)
    assert main(["run", "--out", str(lk), *SMALL, "--log-only"]) == 2
    assert ".lock (a symlink)" in capsys.readouterr().err
    from pipeline.errors import RunDirError
    from pipeline.store.rundir import RunLock

    with pytest.raises(RunDirError, match="it is a symbolic link"):  # the lock itself never follows one either
        with RunLock(lk):
            pass
    assert victim.read_text() == "mine"


def test_a_symlinked_log_is_not_followed_on_resume(small, tmp_path, capsys):
    outside = tmp_path / "outside.bin"
    outside.write_bytes(b"precious")
    manifest = json.loads((small / "manifest.json").read_text())
    manifest["designs"]["ptype"]["status"] = "running"
    manifest["status"] = "running"
    (small / "manifest.json").write_text(json.dumps(manifest))
    (small / "ptype.mcap").unlink()
    (small / "ptype.mcap").symlink_to(outside)
    assert main(["run", "--out", str(small), *SMALL, "--resume", "--log-only"]) == 2
    assert "ptype.mcap (a symlink)" in capsys.readouterr().err
    assert outside.read_bytes() == b"precious"


@pytest.mark.parametrize(
    "command, target", [("figures", "figures"), ("analyse", "metrics.parquet"), ("view", "run.rrd")]
)
def test_derived_files_are_not_written_through_a_symlink(small, tmp_path, command, target, capsys):
    outside = tmp_path / "outside"
    if target == "figures":
        outside.mkdir()
    else:
        outside.write_bytes(b"precious")
    path = small / target
    shutil.rmtree(path) if path.is_dir() else path.unlink()
    path.symlink_to(outside)
    before = snapshot(tmp_path / "outside") if outside.is_dir() else outside.read_bytes()
    assert main([command, str(small)]) == 2
    assert f"{target} (a symlink)" in capsys.readouterr().err
    assert (snapshot(outside) if outside.is_dir() else outside.read_bytes()) == before


def test_force_refuses_a_run_directory_with_a_symlink_where_a_file_of_ours_belongs(small, tmp_path, capsys):
    outside = tmp_path / "keep.parquet"
    outside.write_bytes(b"keep")
    (small / "samples.parquet").unlink()
    (small / "samples.parquet").symlink_to(outside)
    assert main(["run", "--out", str(small), *SMALL, "--force"]) == 2
    assert "samples.parquet (a symlink" in capsys.readouterr().err
    assert outside.read_bytes() == b"keep" and (small / "samples.parquet").is_symlink()


# --- 12: a log carries the identity of its parameters ---------------------------------------------


def test_a_log_of_other_parameters_is_refused_by_every_reader(small, tmp_path, capsys):
    other = tmp_path / "other"
    assert main(["run", "--out", str(other), *SMALL, "--set", "ptype.alpha=0.5", "--log-only"]) == 0
    shutil.copy2(other / "ptype.mcap", small / "ptype.mcap")
    for command in (["analyse", str(small)], ["replay", str(small)], ["figures", str(small)], ["view", str(small)]):
        for p in small.glob("*.parquet"):
            p.unlink()  # so that figures and view rebuild the tables from the logs
        capsys.readouterr()
        assert main(command) == 2, command
        assert "digest of other parameters" in capsys.readouterr().err, command
    assert main(["check", str(small)]) == 1
    assert "digest of other parameters" in capsys.readouterr().out


def test_the_parameters_digest_ignores_where_the_run_is(small, tmp_path):
    """Where a run was written (``out``) is not what it computed: the log of the same parameters run
    elsewhere is this run's log, bit for bit."""
    elsewhere = tmp_path / "elsewhere"
    assert main(["run", "--out", str(elsewhere), *SMALL, "--log-only"]) == 0
    shutil.copy2(elsewhere / "ptype.mcap", small / "ptype.mcap")
    assert main(["replay", str(small)]) == 0


# --- 15, 16: empty paths, unbounded sweeps, nothing left outside ----------------------------------


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "--out", ""],
        ["run", "--set", "out=''"],
        ["sweep", "--out", ""],
        ["figures", "x", "--out", ""],
        ["view", "x", "--out", " "],
        ["analyse", ""],
    ],
)
def test_an_empty_path_is_refused(argv, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(main(argv))
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "empty path" in err or "out = ''" in err, err
    assert list(tmp_path.iterdir()) == []


def test_sweeps_are_bounded(tmp_path, capsys):
    assert main(["sweep", "--seeds", str(10**12), "--out", str(tmp_path / "s")]) == 2
    assert "a sweep holds at most" in capsys.readouterr().err
    assert main(["sweep", "--seeds", "1", "--workers", str(10**5), "--out", str(tmp_path / "s")]) == 2
    assert "a local cluster has at most" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


@pytest.mark.slow
def test_a_sweep_leaves_nothing_in_the_temporary_directory_and_force_keeps_foreign_files(tmp_path):
    # the sweep's own temporary directory, so that other tests running alongside cannot add to it
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    out = tmp_path / "sweep"
    args = ["sweep", "--seeds", "1", *SMALL, "--out", str(out), "--workers", "1", "--no-progress", "--no-figures"]
    done = run_cli(*args, env={"TMPDIR": str(scratch)})
    assert done.returncode == 0, done.stderr
    assert list(scratch.iterdir()) == []
    (out / "mine.txt").write_text("mine")
    (out / "seed-0000" / "notes.md").write_text("mine")
    done = cli(*args, "--force")
    assert done.returncode == 2 and "mine.txt" in done.stderr and "refusing to delete anything" in done.stderr
    (out / "mine.txt").unlink()
    done = cli(*args, "--force")
    assert done.returncode == 2 and "notes.md" in done.stderr, done.stderr
    (out / "seed-0000" / "notes.md").unlink()
    done = cli(*args, "--force")
    assert done.returncode == 0, done.stderr


@pytest.mark.slow
def test_sweep_force_refuses_a_directory_that_only_names_its_file_sweep_json(tmp_path, capsys):
    d = tmp_path / "d"
    d.mkdir()
    (d / "sweep.json").write_text(json.dumps({"format": 1, "spec": {}, "runs": {}}))
    (d / "thesis.tex").write_text("x")
    before = snapshot(d)
    done = cli("sweep", "--seeds", "1", *SMALL, "--out", str(d), "--force", "--no-progress")
    assert done.returncode == 2 and "thesis.tex" in done.stderr, done.stderr
    assert snapshot(d) == before


def test_check_reports_links_and_foreign_files(small, tmp_path, capsys):
    outside = tmp_path / "x.rrd"
    outside.write_bytes(b"x")
    (small / "run.rrd").unlink()
    (small / "run.rrd").symlink_to(outside)
    (small / "thesis.tex").write_text("mine")
    assert main(["check", str(small)]) == 1
    out = capsys.readouterr().out
    assert "run.rrd: a symlink where this package writes a file of its own" in out
    assert "holds what a run does not write (thesis.tex)" in out


def test_stage_with_overrides_is_refused_when_it_needs_more_memory_than_the_machine(tmp_path, capsys):
    out = tmp_path / "run"
    assert (
        main(["run", "--out", str(out), "--set", "trials=2", "--set", "designs=[poilc]", "--set", "N=5", "--log-only"])
        == 0
    )
    capsys.readouterr()
    assert (
        main(
            [
                "stage",
                "identify",
                str(out),
                "--design",
                "poilc",
                "--trial",
                "1",
                "--set",
                "poilc.lifting.n_centers=10000000000",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "poilc.lifting.n_centers" in err and "physical memory" in err and len(err.splitlines()) == 1


# --- found by a further probe: user-named outputs, hard links, the lock, sweeps -------------------


def test_view_out_never_replaces_a_device_or_fifo(small, tmp_path, capsys):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    assert main(["view", str(small), "--out", str(fifo)]) == 2
    assert "a FIFO, not a file; refusing to replace it" in capsys.readouterr().err
    assert fifo.is_fifo()
    from pipeline.errors import RunDirError
    from pipeline.store.atomic import atomic_path

    with pytest.raises(RunDirError, match="a device"):
        with atomic_path(Path("/dev/null")):
            pass
    assert Path("/dev/null").is_char_device()


@pytest.mark.parametrize(
    "argv",
    [
        ["view", "{run}", "--out", "{run}/manifest.json"],
        ["view", "{run}", "--out", "{run}/ptype.mcap"],
        ["figures", "{run}", "--out", "{run}"],
        ["figures", "{run}", "--out", "{run}/plots"],
    ],
)
def test_outputs_named_inside_a_run_directory_are_refused(small, argv, capsys):
    before = snapshot(small)
    assert main([a.format(run=small) for a in argv]) == 2
    assert "holds only its own files" in capsys.readouterr().err
    assert snapshot(small) == before


def test_a_hard_linked_lock_is_refused_and_its_other_name_kept(small, tmp_path, capsys):
    victim = tmp_path / "victim"
    victim.write_text("precious")
    os.link(victim, small / ".lock")
    for argv in (["run", "--out", str(small), *SMALL, "--force"], ["analyse", str(small)], ["figures", str(small)]):
        assert main(argv) == 2, argv
        assert "a hard link to another file" in capsys.readouterr().err
    assert victim.read_text() == "precious"


@pytest.mark.slow
def test_one_lock_holder_at_a_time_even_while_holders_remove_the_lock_file(tmp_path):
    """Several processes take and release the lock in a loop (each release removes the file); at no
    moment may two hold it (the holder checks that the file it locked is still the lock's)."""
    out = tmp_path / "d"
    out.mkdir()
    code = (
        "import os, sys, time\n"
        "from pathlib import Path\n"
        "from pipeline.errors import RunDirError\n"
        "from pipeline.store.rundir import RunLock\n"
        "out, mark = Path(sys.argv[1]), Path(sys.argv[1]) / 'holders'\n"
        "end, held, overlap = time.monotonic() + 3, 0, 0\n"
        "while time.monotonic() < end:\n"
        "    try:\n"
        "        with RunLock(out):\n"
        "            fd = os.open(mark, os.O_CREAT | os.O_EXCL | os.O_WRONLY)\n"
        "            os.close(fd)\n"
        "            held += 1\n"
        "            os.unlink(mark)\n"
        "    except FileExistsError:\n"
        "        overlap += 1\n"
        "    except RunDirError:\n"
        "        pass\n"
        "print(held, overlap)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    procs = [
        subprocess.Popen([sys.executable, "-c", code, str(out)], stdout=subprocess.PIPE, text=True, env=env)
        for _ in range(4)
    ]
    results = [tuple(map(int, p.communicate(timeout=60)[0].split())) for p in procs]
    assert sum(h for h, _ in results) > 0 and all(o == 0 for _, o in results), results


@pytest.mark.slow
def test_figures_and_view_rebuild_tables_made_from_other_logs(small, tmp_path, capsys):
    other = tmp_path / "other"
    assert main(["run", "--out", str(other), *SMALL, "--set", "ptype.alpha=0.6", "--no-progress"]) == 0
    for name in ("metrics", "samples", "bounds"):
        shutil.copy2(other / f"{name}.parquet", small / f"{name}.parquet")
        os.utime(small / f"{name}.parquet")  # newer than the logs: only the stamp tells
    capsys.readouterr()
    assert main(["figures", str(small)]) == 0
    assert "not made from the logs" in capsys.readouterr().err
    assert main(["check", str(small)]) == 0  # rebuilt: every derived file is this run's again


def test_an_out_is_taken_as_the_path_given_not_as_yaml(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    name = "x #not a comment"
    assert main(["run", "--out", name, *SMALL, "--log-only"]) == 0
    assert (tmp_path / name / "manifest.json").is_file() and not (tmp_path / "x").exists()


@pytest.mark.slow
def test_a_sweep_never_writes_through_a_linked_run_directory(tmp_path):
    out = tmp_path / "sweep"
    args = ["sweep", "--seeds", "2", *SMALL, "--out", str(out), "--workers", "1", "--no-progress", "--no-figures"]
    (out).mkdir()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (out / "seed-0001").symlink_to(elsewhere)
    done = cli(*args)
    assert done.returncode == 2 and "seed-0001 (a symlink)" in done.stderr, done.stderr
    assert list(elsewhere.iterdir()) == [] and not (out / "sweep.json").exists()


@pytest.mark.slow
def test_a_sweep_s_statistics_and_figures_are_not_written_through_links_nor_while_it_runs(tmp_path):
    out = tmp_path / "sweep"
    args = ["sweep", "--seeds", "1", *SMALL, "--out", str(out), "--workers", "1", "--no-progress"]
    assert cli(*args).returncode == 0
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    shutil.rmtree(out / "figures")
    (out / "figures").symlink_to(elsewhere)
    done = cli("figures", str(out))
    assert done.returncode == 2 and "figures (a symlink)" in done.stderr, done.stderr
    assert list(elsewhere.iterdir()) == []
    (out / "figures").unlink()
    from pipeline.store.rundir import RunLock

    with RunLock(out):  # as a running sweep holds it
        for command in ("analyse", "figures"):
            done = cli(command, str(out))
            assert done.returncode == 2 and "another run or sweep is writing there now" in done.stderr, done.stderr


@pytest.mark.slow
def test_sweep_force_takes_its_own_runs_outside_the_plan(tmp_path):
    out = tmp_path / "sweep"
    base = [*SMALL, "--out", str(out), "--workers", "1", "--no-progress", "--no-figures"]
    assert cli("sweep", "--seeds", "2", *base).returncode == 0
    assert cli("sweep", "--seeds", "1", *base).returncode == 0  # seed-0001 now outside the plan
    done = cli("sweep", "--seeds", "1", *base, "--force")
    assert done.returncode == 0, done.stderr
    assert not (out / "seed-0001").exists()


def test_check_reports_a_derived_file_of_the_wrong_kind_once(small, capsys):
    (small / "metrics.parquet").unlink()
    os.mkfifo(small / "metrics.parquet")
    assert main(["check", str(small)]) == 1
    problems = [
        line
        for line in capsys.readouterr().out.splitlines()
        if line.startswith("problem:") and "metrics.parquet" in line
    ]
    assert len(problems) == 1 and "a FIFO" in problems[0], problems


@pytest.mark.slow
def test_an_output_path_of_the_users_is_not_replaced_unless_it_is_our_kind_of_file(small_run, tmp_path, capsys):
    """``view --out FILE`` and ``figures --out DIR`` outside the run: a file already there that is not a rerun
    recording (a PNG) is refused, exit 2, left as it was, and nothing else written; our own kind is replaced."""
    thesis = tmp_path / "thesis.tex"
    thesis.write_text("my thesis")
    assert main(["view", str(small_run), "--out", str(thesis)]) == 2
    assert "thesis.tex: exists and is not a rerun recording, so it is not replaced" in capsys.readouterr().err
    assert thesis.read_text() == "my thesis"
    recording = tmp_path / "timeline.rrd"
    assert main(["view", str(small_run), "--out", str(recording)]) == 0
    assert main(["view", str(small_run), "--out", str(recording)]) == 0  # a recording: written again
    photos = tmp_path / "photos"
    photos.mkdir()
    (photos / "fig6_rmse.png").write_text("not a picture of mine, but mine")
    assert main(["figures", str(small_run), "--out", str(photos)]) == 2
    assert "fig6_rmse.png: exists and is not a PNG image" in capsys.readouterr().err
    assert sorted(p.name for p in photos.iterdir()) == ["fig6_rmse.png"]  # nothing else written either
    assert (photos / "fig6_rmse.png").read_text() == "not a picture of mine, but mine"
    (photos / "fig6_rmse.png").unlink()
    (photos / "fig2_output.png").mkdir()
    assert main(["figures", str(small_run), "--out", str(photos)]) == 2
    assert "fig2_output.png: a directory, not a file; refusing to replace it" in capsys.readouterr().err
    (photos / "fig2_output.png").rmdir()
    assert main(["figures", str(small_run), "--out", str(photos)]) == 0
    assert main(["figures", str(small_run), "--out", str(photos)]) == 0  # our PNGs: drawn again


def _file_size_limit(kib: int):
    """A ``preexec_fn`` that limits the files the process writes to ``kib`` KiB (``ulimit -f``), with
    SIGXFSZ ignored so that a write past the limit fails with EFBIG ("File too large"), as a full
    disk's fails with ENOSPC."""
    import resource
    import signal

    def limit() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (kib << 10, kib << 10))

    return limit


@pytest.mark.slow
@pytest.mark.parametrize(("kib", "named"), [(30, "poilc.mcap"), (200, None)])
def test_a_write_that_fails_names_the_file_and_leaves_no_temporary(tmp_path, kib, named):
    from tests.helpers import cli_env

    out = tmp_path / "run"
    done = subprocess.run(
        [sys.executable, "-m", "pipeline", "run", "--out", str(out), "--no-view", "--no-progress", "--set", "trials=3"],
        cwd=ROOT,
        env=cli_env(),
        capture_output=True,
        text=True,
        timeout=600,
        preexec_fn=_file_size_limit(kib),
    )
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert (
        len(lines) == 1 and lines[0].startswith(f"error: {out}/") and lines[0].endswith(": File too large (writing it)")
    )
    written = Path(lines[0][len("error: ") :].split(": File too large")[0])
    assert written.parent in (out, out / "figures") and (named is None or written.name == named)
    assert not [p for p in out.rglob(".*.tmp")]  # the temporary it was writing is gone


def test_temporaries_a_killed_writer_left_are_reported_by_check_and_removed_by_the_next_writer(small_run, tmp_path):
    run_dir = tmp_path / "run"
    shutil.copytree(small_run, run_dir)
    stale = [run_dir / "figures" / ".fig6_rmse.png.4242.0123abcd.tmp", run_dir / ".metrics.parquet.4242.89abcdef.tmp"]
    (run_dir / "figures").mkdir(exist_ok=True)
    for path in stale:
        path.write_bytes(b"half a file")
    keep = run_dir / "notes.tmp"  # not a name of ours: never removed
    done = cli("check", run_dir)
    assert done.returncode == 0, done.stdout
    for path in stale:
        assert f"warning: {path}: a temporary file left by a writer that was killed; the next writer removes it" in (
            done.stdout
        )
    assert cli("analyse", run_dir).returncode == 0  # takes the run's lock: the next writer
    assert not any(path.exists() for path in stale)
    assert "temporary file left" not in cli("check", run_dir).stdout
    keep.write_text("mine")
    from pipeline.store.rundir import RunLock, stale_temporaries

    with RunLock(run_dir):
        assert keep.exists() and stale_temporaries(run_dir) == []


@pytest.fixture
def small_disk(tmp_path):
    """A tmpfs of 160 KiB mounted for the test (a full disk without filling the machine's); skipped,
    saying why, where this process may not mount one (not root, no CAP_SYS_ADMIN)."""
    disk = tmp_path / "disk"
    disk.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=160k", "tmpfs", str(disk)], capture_output=True, text=True
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here: {done.stderr.strip() or done.returncode}")
    try:
        yield disk
    finally:
        subprocess.run(["umount", "-l", str(disk)], capture_output=True)


@pytest.mark.slow
def test_a_log_on_a_full_disk_keeps_its_whole_trials_and_resumes_to_the_uninterrupted_bytes(small_disk, tmp_path):
    """On a full disk the log is cut back to its last whole trial and gets no end records (it had a
    footer and the magic appended after its failed write, and then read as damaged: "no complete
    trial"): it reads as a log that ends early, and ``--resume`` completes it to the bytes of a run
    that was never interrupted."""
    from pipeline.store.log import read_log

    out, reference = small_disk / "run", tmp_path / "reference"
    args = ["--no-progress", "--log-only", "--set", "designs=[poilc]", "--set", "trials=8"]
    done = cli("run", "--out", out, *args)
    assert done.returncode == 2 and done.stderr.startswith(f"error: {out}/"), done.stderr
    assert "No space left on device" in done.stderr and done.stderr.count("\n") == 1
    log = read_log(out / "poilc.mcap", "poilc")
    assert 0 < len(log.trials) < 8 and log.incomplete == "the file ends before its footer", log.incomplete
    moved = tmp_path / "run"
    shutil.copytree(out, moved)  # space again: the run goes on where there is room
    assert cli("run", "--out", moved, "--resume", *args).returncode == 0
    assert cli("run", "--out", reference, *args).returncode == 0
    assert (moved / "poilc.mcap").read_bytes() == (reference / "poilc.mcap").read_bytes()
