"""dvc.yaml: ``dvc repro`` from scratch offline, then a no-op, then only what a changed parameter touches.

DVC is not a dependency of the project (docs/dvc.md): this test runs where a
``dvc`` executable is found (``$POILC_DVC``, else on ``PATH``) and is skipped
elsewhere, unless ``POILC_REQUIRE_DVC=1`` (as ``.ci/run`` sets it), where a
missing DVC is a failure.  It copies the repository's files to a new git
repository with a tiny parameter set (3 trials, 2 sweep seeds), with this
Python first on ``PATH`` so that the stages' ``python -m pipeline`` is ours.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers import ROOT

STAGES = ("run", "analyse", "figures", "view", "sweep")


def dvc_executable() -> str | None:
    return os.environ.get("POILC_DVC") or shutil.which("dvc")


@pytest.fixture(scope="module")
def dvc():
    exe = dvc_executable()
    if exe is None:
        if os.environ.get("POILC_REQUIRE_DVC") == "1":
            pytest.fail("POILC_REQUIRE_DVC=1 but no dvc executable (set POILC_DVC or put dvc on PATH)")
        pytest.skip("DVC is not installed here (it is not a dependency; see docs/dvc.md)")
    return exe


def _copy_repository(dest: Path) -> None:
    files = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout.split()
    for name in files:
        if name.startswith("data/") or not (ROOT / name).is_file():
            continue
        (dest / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, dest / name)


def _set(params: Path, pattern: str, replacement: str) -> None:
    text, n = re.subn(pattern, replacement, params.read_text(), count=1, flags=re.M)
    assert n == 1, pattern
    params.write_text(text)


def test_dvc_repro_from_scratch_then_nothing_then_only_what_changed(dvc, tmp_path):
    repo = tmp_path / "repo"
    repo.mkdir()
    _copy_repository(repo)
    params = repo / "params.yaml"
    _set(params, r"^trials: \d+", "trials: 3")
    _set(params, r"^  seeds: \d+", "  seeds: 2")
    env = {
        **os.environ,
        "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
        "DVC_NO_ANALYTICS": "1",
    }
    env.pop("PYTHONDONTWRITEBYTECODE", None)  # as on a user's machine: the stages write __pycache__ into deps
    git = ["git", "-c", "user.name=test", "-c", "user.email=test@example.invalid"]
    for cmd in (["init", "-q"], ["add", "-A"], ["commit", "-qm", "copy"]):
        subprocess.run(git + cmd, cwd=repo, check=True, env=env)

    def repro() -> tuple[set[str], str]:
        done = subprocess.run([dvc, "repro"], cwd=repo, env=env, capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stdout + done.stderr
        return set(re.findall(r"Running stage '([a-z]+)'", done.stdout)), done.stdout

    ran, _ = repro()
    assert ran == set(STAGES)
    out = repo / "data" / "runs" / "paper"
    for name in (
        "manifest.json",
        "poilc.mcap",
        "metrics.parquet",
        "bounds.parquet",
        "run.rrd",
        "figures/fig6_rmse.png",
    ):
        assert (out / name).is_file(), name
    assert (repo / "data" / "sweeps" / "seeds" / "seed-0001" / "metrics.parquet").is_file()
    assert (repo / "data" / "sweeps" / "seeds" / "figures" / "fig6_rmse_sweep.png").is_file()

    ran, text = repro()
    assert ran == set() and "Data and pipelines are up to date" in text

    _set(params, r"^  seeds: \d+", "  seeds: 3")  # only the sweep reads sweep.*
    ran, _ = repro()
    assert ran == {"sweep"}
    assert (repo / "data" / "sweeps" / "seeds" / "seed-0002" / "metrics.parquet").is_file()

    _set(params, r"^  alpha: [0-9.]+", "  alpha: 0.03")  # ptype.alpha: the run and all that follows from it
    ran, _ = repro()
    assert ran == set(STAGES)


def test_the_run_and_sweep_stages_declare_every_section_a_run_reads():
    """A parameter a run reads but dvc.yaml does not declare would change results without `dvc repro`
    re-running anything: every top-level key of the configuration but those that say where a run goes
    (``out`` for the sweep, whose runs it places) and the run's own place (``spawn_key``) is declared."""
    import yaml

    from pipeline.config import Config

    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    keys = set(Config.model_fields)
    assert keys - set(stages["run"]["params"]) == set()
    assert keys - {p for p in stages["sweep"]["params"] if "." not in p} == {"out", "spawn_key"}
