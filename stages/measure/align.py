"""Putting time-stamped messages onto a trial's sample grid: the time-alignment rule.

A measured signal arrives as messages, each a time stamp (integer nanoseconds on the bag's clock)
and one value per channel.  :func:`align` turns the messages of the outputs ``y``, the states ``x``
and the applied input ``u`` into the samples ``y(0..N)``, ``x(0..N)`` and ``u(0..N-1)`` of a trial
of ``N`` samples of ``dt`` seconds, by this rule:

1. **The grid.**  Sample ``k`` is at ``t0 + k*dt`` (``k = 0..N`` for ``y`` and ``x``,
   ``k = 0..N-1`` for ``u``), computed in integer nanoseconds: ``dt`` and ``start_time`` are taken
   as the decimal numbers they are written as and rounded to the nanosecond (``dt_ns =
   round(dt * 1e9)``).  ``t0`` is the stamp of the first message of the input topic
   (``start: input``) or ``start_time`` (``start: time``).

2. **The messages of a topic** are sorted stably by stamp (stamps going backwards are fine).
   Messages with equal stamps and equal values count once; equal stamps with different values are
   refused.  A value that is not finite (NaN, inf) is refused.  Messages before ``t0`` and after the
   last sample are not samples, but they are interpolation neighbours.

3. **Outputs and states** (``y``, ``x``): a sample whose time equals a message's stamp is that
   message's value, exactly (bit for bit: a bag whose stamps lie on the grid gives back the very
   numbers that were published).  A sample between two messages is interpolated linearly between
   them; the gap between those two messages must be at most ``max_gap`` sample periods, else the
   trial is refused naming the gap (periods and seconds) and where it is.  A sample before the first
   message or after the last by at most half a period holds that message's value; by more it is
   refused, naming the signal, its topic and the time.

4. **The applied input** ``u`` is piecewise constant: sample ``k`` is the value of the message
   nearest to its time (of two equally near, the earlier).  It is refused when the nearest message
   is more than half a period away.

:class:`Aligned` reports ``max_gap``, the longest gap (in periods) a sample of ``y`` or ``x`` was
interpolated across: 0 when every sample fell on a message.  Every refusal is an
:class:`AlignmentError` with a one-line message; the caller adds the file's name.

Pure numpy: this module knows neither files nor ROS.
"""

from __future__ import annotations

from dataclasses import dataclass
from decimal import Decimal, InvalidOperation

import numpy as np
from numpy.typing import NDArray

from stages._types import FloatArray, IntArray
from stages.errors import AlignmentError

NS = 1_000_000_000
#: the largest stamp (and grid time) an int64 holds
INT64_MAX = np.iinfo(np.int64).max


@dataclass(frozen=True)
class Signal:
    """One measured signal: ``name`` (``y``, ``x`` or ``u``), the ``topic`` it came from (for
    messages), ``stamps`` (``(K,)`` integer nanoseconds, any order) and ``values`` (``(K, c)``)."""

    name: str
    topic: str
    stamps: NDArray[np.integer]
    values: FloatArray


@dataclass(frozen=True)
class Aligned:
    """The samples: ``y`` ``(N+1, m)``, ``x`` ``(N+1, n)`` or None, ``u`` ``(N, l)`` or None; ``t0``
    and ``t_end`` the stamps of samples 0 and ``N`` (integer ns); ``dt_ns`` the period;
    ``max_gap`` the longest gap interpolated across, in periods."""

    y: FloatArray
    x: FloatArray | None
    u: FloatArray | None
    t0: int
    t_end: int
    dt_ns: int
    max_gap: float


def seconds_to_ns(value: float, what: str) -> int:
    """``value`` seconds as integer nanoseconds: the decimal number ``repr(value)`` shows, rounded
    to the nanosecond (half to even), so that ``0.01`` is exactly 10,000,000 ns and
    ``1700000000.01`` exactly 1,700,000,000,010,000,000 ns (``value * 1e9`` in floating point is
    not, at such a size)."""
    try:
        exact = Decimal(repr(float(value)))
    except (InvalidOperation, ValueError, TypeError, OverflowError):
        raise AlignmentError(f"{what} = {value!r} is not a number of seconds") from None
    if not exact.is_finite():
        raise AlignmentError(f"{what} = {value!r} is not finite")
    return int((exact * NS).to_integral_value())


