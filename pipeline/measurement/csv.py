"""Reading a measured trial in CSV: :func:`read_csv`.

A header, then one row per sample ``t = 0 .. N``.  Columns by name, in any order: ``t`` (the
sample index, exactly ``0, 1, .., N``); the outputs ``y`` (or ``y1 .. ym``); the states ``x1 ..
xn`` when ``plant.n > 0``; optionally the applied input ``u`` (or ``u1 .. ul``), empty in the last
row.  Unknown columns are refused (a misspelt name would otherwise be ignored).  Every problem is a
:class:`~pipeline.errors.MeasurementError` of one line that names the file; the file is only read.
"""

from __future__ import annotations

import csv
import hashlib
import io
import re
from pathlib import Path

import numpy as np

from pipeline.errors import MeasurementError, NotRegularFile
from pipeline.measurement.data import Measurement, TrialShape
from pipeline.store.regular_files import read_regular


def _names(prefix: str, count: int) -> list[str]:
    """The column names of ``count`` channels: ``prefix`` alone for one, else ``prefix1 .. prefixN``."""
    return [prefix] if count == 1 else [f"{prefix}{i}" for i in range(1, count + 1)]


#: the most bytes a cell of a measured trial's CSV takes (a float as repr writes it is at most 24
#: characters; spaces, quotes and a spreadsheet's padding besides)
CELL_BYTES = 256


def max_csv_bytes(dims: TrialShape) -> int:
    """The largest CSV file a trial of ``dims`` can be: ``N + 1`` rows and a header of ``1 + m + n + l``
    cells of at most :data:`CELL_BYTES`, and as many blank lines again; a larger file is refused
    before it is read whole."""
    cells = (dims.N + 2) * (1 + dims.m + dims.n + dims.l)
    return 2 * cells * CELL_BYTES + (64 << 10)


def read_csv(path: Path, dims: TrialShape) -> Measurement:
    """A measured trial in CSV (see the module docstring)."""
    data = _read_csv_bytes(path, max_csv_bytes(dims))
    sha = hashlib.sha256(data).hexdigest()
    N, n = dims.N, dims.n
    rows, lines = _csv_rows(path, data, dims)
    header = [cell.strip() for cell in rows[0]]
    y_names, x_names, u_names, has_u = _csv_columns(path, header, dims)
    body, lines = rows[1:], lines[1:]
    if len(body) != N + 1:
        count = f"more than {N + 1}" if len(body) > N + 1 else len(body)
        raise MeasurementError(f"{path}: {count} samples; expected {N + 1} rows (t = 0 .. {N}, N = {N})")
    col = {name: j for j, name in enumerate(header)}
    values = _csv_values(path, header, body, lines, N, u_names)
    t = values[:, col["t"]]
    if not np.array_equal(t, np.arange(N + 1)):
        bad = int(np.flatnonzero(t != np.arange(N + 1))[0])
        raise MeasurementError(
            f"{path}: row {lines[bad]}: t = {t[bad]:g}; expected the sample indices t = 0, 1, .., {N} in order"
        )
    y = values[:, [col[c] for c in y_names]]
    x = values[:, [col[c] for c in x_names]] if n else np.zeros((N + 1, 0))
    u = values[:N, [col[c] for c in u_names]] if has_u else None
    return Measurement(
        y=y, x=x, u=u, path=path.resolve(), sha256=sha, format="csv", t_start=0.0, t_end=N * dims.dt, messages=N + 1
    )


def _read_csv_bytes(path: Path, limit: int) -> bytes:
    """The bytes of the file at ``path``, refused unless it is a regular file of UTF-8 text of at
    most ``limit`` bytes (only ``limit + 1`` are ever read)."""
    try:
        data = read_regular(path, limit + 1)
    except NotRegularFile as exc:
        raise MeasurementError(f"{path}: {exc.kind}, not a regular file") from None
    except OSError as exc:
        raise MeasurementError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    if len(data) > limit:
        raise MeasurementError(
            f"{path}: larger than a trial of this campaign can be ({limit} bytes at most for its rows and "
            "columns); not read further"
        )
    try:
        data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise MeasurementError(f"{path}: not a CSV file (not UTF-8 text)") from None
    if b"\0" in data:
        raise MeasurementError(f"{path}: not a CSV file (binary data)")
    return data


