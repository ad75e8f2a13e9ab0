"""Shared fixtures: a small real run directory, made once per test session."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.execution.trials import run
from tests.helpers import small_config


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
