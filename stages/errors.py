"""Exceptions raised by the stages.

Every error a stage raises on purpose derives from :class:`StageError`; the
command line turns them into one clear line and a non-zero exit.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

StageErrorT = TypeVar("StageErrorT", bound="StageError")


class StageError(Exception):
    """Base class of every error raised on purpose by a stage.

    Picklable whatever a subclass's constructor takes (a worker process hands
    it back to the parent as it is).
    """

    def __reduce__(self) -> tuple[Callable[[type[StageError], str, dict[str, object]], StageError], _Pickled]:
        return _restore, (type(self), str(self), self.__dict__)


#: what :meth:`StageError.__reduce__` gives :func:`_restore`: the class, the message and the instance's attributes
_Pickled = tuple[type[StageError], str, dict[str, object]]


def _restore(cls: type[StageErrorT], message: str, state: dict[str, object]) -> StageErrorT:
    error = cls.__new__(cls)
    Exception.__init__(error, message)
    error.__dict__.update(state)
    return error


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
