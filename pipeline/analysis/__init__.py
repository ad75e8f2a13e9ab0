"""Analysis: numbers computed from the store alone, never from the simulator.

The per-run tables (``tables``), the convergence-theorem checks (``bounds``)
on the certified span search (``spans``), a sweep's statistics
(``sweep_stats``), the text reports (``report``), the analysis cache (``cache``) and the
gains a log holds as digests only, restored by running the design stage again (``restore``).  It reads the store and
writes only its own parquet tables; it imports nothing of
:mod:`pipeline.outputs`, :mod:`pipeline.audit` or :mod:`pipeline.execution`.
"""
