"""The store: what a run leaves on disk, and nothing else.

The MCAP log and its protobuf schemas (``log``, ``schema``), the manifest
(``manifest``), a run directory's layout, lock, ownership and clearing (``rundir``),
reading a run: its manifest and logs checked against each other (``reading``), a
sweep's record (``sweeps``), the input files a run read (``inputs``), atomic writes
(``atomic``) and reads of regular files only (``regular_files``).  Nothing here runs a
stage (restoring digest-only gains is :mod:`pipeline.analysis.restore`), and the readers
of a machine's files are :mod:`pipeline.measurement`.  The bottom layer of :mod:`pipeline`: it imports only
:mod:`pipeline.config`, :mod:`pipeline.errors`, :mod:`pipeline.seeds`,
:mod:`pipeline.resources` and :mod:`stages`, never a layer above it
(``tests/project/test_layers.py``).
"""
