"""The logging-first POILC pipeline: it sequences the stages, logs every artifact and reads the logs back.

``python -m pipeline --help`` lists the commands.  The numerics live in the
``stages`` package.  This package is in layers whose imports run one way (from
the bottom): the base (``errors``, ``seeds``, ``config``, ``cores``), ``store``
(what a run leaves on disk), ``analysis`` (numbers from the store alone),
``outputs`` (figures, timeline) beside ``audit`` (replay, check), ``execution``
(the trial loop, resume, sweeps) and ``cli``; ``tests/project/test_layers.py`` keeps it so.
"""

__version__ = "0.1.0"

#: version of the log format (MCAP topics, schemas, metadata, checksums) and of
#: the manifest; bumped on any change that an older reader could misread.
#: 2: the metadata record carries its own CRC, the data section a CRC.
#: 3: a trial holds the plant's per-sample Jacobians, not the lifted N x N one;
#:    POILC's gain may hold digests of P and L instead of the matrices.
#: 4: the metadata carries the SHA-256 of the run's parameters (``params_sha256``).
LOG_FORMAT_VERSION = 4