def seconds(ns: int) -> str:
    """``ns`` nanoseconds as seconds, for a message: all nine decimals."""
    sign = "-" if ns < 0 else ""
    whole, frac = divmod(abs(int(ns)), NS)
    return f"{sign}{whole}.{frac:09d} s"


def _duration(ns: int) -> str:
    return f"{ns / NS:.6g} s"


def _sorted(signal: Signal) -> tuple[IntArray, FloatArray]:
    """The stamps and values of ``signal`` sorted stably by stamp, duplicates (equal stamp and
    value) removed; refuses non-finite values and equal stamps with different values."""
    stamps = np.asarray(signal.stamps)
    values = np.asarray(signal.values, dtype=float)
    where = f"{signal.name} (topic {signal.topic})"
    if stamps.ndim != 1 or values.ndim != 2 or values.shape[0] != stamps.shape[0]:
        raise AlignmentError(
            f"{where}: {stamps.shape[0] if stamps.ndim else 0} stamps and values of shape "
            f"{values.shape}; expected one row of values per stamp"
        )
    if stamps.dtype.kind not in "iu":
        raise AlignmentError(f"{where}: stamps of type {stamps.dtype}; expected integer nanoseconds")
    stamps = stamps.astype(np.int64)
    if stamps.size == 0:
        raise AlignmentError(f"{where}: no messages")
    finite = np.isfinite(values).all(axis=1)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        raise AlignmentError(
            f"{where}: the message at {seconds(stamps[i])} has a value that is not finite ({values[i].tolist()})"
        )
    order = np.argsort(stamps, kind="stable")
    stamps, values = stamps[order], values[order]
    same = np.flatnonzero(stamps[1:] == stamps[:-1])
    if same.size:
        differ = same[np.any(values[same] != values[same + 1], axis=1)]
        if differ.size:
            i = int(differ[0])
            raise AlignmentError(
                f"{where}: two messages at {seconds(stamps[i])} with different values "
                f"({values[i].tolist()} and {values[i + 1].tolist()})"
            )
        keep = np.ones(stamps.size, dtype=bool)
        keep[same + 1] = False
        stamps, values = stamps[keep], values[keep]
    return stamps, values


def _ends(where: str, stamps: IntArray, grid: IntArray, dt_ns: int) -> None:
    """Refuse a sample more than half a period before the first message or after the last."""
    half = dt_ns // 2  # for integers, d > half is 2 * d > dt_ns
    early = np.flatnonzero(stamps[0] - grid > half)
    if early.size:
        span = "sample 0" if early.size == 1 else f"samples 0 .. {early[-1]}"
        raise AlignmentError(
            f"{where}: no message for {span} (from {seconds(grid[0])}): the first message is at "
            f"{seconds(stamps[0])}, {_duration(int(stamps[0] - grid[0]))} after sample 0 (more than "
            f"half a period); the topic starts after the trial"
        )
    late = np.flatnonzero(grid - stamps[-1] > half)
    if late.size:
        last = grid.size - 1
        span = f"sample {last}" if late.size == 1 else f"samples {late[0]} .. {last}"
        raise AlignmentError(
            f"{where}: no message for {span} (to {seconds(grid[-1])}): the last message is at "
            f"{seconds(stamps[-1])}, {_duration(int(grid[-1] - stamps[-1]))} before sample {last} "
            f"(more than half a period); the topic ends before the trial"
        )


def interpolate(signal: Signal, grid: IntArray, dt_ns: int, max_gap: float) -> tuple[FloatArray, float]:
    """Rule 3: ``signal`` at the times ``grid`` (integer ns, increasing) and the longest gap
    interpolated across, in periods."""
    stamps, values = _sorted(signal)
    where = f"{signal.name} (topic {signal.topic})"
    _ends(where, stamps, grid, dt_ns)
    out = np.empty((grid.size, values.shape[1]))
    i = np.searchsorted(stamps, grid, side="left")  # stamps[i-1] < grid <= stamps[i]
    inside = i < stamps.size
    exact = np.zeros(grid.size, dtype=bool)
    exact[inside] = stamps[i[inside]] == grid[inside]
    before, after = grid < stamps[0], grid > stamps[-1]
    out[exact] = values[i[exact]]
    out[before] = values[0]
    out[after] = values[-1]
    between = ~(exact | before | after)
    largest = 0.0
    if between.any():
        hi = i[between]
        lo = hi - 1
        gap = stamps[hi] - stamps[lo]  # > 0: the stamps are distinct
        worst = int(np.argmax(gap))
        periods = int(gap[worst]) / dt_ns
        if periods > max_gap:
            k = int(np.flatnonzero(between)[worst])
            raise AlignmentError(
                f"{where}: a gap of {periods:.4g} periods ({_duration(int(gap[worst]))}) between the "
                f"messages at {seconds(stamps[lo[worst]])} and {seconds(stamps[hi[worst]])}, across "
                f"sample {k} ({seconds(grid[k])}); at most measurement.max_gap = {max_gap:g} periods "
                f"are interpolated across"
            )
        largest = periods
        w = ((grid[between] - stamps[lo]) / gap)[:, None]
        v0 = values[lo]
        out[between] = v0 + w * (values[hi] - v0)
    return out, largest


