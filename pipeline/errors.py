"""Errors (and the warning) the pipeline reports to the user, and the package's whole exception tree.

One root, :class:`stages.errors.PoilcError`: ``except PoilcError`` catches every error the
package raises on purpose, and the command line turns each into one line and its exit code::

    PoilcError                      stages.errors: the root (exit code 1)
    +-- StageError                  a stage (its design ends; the run goes on; exit code 1)
    |   +-- ParameterError          a parameter invalid for this plant or design (also ValueError)
    |   +-- ShapeError              an array argument of the wrong shape (also ValueError)
    |   +-- AlignmentError          measured stamps that cannot be put on the grid (also ValueError)
    |   +-- DivergenceError         a trial's state or output not finite, or beyond the bound
    |   +-- BadModelError           an identified model rejected by the bad-model policy
    |   +-- RiccatiError            the gain design's Riccati equation not solved
    |   +-- PlantError              a user's plant raised, or returned what it did not declare
    +-- PipelineError               the pipeline (exit code 1)
        +-- HelperDied              a helper process ended without its job's result
        +-- UserError               bad input: exit code 2, one line, nothing written
            +-- ConfigError         a parameter or parameter file (also ValueError)
            +-- RunDirError         a run directory that cannot be used
            +-- RunFileError        a file of a run that cannot be read: missing, damaged, incompatible
            |   +-- LogError        a design's MCAP log
            |   +-- ManifestError   the manifest.json
            |   +-- TableError      an analysis table (.parquet)
            +-- ReplayError         a replay that cannot be served
            +-- MeasurementError    a measured trial that cannot be recorded
            +-- CampaignComplete    a record on a campaign that has all its trials
            +-- ViewError           the rerun file or viewer cannot be written or reached
            +-- NotRegularFile      a FIFO, device, directory... where a file is read (also OSError)

    PipelineWarning (UserWarning)   what stops nothing; printed as "warning: MESSAGE"

:class:`UserError` (exit code 2) means bad input: parameters, files, an existing run directory,
a damaged or incompatible log.  Nothing has been written when one is raised.  Errors raised by
the stages during a run are recorded in the manifest and give exit code 1.
"""

from __future__ import annotations

from pathlib import Path

from stages.errors import PoilcError

__all__ = [
    "CampaignComplete",
    "ConfigError",
    "HelperDied",
    "LogError",
    "ManifestError",
    "MeasurementError",
    "NotRegularFile",
    "PipelineError",
    "PipelineWarning",
    "PoilcError",
    "ReplayError",
    "RunDirError",
    "RunFileError",
    "TableError",
    "UserError",
    "ViewError",
]


class PipelineWarning(UserWarning):
    """What the user should know and that stops nothing (a derived file rebuilt, a helper process
    that died, a resume in another environment).  The library warns with it; the command line
    prints each one as ``warning: MESSAGE`` on standard error."""


class PipelineError(PoilcError):
    """Base class of the pipeline's own errors."""


class HelperDied(PipelineError):
    """A helper process ended without giving the result of its job (exit code 1)."""


class UserError(PipelineError):
    """Bad input from the user: exit code 2, one line, nothing written."""

    exit_code = 2


class ConfigError(UserError, ValueError):
    """An invalid parameter or parameter file; the message names the dotted key or the file."""


class RunDirError(UserError):
    """The run directory cannot be used (exists without ``--force``, not writable, missing)."""


class RunFileError(UserError):
    """A file of a run directory cannot be read: missing, damaged, or of an incompatible format."""


class LogError(RunFileError):
    """A design's log file cannot be read: missing, damaged, or of an incompatible format."""


class ManifestError(RunFileError):
    """A ``manifest.json`` missing, unreadable or not a valid manifest: the message names the file and
    the field (exit code 2)."""


class TableError(RunFileError):
    """A table file that cannot be read: not a regular file, or not parquet."""


class ReplayError(UserError):
    """A replay request that cannot be served (unknown design, trial out of range)."""


class MeasurementError(UserError):
    """A measured trial that cannot be recorded (a file of the wrong kind, samples or channels missing,
    values not finite, an applied input other than the logged one, a gap too long): the message names
    the file and what is wrong, and nothing was recorded."""


class CampaignComplete(UserError):
    """``record`` on a design whose campaign has all its trials (exit code 2, nothing changed)."""


class ViewError(UserError):
    """The rerun file cannot be written (destination, ``RERUN=off``) or does not exist: exit code 2."""


class NotRegularFile(UserError, OSError):
    """The path is not a regular file; ``kind`` says what it is (``a directory``, ``a FIFO``, ...).

    An ``OSError`` too, with ``filename`` and ``strerror`` as the command line prints them: the
    readers of a run's files (:mod:`pipeline.store.regular_files`) raise it before opening a FIFO or a
    device, and their callers mostly turn it into the error of what they read."""

    def __init__(self, path: Path, kind: str):
        super().__init__(f"{path}: not a regular file ({kind})")
        self.filename = str(path)
        self.strerror = f"not a regular file ({kind})"  # what the command line prints after the file name
        self.kind = kind

    def __str__(self) -> str:
        return f"{self.filename}: {self.strerror}"

    def __reduce__(self):  # filename and strerror live in OSError's fields, not in __dict__
        return type(self), (Path(self.filename), self.kind)
