"""The analysis cache and the horizon rule.

Oracles: a fresh analysis of the same log (the cache must give the same tables, bit for bit, and
deleting it must change nothing), an analysis of a log that differs in one trial (a stale cache
must never be read), brute-force products of every span (the horizon's bound must bound every one
of them, and the incremental span search must equal the search over all matrices), and the text of
the report's rows."""

from __future__ import annotations

import itertools
import shutil

import numpy as np
import polars as pl
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.analysis import cache as analysis_cache
from pipeline.analysis import spans as sp
from pipeline.analysis import tables as tb
from pipeline.analysis.tables import analyse
from pipeline.cli import main
from pipeline.config import load_config
from pipeline.errors import ConfigError
from pipeline.execution.trials import run
from pipeline.store.log import NOT_DECODED, read_log
from pipeline.store.rundir import cache_path
from tests.helpers import rewrite_gain, small_config

DESIGNS = "designs=[poilc, ptype, ddoilc, ddpilc]"


def equal(a, b) -> bool:
    return all(getattr(a, n).equals(getattr(b, n), null_equal=True) for n in ("metrics", "samples", "bounds"))


def drop_caches(out) -> None:
    for p in out.glob("*.cache.npz"):
        p.unlink()


@pytest.fixture
def counting(monkeypatch):
    """How often each design is analysed afresh, and extended from its cache."""
    calls = {"fresh": 0, "extended": 0}
    fresh, extended = tb.fresh_state, tb.extended_state

    def counted_fresh(*args, **kwargs):
        calls["fresh"] += 1
        return fresh(*args, **kwargs)

    def counted_extended(*args, **kwargs):
        state = extended(*args, **kwargs)
        calls["extended"] += state is not None
        return state

    monkeypatch.setattr(tb, "fresh_state", counted_fresh)
    monkeypatch.setattr(tb, "extended_state", counted_extended)
    return calls


@pytest.mark.slow
@pytest.mark.parametrize(
    "horizon, extra",
    [
        (3, ()),
        (100, ()),
        (3, ("uncertainty.output_noise=0.01", "update.decay_after=2")),
        (3, ("update.q_filter.cutoff=0.5", "update.q_filter.target=input")),
    ],
)
def test_an_extended_log_is_analysed_incrementally_with_the_tables_of_a_fresh_analysis(
    tmp_path, horizon, extra, counting
):
    """4 trials analysed (the cache written), the run extended to 6 and then 7 trials: each analysis
    extends the cache by the new trials only, and gives the tables of a fresh analysis of the same
    logs bit for bit, which are also those of a run of 7 trials from the start; with horizon 3 the
    spans longer than 3 trials are bounded, with 100 all are exact."""
    out = tmp_path / "run"
    sets = [DESIGNS, f"analysis.horizon={horizon}", *extra]  # also under noise, a decaying rate, a Q-filter
    config, source = small_config(out, *sets)
    run(config, source, show_progress=False)
    analyse(out, workers=1)
    assert counting == {"fresh": 4, "extended": 0}
    assert all(cache_path(out, d).is_file() for d in ("poilc", "ptype", "ddoilc", "ddpilc"))
    for trials in (6, 7):
        config, source = small_config(out, *sets, f"trials={trials}")
        run(config, source, show_progress=False, resume=True)
        incremental = analyse(out, workers=1)
        assert counting["fresh"] == 4, "the grown logs were analysed afresh, not extended"
        drop_caches(out)
        fresh = analyse(out, workers=1)
        assert equal(incremental, fresh)
        counting["fresh"] = 4
    assert counting["extended"] == 8
    other = tmp_path / "seven"
    config, source = small_config(other, *sets, "trials=7")
    run(config, source, show_progress=False)
    assert equal(analyse(other, workers=1), fresh)
    assert (fresh.metrics.height, fresh.samples.height) == (28, 28 * 50)
    # nothing new: the cache alone, no design computed again
    before = dict(counting)
    assert equal(analyse(out, workers=1), fresh) and counting == before


