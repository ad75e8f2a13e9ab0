"""Reading a file of a run or sweep directory only when it is a regular file.

A FIFO, a device (``/dev/zero`` behind a symbolic link), a socket or a directory
under the name of a manifest, a table or a figure would hang a reader or feed it
without end; :func:`read_regular` refuses them without opening them
(``os.stat``), and opens with ``O_NONBLOCK`` and checks the opened file again
(``fstat``), so a file swapped for a FIFO between the two cannot block it either.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from pipeline.errors import NotRegularFile


def kind(mode: int) -> str:
    """What a file of mode ``mode`` is, as ``a regular file``, ``a directory``, ``a FIFO``, ..."""
    for test, name in (
        (stat.S_ISREG, "a regular file"),
        (stat.S_ISDIR, "a directory"),
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
        (stat.S_ISLNK, "a symbolic link"),
    ):
        if test(mode):
            return name
    return "not a file"


def regular_kind(path: Path) -> str | None:
    """None when ``path`` (its links followed) is a regular file, else what it is; ``missing`` when
    there is nothing there (or a dangling link).  Nothing is opened."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return "missing"
    except OSError as exc:
        return f"cannot be inspected: {exc.strerror or exc}"
    return None if stat.S_ISREG(mode) else kind(mode)


def read_regular(path: Path, limit: int | None = None) -> bytes:
    """The content of the regular file ``path`` (at most ``limit`` bytes, when given).

    Raises :class:`FileNotFoundError` when it is missing, :class:`NotRegularFile` when it is not a
    regular file (nothing opened), and :class:`OSError` when it cannot be read."""
    mode = os.stat(path).st_mode
    if not stat.S_ISREG(mode):
        raise NotRegularFile(Path(path), kind(mode))
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):  # replaced between the stat and the open
            raise NotRegularFile(Path(path), kind(mode))
        chunks, left = [], limit
        while left is None or left > 0:
            chunk = os.read(fd, 1 << 20 if left is None else min(left, 1 << 20))
            if not chunk:
                break
            chunks.append(chunk)
            if left is not None:
                left -= len(chunk)
        return b"".join(chunks)
    finally:
        os.close(fd)


def read_regular_ends(path: Path, head: int, tail: int) -> tuple[bytes, bytes]:
    """The first ``head`` and the last ``tail`` bytes of the regular file ``path`` (errors as
    :func:`read_regular`'s)."""
    mode = os.stat(path).st_mode
    if not stat.S_ISREG(mode):
        raise NotRegularFile(Path(path), kind(mode))
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise NotRegularFile(Path(path), kind(st.st_mode))
        first = os.pread(fd, head, 0)
        last = os.pread(fd, tail, max(0, st.st_size - tail)) if st.st_size else b""
        return first, last
    finally:
        os.close(fd)
