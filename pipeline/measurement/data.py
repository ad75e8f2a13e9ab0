"""The data of a measured trial: the shape a campaign declares (:class:`TrialShape`) and a trial
read from a file and put on the sample grid (:class:`Measurement`)."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: the file formats ``record`` reads
FORMATS = ("csv", "ros2-mcap")


@dataclass(frozen=True)
class TrialShape:
    """What the campaign declares: ``N`` samples, ``n`` measured states, ``l`` inputs, ``m`` outputs, ``dt`` seconds."""

    N: int
    n: int
    l: int  # noqa: E741
    m: int
    dt: float


@dataclass(frozen=True)
class Measurement:
    """One measured trial on the sample grid, and where it came from.

    - ``y``: ``y(0..N)``, ``(N+1, m)``; ``x``: ``x(0..N)``, ``(N+1, n)`` (``n`` may be 0);
      ``u``: the applied input ``u(0..N-1)``, ``(N, l)``, or None when it was not measured;
    - ``path``: the file as read (resolved); ``sha256``: of its bytes (of the ``.mcap`` file for a
      bag directory); ``format``: one of :data:`FORMATS`;
    - ``topics``: ``signal=topic:field`` for each signal read from a bag, ``;``-separated (``""`` for CSV);
    - ``t_start``, ``t_end``: the times of samples 0 and ``N`` on the file's clock, seconds (for CSV
      the sample indices 0 and ``N`` times ``dt``);
    - ``max_gap``: the longest gap between two messages a sample was interpolated across, in sample
      periods (0 for CSV); ``messages``: messages (bag) or rows (CSV) read;
    - ``clock``: the clock every signal of a bag was timed by, ``header`` (the messages' header
      stamps) or ``log`` (the bag's log times); ``""`` for CSV, whose rows are sample indices;
    - ``notes``: lines the reader has to say of the file (for a bag, the clock taken and why), which
      ``record`` prints.
    """

    y: np.ndarray
    x: np.ndarray
    u: np.ndarray | None
    path: Path
    sha256: str
    format: str
    topics: str = ""
    t_start: float = 0.0
    t_end: float = 0.0
    max_gap: float = 0.0
    messages: int = 0
    clock: str = ""
    notes: tuple[str, ...] = field(default_factory=tuple)


def file_sha256(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()
