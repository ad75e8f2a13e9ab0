"""The root of the package's exceptions, and those raised by the stages.

:class:`PoilcError` is the one root: every error the package raises on purpose (the stages'
and the pipeline's, :mod:`pipeline.errors`, whose docstring draws the whole tree) derives from
it, so ``except PoilcError`` catches them all and nothing else.  Every error a stage raises on
purpose derives from :class:`StageError`:

- :class:`ParameterError` (also a ``ValueError``): a parameter invalid for this plant or design;
- :class:`ShapeError` (also a ``ValueError``): an array argument of the wrong shape;
- :class:`AlignmentError` (also a ``ValueError``): measured stamps that cannot be put on the grid;
- :class:`DivergenceError`, :class:`BadModelError`, :class:`RiccatiError`, :class:`PlantError`:
  a trial that failed (they end the design; the run goes on).

A plain ``ValueError`` or ``TypeError`` from the stages is a programming error of the code that
calls them (an artifact class declared wrong, a design whose ``memory`` is not positive), never
a judgement of input a user gave.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

ErrorT = TypeVar("ErrorT", bound="PoilcError")


class PoilcError(Exception):
    """The root of every error the package raises on purpose (exit code 1 unless a subclass says otherwise).

    Picklable whatever a subclass's constructor takes (a worker process hands
    it back to the parent as it is).
    """

    exit_code = 1

    def __reduce__(self) -> tuple[Callable[[type[PoilcError], str, dict[str, object]], PoilcError], _Pickled]:
        return _restore, (type(self), str(self), self.__dict__)


#: what :meth:`PoilcError.__reduce__` gives :func:`_restore`: the class, the message and the instance's attributes
_Pickled = tuple[type[PoilcError], str, dict[str, object]]


def _restore(cls: type[ErrorT], message: str, state: dict[str, object]) -> ErrorT:
    error = cls.__new__(cls)
    Exception.__init__(error, message)
    error.__dict__.update(state)
    return error


class StageError(PoilcError):
    """Base class of every error raised on purpose by a stage."""


class ParameterError(StageError, ValueError):
    """A parameter is invalid for this plant or this design.

    ``key`` is the dotted parameter key (for example ``poilc.Q``), ``found`` a short
    description of the value found and ``expected`` what was expected.
    """

    def __init__(self, key: str, found: str, expected: str):
        self.key, self.found, self.expected = key, found, expected
        super().__init__(f"{key}: expected {expected}, found {found}")


class ShapeError(StageError, ValueError):
    """An array argument has the wrong shape."""

    def __init__(self, name: str, expected: tuple[int | str, ...] | str, found: tuple[int, ...]):
        self.name, self.expected, self.found = name, expected, found
        super().__init__(f"{name}: expected shape {expected}, found {found}")


class AlignmentError(StageError, ValueError):
    """Measured stamps or a start time that cannot be put on the sample grid (:mod:`stages.measure.align`);
    a one-line message, to which the reader of the file adds the file's name."""


class DivergenceError(StageError):
    """A trial's state or output became non-finite or left the allowed bound."""

    def __init__(self, trial: int, sample: int, what: str):
        self.trial, self.sample = trial, sample
        super().__init__(f"trial {trial}: {what} at sample t={sample}")


class BadModelError(StageError):
    """An identified model violates the bad-model policy."""

    def __init__(self, trial: int, reason: str):
        self.trial = trial
        super().__init__(f"trial {trial}: identified model rejected: {reason}")


class RiccatiError(StageError):
    """The Riccati equation of the gain design could not be solved."""

    def __init__(self, trial: int, reason: str):
        self.trial = trial
        super().__init__(f"trial {trial}: Riccati solve failed: {reason}")


class PlantError(StageError):
    """The plant (a user's ``module:attribute``) raised, or returned what it did not declare, during a trial.

    ``call`` names the method (``step``, ``output``, ``jacobians``, ...), ``sample``
    the sample ``t`` of the call, ``traceback`` the plant's own traceback (its last
    frames; empty when it returned a wrong value rather than raising).
    """

    def __init__(self, trial: int, sample: int, call: str, what: str, traceback: str = ""):
        self.trial, self.sample, self.call, self.what, self.traceback = trial, sample, call, what, traceback
        super().__init__(f"trial {trial}: the plant's {call}() {what} at sample t={sample}")
