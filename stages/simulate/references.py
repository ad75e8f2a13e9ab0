"""Reference trajectories ``y_r(1..N)``.

A reference is a function ``(N, m) -> array (N, m)`` giving ``y_r(t)`` for
``t = 1..N``.  Like plants, references are named by a key of :data:`REFERENCES`
or as ``module:attribute``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import cast

import numpy as np

from stages._types import FloatArray
from stages.errors import ParameterError
from stages.user_code import import_attribute


def case_study(N: int, m: int = 1) -> FloatArray:
    """The paper's reference, ``0.8 sin(2 pi t/50) + 2 sin(2 pi t/25) + sin(2 pi t/10)``.

    For ``N != 50`` the same shape is sampled ``N`` times over the trial (the periods
    scale with ``N / 50``), so that long-trial studies track the same curve.  With
    several outputs every output tracks the same curve.
    """
    t = np.arange(1, N + 1) * (50.0 / N)
    y = 0.8 * np.sin(2 * np.pi * t / 50) + 2 * np.sin(2 * np.pi * t / 25) + np.sin(2 * np.pi * t / 10)
    return np.repeat(y[:, None], m, axis=1)


def smooth_step(N: int, m: int = 1) -> FloatArray:
    """A smooth rise from 0 to 1 over the first half of the trial, then held."""
    s = np.clip(np.arange(1, N + 1) / (N / 2), 0.0, 1.0)
    y = s * s * (3 - 2 * s)
    return np.repeat(y[:, None], m, axis=1)


def van_der_pol(N: int, m: int = 1) -> FloatArray:
    """``0.75 (1 - cos(2 pi t / N))``: one smooth excursion from 0 (at rest) to 1.5 and back.

    With the ``van_der_pol`` plant's ``dt = 0.1`` s and ``N = 50`` it is a 5 s swing that
    crosses ``|x1| = 1``, where the oscillator's damping changes sign.
    """
    t = np.arange(1, N + 1) / N
    y = 0.75 * (1.0 - np.cos(2 * np.pi * t))
    return np.repeat(y[:, None], m, axis=1)


def two_link_arm(N: int, m: int = 2) -> FloatArray:
    """Joint angles (rad) from rest at ``q = 0``: ``q1`` a minimum-jerk move to 1 over the trial,
    ``q2`` the out-and-back ``0.4 (1 - cos(2 pi t / N))`` (to 0.8 and back).

    Both start with zero velocity, so the arm at rest at ``x0 = 0`` is on the reference.  With
    ``m != 2`` the columns cycle through these two curves.
    """
    s = np.arange(1, N + 1) / N
    curves = [s**3 * (10 - 15 * s + 6 * s * s), 0.4 * (1.0 - np.cos(2 * np.pi * s))]
    return np.stack([curves[i % 2] for i in range(m)], axis=1)


#: a reference: ``(N, m) -> y_r(1..N)``, shape ``(N, m)``
Reference = Callable[[int, int], FloatArray]

REFERENCES: dict[str, Callable[[], Reference]] = {
    "case_study": lambda: case_study,
    "smooth_step": lambda: smooth_step,
    "van_der_pol": lambda: van_der_pol,
    "two_link_arm": lambda: two_link_arm,
}


def resolve_reference(spec: str, N: int, m: int, key: str = "reference.name") -> FloatArray:
    """Evaluate the reference named by ``spec`` at ``t = 1..N``; shape ``(N, m)``."""
    fn: Callable[[int, int], object]
    if spec in REFERENCES:
        fn = REFERENCES[spec]()
    else:
        # called below as a reference: what it returns is checked there, and what the call raises (a TypeError
        # for an attribute that is no function) is a ParameterError
        fn = cast("Callable[[int, int], object]", import_attribute(spec, key, REFERENCES))
    try:
        with np.errstate(all="ignore"):
            r = np.asarray(fn(N, m))
    except Exception as exc:  # a user function failing is a parameter problem
        raise ParameterError(key, repr(spec), f"a reference function (N, m) -> array; it raised {exc!r}") from None
    if r.dtype.kind not in "iuf":  # never drop an imaginary part, nor read text or booleans as numbers
        raise ParameterError(key, f"{spec!r} returning values of type {r.dtype}", "real numbers")
    r = r.astype(float)
    if r.ndim == 1 and m == 1:
        r = r[:, None]
    if r.shape != (N, m):
        raise ParameterError(key, f"{spec!r} returning shape {r.shape}", f"shape ({N}, {m})")
    if not np.all(np.isfinite(r)):
        raise ParameterError(key, f"{spec!r} returning non-finite values", "finite values")
    return r
