"""How work uses the machine: the BLAS thread policy, pools of independent jobs, and the memory check.

BLAS runs single-threaded for small lifted matrices and on every core from
:data:`BLAS_THREADS_FROM` (:func:`lifted_size`), when the command line chose the
default (:func:`single_threaded_blas_by_default`); the user's own setting is
left alone.  Each job is a whole design, computed single-threaded exactly as it
would be alone, so the results are bit-identical whether the jobs run in
parallel or not: :func:`imap` and :func:`map_ordered` run them in forked worker
processes (POSIX: a fork starts at once and inherits the imported modules;
Linux only, elsewhere the jobs run in this process); those jobs compute with
numpy only (a forked child must not call into polars, whose thread pool the fork
may leave locked).  With one core, one job, or ``POILC_WORKERS=1`` the jobs run
one after the other in this process.  The run's helper processes are
:mod:`pipeline.execution.helper_processes`.  :func:`refuse_beyond_memory` refuses a configuration whose
designs would need more than the machine's physical memory (:func:`footprint`).
"""

from __future__ import annotations

import multiprocessing
import os
import sys
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Any

#: environment variable capping the number of worker processes
WORKERS_ENV = "POILC_WORKERS"
#: set by the command line when it chose the BLAS thread count itself (the user did not)
BLAS_AUTO_ENV = "POILC_BLAS_AUTO"
#: lifted size ``N * max(l, m)`` from which BLAS uses every core (when the CLI chooses)
BLAS_THREADS_FROM = 500


def lifted_size(N: int, l: int, m: int) -> int:  # noqa: E741
    """The size that sets the BLAS policy: ``N * max(l, m)``, the larger side of the lifted
    matrices (``G_k`` is ``(N*m, N*l)``) of trials of ``N`` samples, ``l`` inputs, ``m`` outputs."""
    return N * max(l, m)


def trial_lifted_size(trial) -> int:
    """:func:`lifted_size` of a logged trial (``u``: ``(N, l)``, ``y``: ``(N, m)``)."""
    N, l = trial.u.shape  # noqa: E741
    return lifted_size(N, l, trial.y.shape[1])


def blas_policy_applies() -> bool:
    """Whether this process computes with the BLAS thread policy: the command line chose it
    (:func:`single_threaded_blas_by_default`), or, in a program of the user's (the Python API), no
    BLAS thread variable is set, so that the API computes what the commands compute, bit for bit;
    with a variable of the user's, their setting is left alone."""
    return os.environ.get(BLAS_AUTO_ENV) == "1" or not any(v in os.environ for v in BLAS_THREAD_VARIABLES)


def blas_threads(size: int) -> int | None:
    """The BLAS thread count for lifted matrices of ``size``: every core for large ones (one thread
    for small ones: they lose to thread wake-ups), where :func:`blas_policy_applies`; None: leave the
    user's setting alone."""
    if not blas_policy_applies():
        return None
    return cores() if size >= BLAS_THREADS_FROM else 1


def blas_limits(size: int):
    """A context manager applying :func:`blas_threads` (no-op when it is None)."""
    import contextlib

    n = blas_threads(size)
    if n is None:
        return contextlib.nullcontext()
    if os.environ.get("OPENBLAS_NUM_THREADS") != str(n):
        # scipy brings its own OpenBLAS, loaded by its first import; a library loaded inside the
        # limits keeps the thread count of the environment (the command line's single thread, or
        # all cores in a program that set nothing), and where scipy was first imported (inside a
        # run's trial loop, or before a replay's) would decide how the Riccati residual and the
        # large norms are computed, and so their last bits: load it first, so that every BLAS of
        # the process runs on the same cores (not needed where the environment gives a library
        # loaded later this very count: a small analysis of the command line imports no scipy)
        import importlib

        importlib.import_module("scipy.linalg")
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=n, user_api="blas")


def cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def physical_memory() -> int | None:
    """The machine's physical memory in bytes (``SC_PHYS_PAGES * SC_PAGE_SIZE``), None where unknown.

    The total, not what is free now (``MemAvailable``): a configuration is refused only when it
    could not run on this machine at all, and the answer does not change from one run to the next.
    """
    try:
        pages, size = os.sysconf("SC_PHYS_PAGES"), os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):
        return None
    return pages * size if pages > 0 and size > 0 else None


def footprint(config, n: int, l: int, m: int) -> list[tuple[str, str, int]]:  # noqa: E741
    """``[(keys, what, bytes)]``: a lower bound of the memory of each design of ``config`` (its trial loop
    and the analysis of one of its trials) on an ``(n, l, m)`` plant, largest first."""
    from stages.laws import DESIGNS
    from stages.laws.base import Dims

    N = config.N
    dims = Dims(N=N, n=n, l=l, m=m, trials=config.trials)
    # one trial: x, y, u, e, r and the plant's Jacobians along it; the bound checks of one trial: the
    # plant's lifted Jacobian J_k, L_k and I - L_k J_k
    trial = N * (n * n + n * l + m * n + 2 * n + 3 * m + l)
    analysis = 3 * lifted_size(N, l, m) ** 2
    out = []
    for name in config.designs:
        hook = DESIGNS[name].footprint
        parts = [
            ("N", "one trial and its Jacobians", trial),
            ("N", "the bound checks of one trial: J_k, L_k, I - L_k J_k", analysis),
        ]
        parts += hook(getattr(config, name), dims) if hook is not None else []
        keys, what, _ = max(parts, key=lambda part: part[2])
        out.append((keys, f"{name}: {what}", 8 * sum(part[2] for part in parts)))
    return sorted(out, key=lambda part: -part[2])


