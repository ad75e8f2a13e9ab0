"""Parallel work gives the same results as sequential work."""

from __future__ import annotations

import os

import pytest

from pipeline import parallel
from pipeline.analysis import analyse


def square(x):
    return x * x, os.getpid()


def test_map_ordered_keeps_the_order_and_uses_other_processes(monkeypatch):
    monkeypatch.setenv(parallel.WORKERS_ENV, "2")
    results = parallel.map_ordered(square, [(i,) for i in range(6)])
    assert [r for r, _ in results] == [i * i for i in range(6)]
    if parallel.workers(6) > 1:
        assert {pid for _, pid in results} != {os.getpid()}


def test_one_worker_runs_here(monkeypatch):
    monkeypatch.setenv(parallel.WORKERS_ENV, "1")
    assert {pid for _, pid in parallel.map_ordered(square, [(1,), (2,)])} == {os.getpid()}


def test_analysis_tables_are_the_same_in_parallel(small_run, monkeypatch):
    monkeypatch.setenv(parallel.WORKERS_ENV, "1")
    one = analyse(small_run)
    monkeypatch.setenv(parallel.WORKERS_ENV, "2")
    two = analyse(small_run)
    for name in ("metrics", "samples", "bounds"):
        assert getattr(one, name).equals(getattr(two, name)), name


def test_errors_in_a_worker_reach_the_caller(monkeypatch):
    monkeypatch.setenv(parallel.WORKERS_ENV, "2")
    with pytest.raises(ZeroDivisionError):
        parallel.map_ordered(divmod, [(1, 1), (1, 0)])


def test_blas_threads_policy(monkeypatch):
    monkeypatch.delenv(parallel.BLAS_AUTO_ENV, raising=False)
    assert parallel.blas_threads(5000) is None  # the user's (or the environment's) setting is kept
    monkeypatch.setenv(parallel.BLAS_AUTO_ENV, "1")
    assert parallel.blas_threads(50) == 1
    assert parallel.blas_threads(parallel.BLAS_THREADS_FROM) == parallel.cores()
