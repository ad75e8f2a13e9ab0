"""The four stages of one ILC trial, as pure functions on typed artifacts.

``simulate``  runs the plant on an input and returns a :class:`~stages.artifacts.Trial`;
``identify``  fits a model of the plant from logged trials (EDMD for POILC);
``design``    turns a model into a learning gain (the lifted model and Riccati solvers);
``update``    applies the gain to the last error to give the next input.

Each ILC law (``stages.laws``) supplies its own identify / design / update built
from these parts, and :func:`stages.laws.base.step` is the one place that sequences
identify, design and update (with :meth:`stages.laws.base.Design.window`, the one data-window
rule): the trial loop (:mod:`pipeline.execution.trials`), the recording of a measured trial
(:mod:`pipeline.execution.recording`) and the replay (:mod:`pipeline.audit.replay`) use them.
Nothing in this package does file I/O, logging or printing, and nothing here holds global
mutable state.
"""