def refuse_beyond_memory(config, n: int, l: int, m: int) -> None:  # noqa: E741
    """Refuse a configuration whose designs need more memory
    than the machine has (:func:`physical_memory`), before anything is allocated: a
    :class:`~pipeline.errors.ConfigError` naming the keys that size the largest part."""
    from pipeline.errors import ConfigError

    limit = physical_memory()
    if limit is None or not config.designs:
        return
    keys, what, need = footprint(config, n, l, m)[0]
    if need > limit:
        values = ", ".join(f"{key} = {_show(_value(config, key))}" for key in keys.split(", "))
        raise ConfigError(
            f"{values}: the run would need at least {_bytes(need)} of memory ({what}), more than this "
            f"machine's {_bytes(limit)} of physical memory"
        )


def _value(config, key: str):
    node = config
    for part in key.split("."):
        node = getattr(node, part)
    return node


def _show(value) -> str:
    if isinstance(value, int) and value.bit_length() > 64:
        return f"an integer of about 10^{int((value.bit_length() - 1) * 0.30103)}"
    return str(value)


def _bytes(b: int) -> str:
    if b >= 1 << 90:  # (str() of an int of more than 4300 digits raises)
        return f"about 10^{int((b.bit_length() - 1) * 0.30103)} bytes"
    for unit, size in (("TiB", 1 << 40), ("GiB", 1 << 30), ("MiB", 1 << 20)):
        if b >= size:
            return f"{b / size:.3g} {unit}"
    return f"{b} bytes"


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


def imap(
    fn: Callable[..., Any],
    args: Iterable[tuple],
    n_workers: int | None = None,
    meanwhile: Callable[[], Any] | None = None,
) -> Iterator[tuple[int, Any]]:
    """``(index, fn(*args[index]))`` for each job, in completion order; exceptions propagate.
    ``meanwhile()`` is called here once every job is handed to the workers (forked by then: it
    may start threads); not at all when the jobs run in this process."""
    jobs = list(args)
    n = workers(len(jobs)) if n_workers is None else n_workers
    if n <= 1:
        for i, a in enumerate(jobs):
            yield i, fn(*a)
        return
    with ProcessPoolExecutor(
        max_workers=n,
        mp_context=multiprocessing.get_context("fork"),
        initializer=exit_with_parent,
        initargs=(os.getpid(),),
    ) as pool:
        futures: dict[Future, int] = {pool.submit(fn, *a): i for i, a in enumerate(jobs)}
        from concurrent.futures import as_completed

        if meanwhile is not None:
            meanwhile()

        for future in as_completed(futures):
            yield futures[future], future.result()


#: seconds between a pool worker's checks that the process that started it is still there
PARENT_CHECK = 0.2


def exit_with_parent(parent: int) -> None:
    """A pool worker's initializer: a thread that ends the worker as soon as ``parent``, the process
    that started it, is gone (even killed).  A worker left behind would wait for jobs forever, and a
    forked one holds the run directory's lock it inherited: no command could write there again."""
    import threading
    import time

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_CHECK)
        os._exit(1)

    threading.Thread(target=watch, name="parent watch", daemon=True).start()


def map_ordered(
    fn: Callable[..., Any],
    args: Iterable[tuple],
    n_workers: int | None = None,
    meanwhile: Callable[[], Any] | None = None,
) -> list[Any]:
    """``[fn(*a) for a in args]``, computed in parallel when :func:`workers` allows (``meanwhile``:
    see :func:`imap`)."""
    jobs = list(args)
    out: list[Any] = [None] * len(jobs)
    for i, result in imap(fn, jobs, n_workers, meanwhile):
        out[i] = result
    return out


BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def single_threaded_blas_by_default() -> None:
    """BLAS single-threaded unless the user chose a thread count.

    The case study's matrices are 50 x 50, where OpenBLAS's thread wake-ups cost
    more than they save (the gain design ran 10 times slower with two threads on
    the 2-core development machine), and thread counts can change the last bits of
    results.  Takes effect only before numpy is first imported, which is why the
    commands import it lazily; the manifest's ``blas`` entry records the setting.
    Lifted matrices from ``N * max(l, m) = 500`` on use every core instead
    (:func:`blas_threads`), the same in a run, its resume and
    its replay.
    """
    if "numpy" not in sys.modules and not any(v in os.environ for v in BLAS_THREAD_VARIABLES):
        os.environ["OPENBLAS_NUM_THREADS"] = "1"
        os.environ["POILC_BLAS_AUTO"] = "1"  # blas_threads: every core for large matrices
