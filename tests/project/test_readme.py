"""The README's headline numbers are what the default run gives.

The default run (``params.yaml``, seed 0) is run here in full, 100 trials of the
four designs, and compared with the numbers the README prints: the RMSE table
(``%.3e``: four significant digits) and, in the table of the convergence
theorems, POILC's fitted ``lambda_1``, ``C_1`` and ``lambda_2``, ``C_2`` (three
significant digits).  Tolerance: half a unit in the last printed digit,
relative (5e-4 for the RMSE, 5e-3 for the fitted constants), so a change of the
code's numbers fails here unless the README is changed with it.  The same
machine's logs are bit-identical from run to run; another BLAS may move the last
digits of POILC's smallest RMSE values (1e-10 at trial 99), which is what the
tolerance is not for: update the README then.
"""

from __future__ import annotations

import re

import pytest

from pipeline.analysis.tables import analyse
from pipeline.config import load_config
from pipeline.execution.trials import run
from tests.helpers import ROOT

README = (ROOT / "README.md").read_text()


def readme_rmse() -> tuple[list[int], dict[str, list[float]]]:
    """The RMSE block of the README: trials and, per design, the printed values."""
    block = README.split("RMSE            k=0", 1)[1].split("```", 1)[0]
    header = "RMSE            k=0" + block.splitlines()[0]
    trials = [int(k) for k in re.findall(r"k=(\d+)", header)]
    rows = {}
    for line in block.splitlines()[1:]:
        if line.strip():
            name, *values = line.split()
            rows[name] = [float(v) for v in values]
    return trials, rows


def readme_fit(symbol: str) -> tuple[float, float]:
    """``(lambda, C)`` of the README's line "`lambda_1 = 0.791`, `C_1 = 15.0`"."""
    i = symbol[-1]
    m = re.search(rf"`lambda_{i} = ([0-9.]+)`, `C_{i} = ([0-9.]+)`", README)
    assert m, f"no lambda_{i} in the README"
    return float(m.group(1)), float(m.group(2))


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("readme") / "paper"
    config, source = load_config(ROOT / "params.yaml", [f"out={out}"])
    manifest = run(config, source, show_progress=False)
    assert manifest.status == "complete"
    return analyse(out)


def test_the_readme_parses():
    trials, rows = readme_rmse()
    assert trials == [0, 5, 10, 20, 50, 99] and set(rows) == {"poilc", "ptype", "ddoilc", "ddpilc"}
    assert all(len(v) == len(trials) for v in rows.values())


@pytest.mark.slow
def test_rmse_table_of_the_readme(default_run):
    import polars as pl

    trials, rows = readme_rmse()
    metrics = default_run.metrics
    for design, printed in rows.items():
        got = metrics.filter(pl.col("design") == design).sort("trial")["rmse"].to_list()
        assert len(got) == 100
        for k, value in zip(trials, printed, strict=True):
            assert got[k] == pytest.approx(value, rel=5e-4), (design, k, got[k], value)


@pytest.mark.slow
@pytest.mark.parametrize("condition", ["42", "50"])
def test_fitted_decay_of_the_readme(default_run, condition):
    import polars as pl

    lam, C = readme_fit("lambda_1" if condition == "42" else "lambda_2")
    row = default_run.bounds.filter(
        (pl.col("design") == "poilc") & pl.col("check").str.starts_with(f"({condition}) fitted")
    )
    assert row.height == 1
    assert row["observed"][0] == pytest.approx(lam, rel=5e-3) and row["C"][0] == pytest.approx(C, rel=5e-3)
    assert row["holds"][0] is True
