"""Cheap argument checks at the numeric entry points of the stages.

In the style of python-control's ``_check_shape``: one call per array argument,
comparing shapes only (no copy, no conversion, no arithmetic), raising
:class:`~stages.errors.ShapeError` (a ``ValueError``) that names the argument,
the expected and the found shape.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from stages.errors import ShapeError


def refuse_wrong_shape(name: str, array: ArrayLike, *dims: int | str) -> tuple[int, ...]:
    """Check that ``np.shape(array)`` matches ``dims`` and return it.

    Parameters
    ----------
    name : str
        The argument's name, as the message gives it (``"Q"``, ``"trials[1].u"``).
    array : array_like
        The argument; only its shape is read.
    *dims : int or str
        One entry per expected axis: an ``int`` is that length; a ``str`` is a
        symbol for any length, and every axis with the same symbol must have the
        same length (``refuse_wrong_shape("A", A, "n", "n")`` asks for a square matrix).
        No entries means a scalar (shape ``()``).

    Returns
    -------
    tuple of int
        The shape found, for the caller to read the free lengths from.

    Raises
    ------
    ShapeError
        If the number of axes differs, an ``int`` length differs, or two axes of
        the same symbol differ; the message reads
        ``"Q: expected shape (12, 12), found (12, 11)"``.
    """
    found = np.shape(array)
    if len(found) != len(dims) or not _matches(found, dims):
        raise ShapeError(name, format_shape(dims), found)
    return found


def _matches(found: tuple[int, ...], dims: tuple[int | str, ...]) -> bool:
    """Whether the lengths ``found`` fit ``dims``, which has as many entries (:func:`refuse_wrong_shape` asks first)."""
    bound: dict[str, int] = {}
    for want, length in zip(dims, found, strict=True):
        if isinstance(want, str):
            want = bound.setdefault(want, length)
        if want != length:
            return False
    return True


def format_shape(dims: tuple[int | str, ...]) -> str:
    """``(12, 12)``, ``(n, n)``, ``(12,)`` or ``()``: a shape as Python prints a tuple, symbols bare."""
    inner = ", ".join(str(d) for d in dims)
    return f"({inner},)" if len(dims) == 1 else f"({inner})"
