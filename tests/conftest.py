"""Shared fixtures (a small real run directory, made once per test session) and the grouping of
tests for pytest-xdist."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.execution.trials import run
from tests.helpers import small_config


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (``--dist loadgroup``, pyproject.toml), the tests of a module that share a
    module-scoped fixture run on one worker, so that the fixture (a whole run, a sweep) is made once,
    not once per worker; the other tests go to whichever worker is free."""
    for item in items:
        info = getattr(item, "_fixtureinfo", None)
        if info is None:
            continue
        shared = [name for name, defs in info.name2fixturedefs.items() if defs and defs[-1].scope == "module"]
        if shared:
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))


@pytest.fixture(autouse=True)
def _blas_variables_as_they_were():
    """Put back the BLAS thread variables after each test: a Dask ``LocalCluster`` started in this
    process (the sweep tests) sets ``OPENBLAS_NUM_THREADS=1`` here for good, which would read as a
    setting of the user's and turn the BLAS policy off for every later test
    (:func:`pipeline.resources.blas_policy_applies`), whose in-process results would then differ from the
    commands' in their last bits."""
    import os

    from pipeline.resources import BLAS_AUTO_ENV, BLAS_THREAD_VARIABLES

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
