"""Execution: the only layer that runs stages to make new trials.

Resolving the case (``case``), the trial loop (``trials``), planning a resume
(``resume``), what a run does after its logs (``postrun``) in helper processes
(``helpers``), and sweeps on Dask (``sweep``).  The top layer below
:mod:`pipeline.cli`: it may use every other layer, and none of them imports it.
"""
