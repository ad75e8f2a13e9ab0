"""Writing a file so that a reader never sees it half-written under its final name."""

from __future__ import annotations

import errno
import os
import stat
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def temporary_name(path: Path) -> Path:
    """A temporary file beside ``path`` (``.<name>.<pid>.<random>.tmp``): unique to this writer."""
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}.{os.urandom(4).hex()}.tmp")


def create_new(path: Path):
    """Open ``path`` for writing as a new regular file (binary), never through a symbolic link: a
    regular file there is replaced, anything else (a link, a directory, a FIFO) refused with
    :class:`pipeline.errors.RunDirError`."""
    from pipeline.errors import RunDirError

    path = Path(path)
    try:
        if stat.S_ISREG(os.lstat(path).st_mode):
            os.unlink(path)
    except FileNotFoundError:
        pass
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
    except OSError as exc:
        why = (
            "something that is not a regular file is there"
            if exc.errno in (errno.EEXIST, errno.ELOOP)
            else exc.strerror
        )
        raise RunDirError(f"{path}: cannot create the file ({why}); refusing to write through it") from None
    return WholeWrites(fd)


class WholeWrites:
    """A file that every ``write`` hands to the operating system at once, all of it or an ``OSError``:
    no buffer holds bytes a failed write left behind, so a writer can cut the file back to what it
    last made durable (:meth:`truncate`) and nothing more reaches it.  What :func:`create_new` returns
    (the MCAP logs: their writer builds each record in memory and writes it in one call)."""

    def __init__(self, fd: int) -> None:
        self._fd = fd
        self.closed = False

    def write(self, data) -> int:
        view = memoryview(data).cast("B")
        while view:
            view = view[os.write(self._fd, view) :]
        return len(data)

    def flush(self) -> None:  # nothing is buffered
        return None

    def tell(self) -> int:
        return os.lseek(self._fd, 0, os.SEEK_CUR)

    def fileno(self) -> int:
        return self._fd

    def truncate(self, size: int) -> None:
        """Cut the file to ``size`` bytes and write on from there."""
        os.ftruncate(self._fd, size)
        os.lseek(self._fd, size, os.SEEK_SET)

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            os.close(self._fd)

    def __enter__(self) -> WholeWrites:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """A temporary path to write ``path``'s new content to; when the block ends without an error
    the file is synced and renamed over ``path``, and in every case the temporary file is gone."""
    replaceable(path)
    tmp = temporary_name(path)
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        replaceable(path)
        os.replace(tmp, path)
    except OSError as exc:
        raise named(exc, path) from exc
    finally:
        tmp.unlink(missing_ok=True)


def named(exc: OSError, path: Path) -> OSError:
    """``exc`` naming the file being written, ``path``, when it names none (a write that fails on a
    full disk or beyond the file-size limit says only "No space left on device"): the command line
    prints ``error: PATH: WHY``.  An error that names a file already (a temporary one, say) is
    given ``path`` in its place, so the message names what the user sees."""
    if exc.filename is not None and Path(exc.filename) == Path(path):
        return exc
    return OSError(exc.errno, f"{exc.strerror or exc} (writing it)", str(path))


def replaceable(path: Path) -> None:
    """Raise :class:`pipeline.errors.RunDirError` unless ``path`` is missing, a regular file or a symbolic
    link (which a rename replaces, never writes through): a device, a FIFO, a socket or a directory
    is never replaced by a file."""
    from pipeline.errors import RunDirError

    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return
    if not (stat.S_ISREG(mode) or stat.S_ISLNK(mode)):
        kind = (
            "a directory"
            if stat.S_ISDIR(mode)
            else "a FIFO"
            if stat.S_ISFIFO(mode)
            else "a socket"
            if stat.S_ISSOCK(mode)
            else "a device"
        )
        raise RunDirError(f"{path}: {kind}, not a file; refusing to replace it")
