"""The logging-first POILC pipeline: it sequences the stages, logs every artifact and reads the logs back.

``python -m pipeline --help`` lists the commands.  The numerics live in the
``stages`` package.  This package is in layers whose imports run one way (from
the bottom): the base (``errors``, ``seeds``, ``config``, ``cores``), ``store``
(what a run leaves on disk), ``analysis`` (numbers from the store alone),
``outputs`` (figures, timeline) beside ``audit`` (replay, check), ``execution``
(the trial loop, resume, sweeps) and ``cli``; ``tests/project/test_layers.py`` keeps it so.
"""

__version__ = "0.1.0"

#: version of the log format and of the manifest; what each version changed: docs/log-format.md, "Version history"
LOG_FORMAT_VERSION = 4
