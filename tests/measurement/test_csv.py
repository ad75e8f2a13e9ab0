"""The CSV reader of a campaign's measured trials (:func:`pipeline.measurement.csv.read_csv`):
each check it makes on one small file, its message word for word, and what it reads from a file
written as a spreadsheet exports it."""

from __future__ import annotations

import hashlib

import pytest
from hypothesis import given
from hypothesis import strategies as st

from pipeline.errors import MeasurementError
from pipeline.measurement.csv import read_csv
from pipeline.measurement.data import TrialShape

# ---------------------------------------------------------------------------- read_csv, check by check
# One small file per check (N = 2, one state, one output, one input; or two inputs), the message word for word.

SMALL = TrialShape(N=2, n=1, l=1, m=1, dt=0.5)
GOOD = "t,y,x1,u\n0,1,2,3\n1,4,5,6\n2,7,8,\n"
CSV_REFUSALS = {  # case: (the file's bytes, the dimensions, the message after "{path}: ")
    "not UTF-8": (b"t,y\n\xff\xfe\n", SMALL, "not a CSV file (not UTF-8 text)"),
    "binary": (b"t,y\n\0\n", SMALL, "not a CSV file (binary data)"),
    "csv.Error": (
        b"t,y,x1\n" + b"5" * 200_000 + b",1,2\n",
        TrialShape(N=1000, n=1, l=1, m=1, dt=0.5),  # a long trial: the file may be that large
        "not a CSV file this package reads (line 2: field larger than field limit (131072))",
    ),
    "larger than a trial": (
        GOOD.encode() + b"\n" * 80_000,
        SMALL,
        "larger than a trial of this campaign can be (73728 bytes at most for its rows and columns); not read further",
    ),
    "empty": (b"", SMALL, "empty; expected a header and 3 rows (t = 0 .. 2)"),
    "blank lines only": (b"\n , \n\n", SMALL, "empty; expected a header and 3 rows (t = 0 .. 2)"),
    "a column twice": (b"t,y,y,x1\n", SMALL, "column 'y' given twice"),
    "unknown column": (
        b"t,y,x1,w\n",
        SMALL,
        "unknown column 'w'; this campaign (n=1, l=1, m=1) reads the columns t, y, x1, u (the u columns optional)",
    ),
    "no column": (b"t,y\n", SMALL, "no column 'x1'; this campaign (n=1, l=1, m=1) needs t, y, x1"),
    "some of the inputs": (
        b"t,y,x1,u2\n",
        TrialShape(N=2, n=1, l=2, m=1, dt=0.5),
        "the applied input has columns u2; expected all of u1, u2 or none",
    ),
    "too few rows": (b"t,y,x1\n0,1,2\n1,4,5\n", SMALL, "2 samples; expected 3 rows (t = 0 .. 2, N = 2)"),
    "too many rows": (
        b"t,y,x1\n" + b"0,1,2\n" * 9,
        SMALL,
        "more than 3 samples; expected 3 rows (t = 0 .. 2, N = 2)",
    ),
    "a row's fields": (b"t,y,x1\n0,1,2\n\n1,4\n2,7,8\n", SMALL, "row 4 has 2 fields, the header 3"),
    "an empty cell": (b"t,y,x1\n0,1,2\n1, ,5\n2,7,8\n", SMALL, "row 3, column 'y' is empty"),
    "an empty input": (GOOD.replace("6", "").encode(), SMALL, "row 3, column 'u' is empty"),
    "the last input": (
        GOOD.replace("8,", "8,9").encode(),
        SMALL,
        "row 4 (t = 2), column 'u': the applied input has samples t = 0 .. 1; leave the last row's empty",
    ),
    "not a number": (
        GOOD.replace("5", "x" * 50).encode(),
        SMALL,
        f"row 3, column 'x1': {'x' * 40!r} is not a number",
    ),
    "not finite": (GOOD.replace("5", " Inf ").encode(), SMALL, "row 3, column 'x1': 'Inf' is not finite"),
    "nan": (GOOD.replace("5", "nan").encode(), SMALL, "row 3, column 'x1': 'nan' is not finite"),
    "an underscore": (
        GOOD.replace("5", "0_5").encode(),
        SMALL,
        "row 3, column 'x1': '0_5' is not a number as a CSV file writes it (ASCII digits 0-9, an optional sign, "
        "decimal point and exponent: 0.5, -1e-3)",
    ),
    "Arabic-Indic digits": (
        GOOD.replace("5", "\u0665").encode(),
        SMALL,
        "row 3, column 'x1': '\u0665' is not a number as a CSV file writes it (ASCII digits 0-9, an optional "
        "sign, decimal point and exponent: 0.5, -1e-3)",
    ),
    "fullwidth digits": (
        GOOD.replace("5", "\uff15.\uff10").encode(),
        SMALL,
        "row 3, column 'x1': '\uff15.\uff10' is not a number as a CSV file writes it (ASCII digits 0-9, an "
        "optional sign, decimal point and exponent: 0.5, -1e-3)",
    ),
    "t out of order": (
        b"t,y,x1\r\n0,1,2\r\n2,4,5\r\n1,7,8\r\n",
        SMALL,
        "row 3: t = 2; expected the sample indices t = 0, 1, .., 2 in order",
    ),
}


