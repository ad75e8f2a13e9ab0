"""Identify stage: fit a model of the plant from logged trials.

POILC's model is a Koopman (EDMD) model on a lifting; the data-driven baselines
keep their own estimators in their design modules (``stages.laws``).
"""

from stages.identify.edmd import EdmdFit, edmd, pinv_svd
from stages.identify.lifting import BASES, Lifting

__all__ = ["BASES", "EdmdFit", "Lifting", "edmd", "pinv_svd"]
