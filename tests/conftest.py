"""Shared fixtures: a small real run directory, made once per test session."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.config import load_config
from pipeline.execution.trials import run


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