def nearest(signal: Signal, grid: IntArray, dt_ns: int) -> FloatArray:
    """Rule 4: ``signal`` held piecewise constant, the message nearest to each time of ``grid``
    (ties: the earlier), refused when more than half a period away."""
    stamps, values = _sorted(signal)
    where = f"{signal.name} (topic {signal.topic})"
    i = np.searchsorted(stamps, grid, side="left")
    prev = np.clip(i - 1, 0, stamps.size - 1)
    nxt = np.clip(i, 0, stamps.size - 1)
    d_prev = np.where(i > 0, grid - stamps[prev], INT64_MAX)
    d_next = np.where(i < stamps.size, stamps[nxt] - grid, INT64_MAX)
    pick = np.where(d_prev <= d_next, prev, nxt)
    dist = np.minimum(d_prev, d_next)
    far = dist > dt_ns // 2  # 2 * dist > dt_ns, without overflow
    if np.any(far):
        k = int(np.flatnonzero(far)[0])
        raise AlignmentError(
            f"{where}: no message within half a period of sample {k} ({seconds(grid[k])}); the "
            f"nearest is at {seconds(stamps[pick[k]])}, {_duration(int(dist[k]))} away"
        )
    return values[pick]


def align(
    y: Signal,
    x: Signal | None,
    u: Signal | None,
    *,
    N: int,
    dt: float,
    start: str = "input",
    start_time: float | None = None,
    max_gap: float = 2.5,
) -> Aligned:
    """The samples of ``y``, ``x`` and ``u`` (each a :class:`Signal`, ``x`` and ``u`` optional) on
    the grid of ``N`` samples of ``dt`` seconds that starts at the first message of ``u``
    (``start="input"``) or at ``start_time`` seconds (``start="time"``), by the module's rule.
    Raises :class:`AlignmentError`."""
    if N < 1:
        raise AlignmentError(f"N = {N}: expected at least one sample period")
    dt_ns = seconds_to_ns(dt, "plant.dt")
    if dt_ns < 1:
        raise AlignmentError(f"plant.dt = {dt!r} s is less than a nanosecond, the resolution of a bag's stamps")
    if not max_gap > 0:
        raise AlignmentError(f"measurement.max_gap = {max_gap!r}: expected a positive number of periods")
    if start == "input":
        if u is None:
            raise AlignmentError(
                "measurement.start: input needs the applied input's topic (measurement.u); "
                "or set measurement.start: time and measurement.start_time"
            )
        t0 = int(_sorted(u)[0][0])
    elif start == "time":
        if start_time is None:
            raise AlignmentError("measurement.start: time needs measurement.start_time (seconds on the bag's clock)")
        t0 = seconds_to_ns(start_time, "measurement.start_time")
    else:
        raise AlignmentError(f"measurement.start = {start!r}: expected 'input' or 'time'")
    t_end = t0 + N * dt_ns
    if t0 < 0 or t_end > INT64_MAX:
        raise AlignmentError(
            f"the trial from {seconds(t0)} to {seconds(t_end)} is outside the stamps a bag holds "
            f"(0 .. {seconds(INT64_MAX)})"
        )
    grid = t0 + np.arange(N + 1, dtype=np.int64) * np.int64(dt_ns)
    ys, gap_y = interpolate(y, grid, dt_ns, max_gap)
    xs, gap_x = interpolate(x, grid, dt_ns, max_gap) if x is not None else (None, 0.0)
    us = nearest(u, grid[:N], dt_ns) if u is not None else None
    return Aligned(y=ys, x=xs, u=us, t0=t0, t_end=t_end, dt_ns=dt_ns, max_gap=max(gap_y, gap_x))
