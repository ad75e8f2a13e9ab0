"""Outputs: what a person looks at, drawn from the analysis tables and the logs.

The figures (``figures``), the rerun recording (``timeline``) and its layout
(``blueprint``), the viewer (``viewer``), and the design colours both share
(``palette``).  On :mod:`pipeline.store` and :mod:`pipeline.analysis`; never on
:mod:`pipeline.audit` or :mod:`pipeline.execution`.
"""