def test_the_cache_is_never_read_for_a_changed_log(small_run, tmp_path, counting):
    """A log whose trial 1 differs (one scalar of its gain) from the log the cache was made from:
    the design is analysed afresh, and its table shows the changed value."""
    import shutil

    out = tmp_path / "run"
    shutil.copytree(small_run, out)
    before = analyse(out, workers=1)
    rewrite_gain(out / "poilc.mcap", "poilc", 1, residual=123.0)
    counting["fresh"] = 0
    after = analyse(out, workers=1)
    assert counting["fresh"] == 1  # poilc only; the other designs from their caches
    residual = after.metrics.filter((pl.col("design") == "poilc") & (pl.col("trial") == 1))["residual"].item()
    assert residual == 123.0
    assert not before.metrics.equals(after.metrics)
    drop_caches(out)
    assert equal(analyse(out, workers=1), after)


def test_a_cache_of_other_code_or_another_horizon_or_damaged_is_not_used(small_run, tmp_path, counting, monkeypatch):
    import shutil

    out = tmp_path / "run"
    shutil.copytree(small_run, out)
    reference = analyse(out, workers=1)
    counting["fresh"] = 0
    assert equal(analyse(out, workers=1), reference) and counting["fresh"] == 0
    monkeypatch.setattr(analysis_cache, "code_version", lambda: "another version of the analysis")
    assert equal(analyse(out, workers=1), reference) and counting["fresh"] == 4
    from pipeline.store.manifest import read_manifest

    context = tb.cache_context(read_manifest(out))
    assert analysis_cache.load(out, "poilc", 100, context) is not None  # rewritten with this version
    assert analysis_cache.load(out, "poilc", 7, context) is None  # another horizon
    assert analysis_cache.load(out, "poilc", 100, context.replace("1.0", "0.5")) is None  # another update.*
    cache_path(out, "ddoilc").write_bytes(b"not a cache")
    assert analysis_cache.load(out, "ddoilc", 100, context) is None
    assert equal(analyse(out, workers=1), reference)
    # the cache of another design in this one's place
    shutil.copy2(cache_path(out, "ptype"), cache_path(out, "ddpilc"))
    counting["fresh"] = 0
    assert equal(analyse(out, workers=1), reference) and counting["fresh"] == 1


def test_a_partial_read_gives_the_digests_of_a_full_read(small_run):
    full = read_log(small_run / "ddoilc.mcap")
    part = read_log(small_run / "ddoilc.mcap", decode_from=2)
    assert part.digests == full.digests and len(set(full.digests)) == 4
    assert part.trials[:2] == [NOT_DECODED, NOT_DECODED] and part.decoded_from == 2
    assert [r.trial.trial for r in part.trials[2:]] == [2, 3]
    assert np.array_equal(part.trials[3].trial.y, full.trials[3].trial.y)


def brute(M: list[np.ndarray]) -> np.ndarray:
    """``norms[j, h] = ||M_(j+h) ... M_j||`` of every product (NaN where there is none)."""
    K = len(M)
    out = np.full((K, K), np.nan)
    for j in range(K):
        P = np.eye(M[0].shape[0])
        for h in range(K - j):
            P = M[j + h] @ P
            out[j, h] = np.linalg.norm(P, 2)
    return out


def contraction(rng, K, n, scale=0.3):
    base = np.eye(n) * 0.9 + 0.05 * rng.standard_normal((n, n))
    return [base + scale * rng.standard_normal((n, n)) / np.sqrt(n) for _ in range(K)]


