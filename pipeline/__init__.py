"""The logging-first POILC pipeline: runner, configuration, MCAP log and analysis.

``python -m pipeline --help`` lists the commands.  The numerics live in the
``stages`` package; this package sequences them, logs every artifact and reads
the logs back.
"""

__version__ = "0.1.0"

#: version of the log format (MCAP topics, schemas, metadata, checksums) and of
#: the manifest; bumped on any change that an older reader could misread.
#: 2: the metadata record carries its own CRC, the data section a CRC.
#: 3: a trial holds the plant's per-sample Jacobians, not the lifted N x N one;
#:    POILC's gain may hold digests of P and L instead of the matrices.
LOG_FORMAT_VERSION = 3
