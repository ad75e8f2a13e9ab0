"""Errors the pipeline reports to the user.

:class:`UserError` (exit code 2) means bad input: parameters, files, an existing
run directory, a damaged or incompatible log.  Nothing has been written when one
is raised.  Errors raised by the stages (:class:`stages.errors.StageError`) during
a run are recorded in the manifest and give exit code 1.
"""

from __future__ import annotations


class PipelineWarning(UserWarning):
    """What the user should know and that stops nothing (a derived file rebuilt, a helper process
    that died, a resume in another environment).  The library warns with it; the command line
    prints each one as ``warning: MESSAGE`` on standard error."""


class PipelineError(Exception):
    """Base class of the pipeline's own errors."""

    exit_code = 1


class UserError(PipelineError):
    """Bad input from the user: exit code 2, one line, nothing written."""

    exit_code = 2


class ConfigError(UserError, ValueError):
    """An invalid parameter or parameter file; the message names the dotted key or the file."""


class RunDirError(UserError):
    """The run directory cannot be used (exists without ``--force``, not writable, missing)."""


class LogError(UserError):
    """A log file cannot be read: missing, damaged, or of an incompatible format."""


class ReplayError(UserError):
    """A replay request that cannot be served (unknown design, trial out of range)."""


class MeasurementError(UserError):
    """A measured trial that cannot be recorded (a file of the wrong kind, samples or channels missing,
    values not finite, an applied input other than the logged one, a gap too long): the message names
    the file and what is wrong, and nothing was recorded."""
