"""Helper processes: a run's analysis, figures and timeline beside its trials.

A :class:`Helper` is a process forked before any thread-pooled library is
imported, which then runs the jobs sent to it one after the other (``run`` keeps
two, :mod:`pipeline.execution.postrun`); :func:`fork_is_safe` says when forking one
is safe.  :func:`background` runs one job in a freshly spawned process instead.
The pools of independent jobs (:func:`pipeline.resources.map_ordered`) and the BLAS
thread policy live in :mod:`pipeline.resources`.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
import weakref
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from pipeline.errors import HelperDied
from pipeline.resources import exit_with_parent, workers


def background(fn: Callable[..., Any], *args) -> Callable[[], Any]:
    """Start ``fn(*args)`` in a new (spawned) process when a second core exists; returns a function
    that waits for it and gives its result (or runs it there and then when there is no second core).

    Spawned, not forked: the job may use libraries with thread pools of their own
    (polars, rerun), which a fork of this process could leave locked.  ``fn`` and
    ``args`` must be picklable (a module-level function, paths).  Run here too when a
    spawned process would run this process's main script again (:func:`spawn_runs_main`).
    """
    if workers(2) < 2 or spawn_runs_main():
        return lambda: fn(*args)
    pool = ProcessPoolExecutor(
        max_workers=1,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_background_start,
        initargs=(os.getpid(),),
    )
    future = pool.submit(fn, *args)

    def wait() -> Any:
        try:
            return future.result()
        finally:
            pool.shutdown()

    return wait


def _background_start(parent: int) -> None:
    """A :func:`background` process's initializer: Ctrl-C (SIGINT, sent to the whole process group)
    is for the command, which then waits for this job to finish its file (it printed a traceback of
    its own, and the command a ``BrokenProcessPool`` instead of "interrupted", before); it still ends
    as soon as the command is gone (:func:`pipeline.resources.exit_with_parent`)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    exit_with_parent(parent)


def spawn_runs_main() -> bool:
    """Whether a spawned process would import this process's main module again, as ``__mp_main__``
    (multiprocessing's rule: a script, ``python -m module``; not a package's ``__main__`` such as
    ``python -m pipeline``, nor ``python -c`` or an interactive session).  A user's script that
    calls the package (``Campaign.record(..., derive=True)``) would then run again from its top,
    all of it without an ``if __name__ == "__main__":`` guard."""
    main = sys.modules.get("__main__")
    name = getattr(getattr(main, "__spec__", None), "name", None)
    if name is not None:
        return not (name == "__main__" or name.endswith(".__main__"))
    return getattr(main, "__file__", None) is not None


#: libraries with thread pools of their own: a process that has imported one must not fork
THREADED_MODULES = ("polars", "pyarrow", "rerun", "rerun_bindings", "distributed", "torch")


def fork_is_safe() -> bool:
    """Whether this process may fork a :class:`Helper`: Linux, one thread, and none of
    :data:`THREADED_MODULES` imported (a forked child could find their locks held)."""
    import threading

    return (
        sys.platform.startswith("linux")
        and threading.active_count() == 1
        and not any(name in sys.modules for name in THREADED_MODULES)
    )


class RemoteTraceback(Exception):
    """The traceback of an exception raised in a helper (the ``__cause__`` of the one re-raised here)."""

    def __init__(self, trace: str):
        super().__init__(trace)

    def __str__(self) -> str:
        return "\n" + self.args[0].rstrip()


