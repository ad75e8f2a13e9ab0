"""The four stages of one ILC trial, as pure functions on typed artifacts.

``simulate``  runs the plant on an input and returns a :class:`~stages.artifacts.Trial`;
``identify``  fits a model of the plant from logged trials (EDMD for POILC);
``design``    turns a model into a learning gain (the lifted model and Riccati solvers);
``update``    applies the gain to the last error to give the next input.

Each ILC law (``stages.laws``) supplies its own identify / design / update built
from these parts.  Nothing in this package does file I/O, logging or printing, and
nothing here holds global mutable state: the runner in :mod:`pipeline.execution.trials` is the
only place that sequences stages.
"""
