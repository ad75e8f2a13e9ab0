"""Audit: is a run what it says it is?

Stage replay (``replay``: every stage again from its logged inputs, compared bit
for bit) and verification of a run or sweep directory (``check``).  Beside
:mod:`pipeline.outputs`, on :mod:`pipeline.store` and :mod:`pipeline.analysis`;
it changes nothing on disk.
"""
