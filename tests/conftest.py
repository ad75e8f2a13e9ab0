"""Shared fixtures: a small real run directory, made once per test session."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.config import load_config
from pipeline.execution.trials import run


@pytest.fixture(autouse=True)
def _blas_variables_as_they_were():
    """Put back the BLAS thread variables after each test: a Dask ``LocalCluster`` started in this
    process (the sweep tests) sets ``OPENBLAS_NUM_THREADS=1`` here for good, which would read as a
    setting of the user's and turn the BLAS policy off for every later test
    (:func:`pipeline.cores.blas_policy_applies`), whose in-process results would then differ from the
    commands' in their last bits."""
    import os

    from pipeline.cores import BLAS_AUTO_ENV, BLAS_THREAD_VARIABLES

    names = (*BLAS_THREAD_VARIABLES, BLAS_AUTO_ENV)
    saved = {name: os.environ.get(name) for name in names}
    yield
    for name, value in saved.items():
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value


def rewrite_gain(path, design: str, trial: int, **changes) -> None:
    """Rewrite the log at ``path`` with the gain of ``trial`` changed (``dataclasses.replace``), as a
    forged or damaged log would have it; every other message as it was."""
    import dataclasses

    from pipeline.store.log import TOPICS, LogWriter, read_log

    log = read_log(path)
    meta = {k: v for k, v in log.metadata.items() if k not in ("format_version", "design", "crc32")}
    with LogWriter(path, design, meta) as writer:
        for rec in log.trials:
            gain = dataclasses.replace(rec.gain, **changes) if rec.trial.trial == trial else rec.gain
            for topic, attr in TOPICS.items():
                writer.write(topic, gain if attr == "gain" else getattr(rec, attr))
            writer.end_trial()


def small_config(tmp_path, *overrides):
    config, source = load_config(None, [f"out={tmp_path}", "trials=4", *overrides])
    return config, source


@pytest.fixture(scope="session")
def small_run(tmp_path_factory):
    """A 4-trial run of the four designs on the case study."""
    out = tmp_path_factory.mktemp("run") / "paper"
    config, source = small_config(out)
    manifest = run(config, source, show_progress=False)
    assert manifest.status == "complete"
    return out


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