@pytest.mark.parametrize("case", CSV_REFUSALS, ids=list(CSV_REFUSALS))
def test_each_check_of_the_csv_reader_says_what_it_found(case, tmp_path):
    data, dims, message = CSV_REFUSALS[case]
    path = tmp_path / "trial.csv"
    path.write_bytes(data)
    with pytest.raises(MeasurementError) as exc:
        read_csv(path, dims)
    assert str(exc.value) == f"{path}: {message}"


def test_what_the_csv_reader_refuses_before_reading_a_row(tmp_path, monkeypatch):
    with pytest.raises(MeasurementError) as exc:
        read_csv(tmp_path, SMALL)
    assert str(exc.value) == f"{tmp_path}: a directory, not a regular file"
    with pytest.raises(MeasurementError) as exc:
        read_csv(tmp_path / "none.csv", SMALL)
    assert str(exc.value) == f"{tmp_path / 'none.csv'}: cannot read it (No such file or directory)"

    def unreadable(path, limit=None):
        raise OSError("no strerror")

    monkeypatch.setattr("pipeline.measurement.csv.read_regular", unreadable)
    with pytest.raises(MeasurementError) as exc:
        read_csv(tmp_path / "any.csv", SMALL)
    assert str(exc.value) == f"{tmp_path / 'any.csv'}: cannot read it (no strerror)"


def test_what_the_csv_reader_reads(tmp_path):
    path = tmp_path / "trial.csv"
    path.write_bytes(b"\xef\xbb\xbf u , x1,t ,y\r\n\r\n3,2,0,1\r\n6,5,1,4\r\n,8,2,7\r\n")  # a BOM, blank lines, CRLF
    got = read_csv(path, SMALL)
    assert got.y.tolist() == [[1], [4], [7]] and got.x.tolist() == [[2], [5], [8]] and got.u.tolist() == [[3], [6]]
    assert (got.path, got.format, got.t_start, got.t_end, got.messages) == (path.resolve(), "csv", 0.0, 1.0, 3)
    assert got.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    path.write_text("t,y\n0,1\n1,4\n2,7\n")
    got = read_csv(path, TrialShape(N=2, n=0, l=1, m=1, dt=0.5))
    assert got.u is None and got.x.shape == (3, 0) and got.y.tolist() == [[1], [4], [7]]


@given(st.floats(allow_nan=False, allow_infinity=False), st.sampled_from(["{!r}", "{:.17g}", "{:.18e}", "{:f}"]))
def test_every_finite_number_as_python_and_numpy_write_it_is_read_back_exactly(v, form):
    from pipeline.measurement.csv import NUMBER

    text = form.format(v)
    assert NUMBER.fullmatch(text), text
    if form != "{:f}":  # the fixed form rounds small numbers away
        assert float(text) == v


@pytest.mark.parametrize("text", ["1.", ".5", "+1E+3", "-0", "007", "2e-308"])
def test_the_forms_of_a_decimal_number_are_numbers(text):
    from pipeline.measurement.csv import NUMBER

    assert NUMBER.fullmatch(text)


@pytest.mark.parametrize("text", ["0_5", "1_000.0", "\u0665", "\uff15", "1e5_0", "0x10", "1,5", ".", "e5", "1e", "--1"])
def test_what_is_not_a_decimal_number(text):
    from pipeline.measurement.csv import NUMBER

    assert NUMBER.fullmatch(text) is None


def test_a_huge_csv_is_refused_after_reading_no_more_than_a_trial_can_be(tmp_path, monkeypatch):
    from pipeline.measurement import csv as reader

    path = tmp_path / "huge.csv"
    with open(path, "wb") as f:  # 64 MiB of a sparse file: nothing of it is on disk
        f.write(GOOD.encode())
        f.truncate(64 << 20)
    asked = []
    real = reader.read_regular
    monkeypatch.setattr(reader, "read_regular", lambda p, limit=None: asked.append(limit) or real(p, limit))
    with pytest.raises(MeasurementError, match="larger than a trial of this campaign can be"):
        read_csv(path, SMALL)
    assert asked == [reader.max_csv_bytes(SMALL) + 1]
