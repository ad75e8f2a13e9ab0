"""Independent work on several cores: the designs of a run, their analyses, figures beside the timeline.

Each job is a whole design (or a whole output file), computed single-threaded
exactly as it would be alone, so the results are bit-identical whether they
run in parallel or not.  :func:`imap` and :func:`map_ordered` run jobs in
forked worker processes (POSIX): a fork starts at once and inherits the
imported modules (Linux only; elsewhere the jobs run in this process); those jobs compute with numpy only (a forked child must not
call into polars, whose thread pool the fork may leave locked).
:func:`background` spawns a fresh process for a job that needs such libraries.  Elsewhere (no ``fork``), with one
core, with one job, or with ``POILC_WORKERS=1`` the jobs run one after the
other in this process.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Any, Callable, Iterable, Iterator

#: environment variable capping the number of worker processes
WORKERS_ENV = "POILC_WORKERS"
#: set by the command line when it chose the BLAS thread count itself (the user did not)
BLAS_AUTO_ENV = "POILC_BLAS_AUTO"
#: lifted size ``N * max(l, m)`` from which BLAS uses every core (when the CLI chooses)
BLAS_THREADS_FROM = 500


def blas_threads(size: int) -> int | None:
    """The BLAS thread count for lifted matrices of ``size``: every core for large ones, when the
    command line chose the default (one thread: small matrices lose to thread wake-ups); None:
    leave the user's setting alone."""
    if os.environ.get(BLAS_AUTO_ENV) != "1":
        return None
    return cores() if size >= BLAS_THREADS_FROM else 1


def blas_limits(size: int):
    """A context manager applying :func:`blas_threads` (no-op when it is None)."""
    import contextlib

    n = blas_threads(size)
    if n is None:
        return contextlib.nullcontext()
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=n, user_api="blas")


def cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def workers(jobs: int) -> int:
    """How many worker processes to use for ``jobs`` independent jobs (1: in this process)."""
    if jobs <= 1 or not sys.platform.startswith("linux"):  # fork is unsafe on macOS, absent on Windows
        return 1
    try:
        cap = int(os.environ.get(WORKERS_ENV, "0"))
    except ValueError:
        cap = 0
    n = min(jobs, cores())
    return max(1, min(n, cap) if cap > 0 else n)


def imap(fn: Callable[..., Any], args: Iterable[tuple], n_workers: int | None = None) -> Iterator[tuple[int, Any]]:
    """``(index, fn(*args[index]))`` for each job, in completion order; exceptions propagate."""
    jobs = list(args)
    n = workers(len(jobs)) if n_workers is None else n_workers
    if n <= 1:
        for i, a in enumerate(jobs):
            yield i, fn(*a)
        return
    with ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("fork")) as pool:
        futures: dict[Future, int] = {pool.submit(fn, *a): i for i, a in enumerate(jobs)}
        from concurrent.futures import as_completed

        for future in as_completed(futures):
            yield futures[future], future.result()


def map_ordered(fn: Callable[..., Any], args: Iterable[tuple], n_workers: int | None = None) -> list[Any]:
    """``[fn(*a) for a in args]``, computed in parallel when :func:`workers` allows."""
    jobs = list(args)
    out: list[Any] = [None] * len(jobs)
    for i, result in imap(fn, jobs, n_workers):
        out[i] = result
    return out


def background(fn: Callable[..., Any], *args) -> Callable[[], Any]:
    """Start ``fn(*args)`` in a new (spawned) process when a second core exists; returns a function
    that waits for it and gives its result (or runs it there and then when there is no second core).

    Spawned, not forked: the job may use libraries with thread pools of their own
    (polars, rerun), which a fork of this process could leave locked.  ``fn`` and
    ``args`` must be picklable (a module-level function, paths).
    """
    if workers(2) < 2:
        return lambda: fn(*args)
    pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))
    future = pool.submit(fn, *args)

    def wait() -> Any:
        try:
            return future.result()
        finally:
            pool.shutdown()

    return wait
