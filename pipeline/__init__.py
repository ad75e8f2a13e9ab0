"""The logging-first POILC pipeline: runner, configuration, MCAP log and analysis.

``python -m pipeline --help`` lists the commands.  The numerics live in the
``stages`` package; this package sequences them, logs every artifact and reads
the logs back.
"""

__version__ = "0.1.0"

#: version of the log format (MCAP topics, schemas, metadata); bumped on any
#: change that an older reader could misread
LOG_FORMAT_VERSION = 1
