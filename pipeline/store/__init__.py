"""The store: what a run leaves on disk, and nothing else.

The MCAP log and its protobuf schemas (``log``, ``schema``), the manifest
(``manifest``), a run directory read, locked and cleared (``rundir``), a sweep's
record (``sweeps``), the input files a run read (``inputs``), atomic writes
(``atomic``) and reads of regular files only (``regular``).  The bottom layer of :mod:`pipeline`: it imports only
:mod:`pipeline.config`, :mod:`pipeline.errors`, :mod:`pipeline.seeds`,
:mod:`pipeline.resources` and :mod:`stages`, never a layer above it
(``tests/project/test_layers.py``).
"""