def _csv_rows(path: Path, data: bytes, dims: TrialShape) -> tuple[list[list[str]], list[int]]:
    """The non-blank rows (at least the header) of the CSV ``data`` and their line numbers, no more than ``N + 3``."""
    N = dims.N
    # the non-blank rows with their line numbers in the file (blank lines skipped), decoded as they
    # are read and read no further than one row too many; lines end in \n, \r\n or \r
    reader = csv.reader(io.TextIOWrapper(io.BytesIO(data), encoding="utf-8-sig", newline=""))
    rows: list[list[str]] = []
    lines: list[int] = []
    try:
        for row in reader:
            if row and any(cell.strip() for cell in row):
                rows.append(row)
                lines.append(reader.line_num)
                if len(rows) > N + 2:
                    break
    except csv.Error as exc:
        raise MeasurementError(f"{path}: not a CSV file this package reads (line {reader.line_num}: {exc})") from None
    if not rows:
        raise MeasurementError(f"{path}: empty; expected a header and {dims.N + 1} rows (t = 0 .. {dims.N})")
    return rows, lines


def _csv_columns(path: Path, header: list[str], dims: TrialShape) -> tuple[list[str], list[str], list[str], list[str]]:
    """The columns of ``dims`` (outputs, states, inputs) and the input columns ``header`` has; refuses a bad header."""
    n, l, m = dims.n, dims.l, dims.m  # noqa: E741
    y_names, x_names, u_names = _names("y", m), [f"x{i}" for i in range(1, n + 1)], _names("u", l)
    allowed = ["t", *y_names, *x_names, *u_names]
    for i, name in enumerate(header):
        if name in header[:i]:
            raise MeasurementError(f"{path}: column {name!r} given twice")
    unknown = [name for name in header if name not in allowed]
    if unknown:
        raise MeasurementError(
            f"{path}: unknown column {unknown[0]!r}; this campaign (n={n}, l={l}, m={m}) reads "
            f"the columns {', '.join(allowed)} (the u columns optional)"
        )
    missing = [name for name in ("t", *y_names, *x_names) if name not in header]
    if missing:
        raise MeasurementError(
            f"{path}: no column {missing[0]!r}; this campaign (n={n}, l={l}, m={m}) needs "
            f"{', '.join(['t', *y_names, *x_names])}"
        )
    has_u = [name for name in u_names if name in header]
    if has_u and len(has_u) != l:
        raise MeasurementError(
            f"{path}: the applied input has columns {', '.join(has_u)}; expected all of {', '.join(u_names)} or none"
        )
    return y_names, x_names, u_names, has_u


def _csv_values(
    path: Path, header: list[str], body: list[list[str]], lines: list[int], N: int, u_names: list[str]
) -> np.ndarray:
    """The ``N + 1`` rows of ``body`` as numbers: each cell finite, but the last row's inputs, empty (left NaN)."""
    values = np.full((N + 1, len(header)), np.nan)
    for i, (row, line) in enumerate(zip(body, lines, strict=True)):
        if len(row) != len(header):
            raise MeasurementError(f"{path}: row {line} has {len(row)} fields, the header {len(header)}")
        for j, cell in enumerate(row):
            cell = cell.strip()
            last_u = i == N and header[j] in u_names
            if cell == "":
                if last_u:
                    continue
                raise MeasurementError(f"{path}: row {line}, column {header[j]!r} is empty")
            if last_u:
                raise MeasurementError(
                    f"{path}: row {line} (t = {N}), column {header[j]!r}: the applied input has "
                    f"samples t = 0 .. {N - 1}; leave the last row's empty"
                )
            values[i, j] = _csv_number(path, line, header[j], cell)
    return values


#: a number as a CSV file writes it: ASCII digits, an optional sign, decimal point and exponent
#: (Python's ``float`` also reads ``0_5`` as 5 and digits of other scripts: a typo is not a number)
NUMBER = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?", re.ASCII)


def _csv_number(path: Path, line: int, column: str, cell: str) -> float:
    """The number in a cell (stripped), refused unless it is a finite number written as
    :data:`NUMBER` says."""
    where = f"{path}: row {line}, column {column!r}"
    if NUMBER.fullmatch(cell) is None:
        try:
            v = float(cell)
        except ValueError:
            raise MeasurementError(f"{where}: {cell[:40]!r} is not a number") from None
        if not np.isfinite(v):
            raise MeasurementError(f"{where}: {cell!r} is not finite")
        raise MeasurementError(
            f"{where}: {cell[:40]!r} is not a number as a CSV file writes it (ASCII digits 0-9, an "
            "optional sign, decimal point and exponent: 0.5, -1e-3)"
        )
    return float(cell)