def best_chain(block, L: int, H: int, start: int = 0) -> float:
    """The smallest product of ``block(j, a)`` over the splits of the ``L`` factors from ``start`` into
    pieces of at most ``H`` (by enumeration)."""
    best = np.inf
    for cut in itertools.product([0, 1], repeat=L - 1):
        pieces = np.diff([0, *[i + 1 for i, c in enumerate(cut) if c], L])
        if pieces.max() <= H:
            starts = start + np.concatenate([[0], np.cumsum(pieces)[:-1]])
            best = min(best, float(np.prod([block(j, a) for j, a in zip(starts, pieces, strict=True)])))
    return best


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1), K=st.integers(1, 13), H=st.integers(1, 15), decay=st.sampled_from([1.0, 0.7, 1.4])
)
def test_the_bound_beyond_the_horizon_bounds_every_product(seed, K, H, decay):
    """Every product of a span longer than the horizon is at most the bound, which lies between the
    best chain of each product's own blocks (exact norms where they start: the tightest such bound)
    and the best chain of the worst blocks of the whole campaign; each group of start trials
    bounds its blocks by their largest Frobenius norm where that is below the campaign's worst."""
    rng = np.random.default_rng(seed)
    M = [m * decay ** (k // max(H, 1)) for k, m in enumerate(contraction(rng, K, 5))]
    spans = sp.span_norms(M, H)
    norms = brute(M)
    worst = np.nanmax(norms, axis=0)
    h_exact = min(K, H)
    assert spans.exact_spans == h_exact
    np.testing.assert_allclose(spans.worst[:h_exact], worst[:h_exact], rtol=1e-12)
    np.testing.assert_allclose(spans.first, norms[0], rtol=1e-12)
    fro = np.full((K, K), -np.inf)  # the Frobenius norm of every product
    for j in range(K):
        P = np.eye(5)
        for h in range(K - j):
            P = M[j + h] @ P
            fro[j, h] = np.linalg.norm(P)
    for g in range(spans.groups.shape[0]):  # each group's largest Frobenius norm per span
        np.testing.assert_allclose(spans.groups[g], fro[g * H : (g + 1) * H, :h_exact].max(axis=0), rtol=1e-12)
    for h in range(h_exact, K):
        assert np.all(norms[: K - h, h] <= spans.worst[h])  # an upper bound of every product of the span
        own = max(best_chain(lambda j, a: norms[j, a - 1], h + 1, H, j) for j in range(K - h))
        campaign = best_chain(lambda j, a: worst[a - 1], h + 1, H)
        assert own * (1 - 1e-12) <= spans.worst[h] <= campaign * (1 + 1e-8)  # (each block raised by 1e-10)
    assert np.all(spans.argmax[h_exact:] == -1)
    # the fitted envelope of the bounded spans bounds every logged product
    from pipeline.analysis.bounds import fit_envelope

    env = fit_envelope(spans.worst)
    if K >= 2:
        assert np.all(np.nan_to_num(norms, nan=0.0) <= env.C * env.lam ** np.arange(K) * (1 + 1e-9))


def test_groups_of_start_trials_keep_a_late_decay_that_the_campaigns_worst_blocks_lose():
    """Matrices that expand for 6 trials, then contract hard: with a horizon of 3, the worst blocks
    of the whole campaign (one group) bound long spans by a growing chain, while groups of start
    trials see the contraction of the late trials."""
    rng = np.random.default_rng(4)
    M = [m * (1.5 if k < 6 else 0.2) for k, m in enumerate(contraction(rng, 14, 4, scale=0.05))]
    spans = sp.span_norms(M, 3)
    one_group = sp.chain_bound(spans.worst[:3], 14, 4)  # the worst blocks of the whole campaign
    assert np.all(spans.worst[3:] <= one_group) and spans.worst[-1] < 1e-3 * one_group[-1]
    assert np.all(np.nan_to_num(brute(M)[:, 3:], nan=0.0) <= spans.worst[3:][None])  # and still bounds every product


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    K=st.integers(1, 12),
    extra=st.integers(1, 5),
    H=st.integers(1, 14),
    kind=st.sampled_from(["random", "ties", "rank one"]),
)
def test_extending_the_spans_equals_the_search_over_all_matrices_bit_for_bit(seed, K, extra, H, kind):
    rng = np.random.default_rng(seed)
    n = 6
    if kind == "ties":
        M = [np.eye(n) * 0.9 + 0.1 * np.ones((n, n)) / n] * (K + extra)
    elif kind == "rank one":
        u, v = rng.standard_normal(n), rng.standard_normal(n)
        M = [np.outer(u, v) * rng.uniform(0.5, 1.0) for _ in range(K + extra)]
    else:
        M = contraction(rng, K + extra, n)
    whole = sp.span_norms(M, H)
    part = sp.span_norms(M[:K], H)
    start = max(0, K - H + 1)
    grown = sp.extend_spans(part, M[start:], start, H)
    for field in ("first", "worst", "argmax"):
        assert np.array_equal(getattr(grown, field), getattr(whole, field)), field
    assert grown.exact == whole.exact and np.array_equal(grown.running, whole.running)
    assert np.array_equal(grown.groups, whole.groups)


def test_the_report_row_says_which_spans_were_computed_and_which_bounded(tmp_path):
    out = tmp_path / "run"
    config, source = small_config(out, "designs=[poilc, ddoilc]", "trials=6", "analysis.horizon=4")
    run(config, source, show_progress=False)
    bounds = analyse(out, workers=1).bounds
    rows = bounds.filter(pl.col("check").str.starts_with("(42) fitted"))
    assert rows.height == 2
    for note in rows["note"]:
        assert (
            "spans of 1 to 4 trials computed exactly (18 products), spans of 5 to 6 trials (3 products) bounded "
            "above by a sub-multiplicative chain of the exact worst blocks (analysis.horizon = 4; an upper bound"
            in note
        ), note
    config, source = small_config(out, "designs=[poilc, ddoilc]", "trials=6")
    run(config, source, show_progress=False, force=True)
    notes = analyse(out, workers=1).bounds.filter(pl.col("check").str.starts_with("(50) fitted"))["note"]
    assert all(n.startswith("lambda from 6 span lengths over 21 products; worst single span") for n in notes)


@pytest.mark.slow
def test_the_horizon_is_validated_and_the_cache_is_a_file_of_the_run(tmp_path, capsys):
    with pytest.raises(ConfigError, match=r"analysis\.horizon"):
        load_config(None, ["analysis.horizon=0"])
    with pytest.raises(ConfigError, match=r"analysis\.colour"):
        load_config(None, ["analysis.colour=1"])
    out = tmp_path / "run"
    small = ["--set", "trials=2", "--set", "designs=[ptype]", "--set", "N=5", "--no-progress"]
    assert main(["run", "--out", str(out), *small]) == 0
    assert cache_path(out, "ptype").is_file()
    assert main(["check", str(out)]) == 0
    assert main(["run", "--out", str(out), *small, "--force"]) == 0  # the cache is ours: replaced with the run
    (out / "other.cache.npz").write_bytes(b"x")  # no design of this run: not ours
    capsys.readouterr()
    assert main(["run", "--out", str(out), *small, "--force"]) == 2
    assert "other.cache.npz" in capsys.readouterr().err
    (out / "other.cache.npz").unlink()
    cache_path(out, "ptype").unlink()
    victim = tmp_path / "victim"
    victim.write_bytes(b"mine")
    cache_path(out, "ptype").symlink_to(victim)
    assert main(["analyse", str(out)]) == 2
    assert "ptype.cache.npz (a symlink)" in capsys.readouterr().err
    assert victim.read_bytes() == b"mine"


def test_a_campaign_is_analysed_incrementally_after_each_record(tmp_path, counting):
    """A measured campaign (its log rewritten whole by each record): after each recorded trial the
    analysis extends the cache by that trial, with the tables of a fresh analysis."""
    from pipeline.campaign import Campaign
    from tests.helpers import CASE, measure

    out, measured = tmp_path / "rig", tmp_path / "measured"
    measured.mkdir()
    campaign = Campaign.start(out, overrides=[*CASE[:-1], "trials=5", "analysis.horizon=2"])
    for k in range(5):
        nxt = campaign.next_input()
        campaign.record(measure(nxt.u, measured / f"trial_{k}.csv"))
        counting["fresh"] = counting["extended"] = 0
        tables = analyse(out, workers=1)
        assert counting == ({"fresh": 1, "extended": 0} if k == 0 else {"fresh": 0, "extended": 1}), k
    drop_caches(out)
    assert equal(analyse(out, workers=1), tables)
    assert tables.bounds.filter(pl.col("note").str.starts_with("not available")).height > 0  # measured: no J_k


@pytest.mark.parametrize("H", [1, 3, 20])
def test_the_large_matrix_path_has_the_same_horizon_rule(H, monkeypatch):
    """Above DENSE_MAX each chain of products is formed in turn: the same exact spans, groups and
    bound (up to the rounding of forming the products one by one)."""
    M = contraction(np.random.default_rng(9), 11, 6)
    dense = sp.span_norms(M, H)
    monkeypatch.setattr(sp, "DENSE_MAX", 0)
    chain = sp.span_norms(M, H)
    np.testing.assert_allclose(chain.worst, dense.worst, rtol=1e-12)
    np.testing.assert_allclose(chain.groups, dense.groups, rtol=1e-12)
    np.testing.assert_allclose(chain.first, dense.first, rtol=1e-12)
    assert chain.exact == dense.exact == min(11, H) and chain.running is None


def test_a_forged_cache_is_found_by_check_and_so_are_the_tables_made_from_it(small_run, tmp_path):
    from pipeline.analysis import cache
    from pipeline.analysis.tables import cache_context, horizon_of
    from pipeline.store.manifest import read_manifest
    from tests.helpers import cli

    out = tmp_path / "run"
    shutil.copytree(small_run, out)
    assert cli("analyse", out).returncode == 0  # the tables and the caches of this code
    done = cli("check", out)
    assert done.returncode == 0 and "hold what a fresh analysis of the logs gives" in done.stdout, done.stdout
    manifest = read_manifest(out)
    state = cache.load(out, "poilc", horizon_of(manifest), cache_context(manifest))
    assert state is not None
    state.rows[2]["rmse"] *= 0.5  # rewritten under its key: the cache serves it
    cache.save(out, state)
    done = cli("check", out)
    assert done.returncode == 1
    assert (
        f"problem: {out / 'poilc.cache.npz'}: its rows are not those of a fresh analysis of the log "
        "(column 'rmse', row 2): altered or damaged; delete it (a cache never changes a result)"
    ) in done.stdout
    assert cli("analyse", out).returncode == 0  # the forged rows reach the tables
    done = cli("check", out)
    assert done.returncode == 1
    assert (
        f"problem: {out / 'metrics.parquet'}: not the numbers of a fresh analysis of the logs (column 'rmse', row 2)"
        in (done.stdout)
    )
    (out / "poilc.cache.npz").unlink()
    assert cli("analyse", out).returncode == 0
    assert cli("check", out).returncode == 0


def test_a_cache_that_unpacks_to_more_than_its_log_can_hold_is_never_unpacked(small_run, tmp_path, monkeypatch):
    import zipfile

    from pipeline.analysis import cache
    from pipeline.analysis.tables import cache_context, horizon_of
    from pipeline.store.manifest import read_manifest

    out = tmp_path / "run"
    shutil.copytree(small_run, out)
    path = out / "poilc.cache.npz"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z, z.open("big.npy", "w", force_zip64=True) as f:
        zeros = b"\0" * (1 << 20)
        for _ in range(96):  # 96 MiB of zeros, about 100 kB on disk
            f.write(zeros)
    assert path.stat().st_size < 1 << 20
    monkeypatch.setattr(cache.np, "load", lambda *a, **k: pytest.fail("np.load of a zip bomb"))
    manifest = read_manifest(out)
    assert cache.load(out, "poilc", horizon_of(manifest), cache_context(manifest)) is None
