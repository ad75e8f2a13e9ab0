"""Measure stage: the trial of a machine the pipeline does not simulate, from what was measured.

The alternative to :mod:`stages.simulate` for ``plant.name: external``: the rig played the input
``u_k`` the pipeline wrote and measured the outputs ``y_k(0..N)`` (and, when it can, the states
``x_k(0..N)``).  :func:`measured_trial` makes the :class:`~stages.artifacts.Trial` the identify,
design and update stages consume, exactly as a simulated one: ``u`` the logged input, ``y0 = y(0)``,
``y = y(1..N)``, ``e = r - y``.  A measured plant has no Jacobian: ``fx``, ``fu``, ``hx`` are empty
(their first axis has length 0) and ``jacobian_method`` is :data:`UNAVAILABLE`, so that the bound
checks that need ``J_k`` report it as not available.

:mod:`stages.measure.align` puts time-stamped messages onto the trial's sample grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages._types import FloatArray
from stages.artifacts import Artifact, Trial, artifact
from stages.errors import ShapeError

#: ``Trial.jacobian_method`` of a measured trial: the plant's linearisation is not known
UNAVAILABLE = "unavailable"


@dataclass(frozen=True)
class ExternalPlant:
    """A machine the pipeline does not simulate (``plant.name: external``): only what it declares,
    ``n`` measured states (may be 0), ``l`` inputs and ``m`` outputs."""

    n: int
    l: int  # noqa: E741
    m: int
    has_jacobians = False


@artifact
class Provenance(Artifact):
    """Where measured trial ``trial`` came from (logged on ``/measurement`` before its ``/trial``).

    - ``file``: the file's name as recorded, ``sha256``: of its bytes (of the ``.mcap`` of a bag
      directory), ``format``: ``csv`` or ``ros2-mcap``;
    - ``topics``: ``signal=topic:field`` per signal read from a bag, ``;``-separated (empty for CSV);
    - ``t_start``, ``t_end``: the times of samples 0 and ``N`` on the file's clock, seconds;
    - ``max_gap``: the longest gap between messages a sample was interpolated across, in sample
      periods (0 for CSV); ``messages``: messages (bag) or rows (CSV) read;
    - ``input_measured``: whether the file held the applied input (then checked against the logged one);
    - ``clock``: the clock every signal read from a bag was timed by, ``header`` (the messages'
      header stamps) or ``log`` (the bag's log times); empty for CSV, and in a log recorded before
      the field existed (declared last: the fields before it keep their protobuf numbers).

    No wall-clock time and no directory is logged: recording the same files gives the same log.
    """

    trial: int
    file: str
    sha256: str
    format: str
    topics: str
    t_start: float
    t_end: float
    max_gap: float
    messages: int
    input_measured: bool
    clock: str


def measured_trial(trial: int, u: FloatArray, y: FloatArray, x: FloatArray, r: FloatArray) -> Trial:
    """The trial ``trial`` from the input ``u`` (``(N, l)``) it was run with, the measured outputs
    ``y(0..N)`` (``(N+1, m)``) and states ``x(0..N)`` (``(N+1, n)``, ``n`` may be 0), and the
    reference ``r(1..N)`` (``(N, m)``)."""
    u, y, x, r = (np.asarray(a, dtype=float) for a in (u, y, x, r))
    N, l = u.shape  # noqa: E741
    m = r.shape[1]
    if y.shape != (N + 1, m):
        raise ShapeError("y", (N + 1, m), y.shape)
    if x.ndim != 2 or x.shape[0] != N + 1:
        raise ShapeError("x", (N + 1, "n"), x.shape)
    if r.shape != (N, m):
        raise ShapeError("r", (N, m), r.shape)
    n = x.shape[1]
    return Trial(
        trial=trial,
        u=u,
        x=x,
        y0=y[0],
        y=y[1:],
        r=r,
        e=r - y[1:],
        fx=np.zeros((0, n, n)),
        fu=np.zeros((0, n, l)),
        hx=np.zeros((0, m, n)),
        jacobian_method=UNAVAILABLE,
    )


def is_measured(trial: Trial) -> bool:
    """Whether ``trial`` was measured (no linearisation of the plant is known)."""
    return trial.jacobian_method == UNAVAILABLE
