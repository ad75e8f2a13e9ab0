"""The array types of the stages' signatures and artifact fields.

``FloatArray`` is what almost every array of the package is: ``float64`` of any shape (the
shapes are in the docstrings and checked at run time, :mod:`stages._checks`).  The others are
the masks and integer stamps that some functions take or return.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

#: an array of float64 (``np.float64``, Python's ``float``), any shape
FloatArray = NDArray[np.float64]
#: an array of booleans (a mask), any shape
BoolArray = NDArray[np.bool_]
#: an array of int64 (time stamps in nanoseconds), any shape
IntArray = NDArray[np.int64]

__all__ = ["BoolArray", "FloatArray", "IntArray"]