class Helper:
    """A worker process forked now that runs the jobs sent to it, one at a time, in order.

    Fork it before this process has threads or thread-pooled libraries (polars,
    rerun): the helper inherits what is imported (numpy, the stages) for free,
    imports ``warm`` at once (say matplotlib, while the trials run here), and may
    then use any library, since nothing is forked from it.  Fork every helper
    before the first job, and nothing after it: from the first :meth:`submit`, a
    thread here receives the helper's results as soon as they are sent (a result
    is larger than a pipe holds, and the helper would otherwise wait until it is
    asked for).  The helper ignores SIGINT, so that Ctrl-C reaches this process
    alone, which then closes it (:meth:`close`); it exits by itself when this
    process goes away, even killed.  Jobs and results are pickled: send small
    arguments (paths, names), and collect each result with :meth:`result` in the
    order of :meth:`submit`.
    """

    def __init__(self, name: str, warm: Iterable[str] = ()):
        import queue
        import threading

        ctx = multiprocessing.get_context("fork")
        self.name = name
        self._conn, child = ctx.Pipe()
        inherited = [self._conn] + [h._conn for h in _LIVE_HELPERS]  # ends the helper must not hold
        self._process = ctx.Process(
            target=_helper_main, args=(child, inherited, os.getpid(), tuple(warm)), name=name, daemon=True
        )
        self._process.start()
        child.close()
        _LIVE_HELPERS.add(self)
        self.pending = 0
        self._results: queue.Queue = queue.Queue()
        # started by the first job, so that helpers forked one after the other fork no thread
        self._reader = threading.Thread(target=self._receive, name=f"{name} results", daemon=True)

    def _receive(self) -> None:
        import pickle

        while True:
            try:
                data = self._conn.recv_bytes()
            except (EOFError, OSError):
                self._results.put(None)  # the helper ended
                return
            try:
                self._results.put(pickle.loads(data))
            except Exception as exc:  # noqa: BLE001 - a result that cannot be rebuilt here
                self._results.put(
                    (False, RuntimeError(f"the {self.name} process's result: {type(exc).__name__}: {exc}"), None)
                )

    def submit(self, fn: Callable[..., Any], *args) -> None:
        """Queue ``fn(*args)`` (a module-level function) for the helper."""
        if self._reader.ident is None:
            self._reader.start()
        try:
            self._conn.send((fn, args))
        except OSError:  # the helper is gone (a BrokenPipeError here is not our reader's)
            raise self._died() from None
        self.pending += 1

    def result(self) -> Any:
        """The result of the oldest job not yet collected (its exception is raised here)."""
        if not self.pending:
            raise RuntimeError(f"{self.name}: no job to collect")
        reply = self._results.get()
        if reply is None:
            self._results.put(None)  # for any later call
            raise self._died()
        self.pending -= 1
        ok, value, trace = reply
        if ok:
            return value
        if trace:  # the helper's traceback, shown below this one's
            value.__cause__ = RemoteTraceback(trace)
        raise value

    def _died(self) -> HelperDied:
        self._process.join(1.0)
        return HelperDied(
            f"the {self.name} process ended (exit code {self._process.exitcode}) without finishing its work"
        )

    def close(self) -> None:
        """Stop the helper (at once if it is still working, or was never given a job: it may still
        be importing) and wait for it.  A job cut short is stopped by SIGTERM, which it sees as
        ``SystemExit``: its temporary files are removed as on any error."""
        try:
            self._conn.send(None)
        except OSError:
            pass
        idle = self._reader.ident is not None and not self.pending  # asked to stop between jobs
        self._process.join(5.0 if idle else 0.05)
        if self._process.is_alive():
            if self._reader.ident is None:  # never given a job (still importing): nothing of its own to clean
                self._process.kill()  # up, and SIGTERM inside an import prints "Exception ignored ..." lines
            else:
                self._process.terminate()
            self._process.join()
        if self._reader.ident is not None:
            self._reader.join(5.0)
        self._conn.close()
        _LIVE_HELPERS.discard(self)


#: the helpers of this process, whose pipe ends a newly forked helper closes
_LIVE_HELPERS: weakref.WeakSet[Helper] = weakref.WeakSet()


#: seconds between a waiting helper's checks that its parent is still there
PARENT_CHECK = 0.2


def _helper_main(conn, inherited, parent: int, warm: tuple[str, ...]) -> None:
    import importlib
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _exit_on_sigterm)  # close(): clean up (temporary files) and go
    for other in inherited:  # the parent's ends: with them open here, the parent's death went unseen
        other.close()
    for module in warm:
        try:
            importlib.import_module(module)
        except ImportError:  # reported by the job that needs it
            pass
    while True:
        try:
            while not conn.poll(PARENT_CHECK):
                if os.getppid() != parent:  # the parent went away (killed): nobody wants the results
                    return
            job = conn.recv()
        except (EOFError, OSError):  # the parent went away
            return
        if job is None:
            return
        fn, args = job
        reply: tuple[bool, object, str | None]  # (ok, result or exception, traceback)
        try:
            reply = (True, fn(*args), None)
        except SystemExit:  # SIGTERM from close()
            raise
        except BaseException as exc:  # noqa: BLE001 - every other failure goes back to the parent
            import traceback

            reply = (False, _transferable(exc), "".join(traceback.format_exception(exc)))
        try:
            conn.send(reply)
        except (EOFError, OSError):
            return
        except Exception as exc:  # noqa: BLE001 - an unpicklable result or exception
            name = getattr(fn, "__name__", repr(fn))
            conn.send((False, RuntimeError(f"{name}: {type(exc).__name__}: {exc}"), None))


def _exit_on_sigterm(signum, frame):
    raise SystemExit(128 + signum)


def _transferable(exc: BaseException) -> BaseException:
    """``exc`` if it survives pickling (its class can be rebuilt from its arguments), else a
    RuntimeError with its message."""
    import pickle

    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:  # noqa: BLE001
        return RuntimeError(f"{type(exc).__name__}: {exc}")
