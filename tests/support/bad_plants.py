"""Case-study plants that misbehave once, at a chosen call: the user-plant failure tests.

Each misbehaves on one call only of the method it overrides, that of trial 3, sample 0, of
the first design with ``N = 50`` (:data:`AT`, counted per instance from 1: the run calls
``step`` and ``output`` once at start-up, then per trial ``step`` and ``jacobians`` ``N``
times and ``output`` ``N + 1`` times): the first design fails at trial 3 and the designs
after it run as the case study.
"""

from __future__ import annotations

import numpy as np

from stages.simulate.plants import CaseStudyPlant

AT = {"step": 1 + 3 * 50 + 1, "output": 1 + 3 * 51 + 1, "jacobians": 3 * 50 + 1}


class _Once(CaseStudyPlant):
    def __init__(self):
        self.calls = {"step": 0, "output": 0, "jacobians": 0}

    def now(self, method: str) -> bool:
        self.calls[method] += 1
        return self.calls[method] == AT[method]


class RaisesOnce(_Once):
    def step(self, x, u):
        if self.now("step"):
            raise RuntimeError("the user's plant failed")
        return super().step(x, u)


class DividesByZeroOnce(_Once):
    def output(self, x):
        if self.now("output"):
            return 1 / 0
        return super().output(x)


class WrongShapeOnce(_Once):
    def step(self, x, u):
        return np.zeros(3) if self.now("step") else super().step(x, u)


class ScalarOnce(_Once):
    def step(self, x, u):
        return 1.0 if self.now("step") else super().step(x, u)


class RecursesOnce(_Once):
    def step(self, x, u):
        if self.now("step"):
            return self.step_forever(x, u)
        return super().step(x, u)

    def step_forever(self, x, u):
        return self.step_forever(x, u)


class ComplexOnce(_Once):
    def step(self, x, u):
        return super().step(x, u) + (1j if self.now("step") else 0)


class TextOnce(_Once):
    def step(self, x, u):
        return np.array(["a", "b"]) if self.now("step") else super().step(x, u)


class NaNOnce(_Once):
    def output(self, x):
        return np.array([np.nan]) if self.now("output") else super().output(x)


class BadJacobianOnce(_Once):
    def jacobians(self, x, u):
        return (np.eye(3), np.zeros((2, 1))) if self.now("jacobians") else super().jacobians(x, u)


class NaNJacobian(CaseStudyPlant):
    """The case study with a NaN step Jacobian on every sample: the run is fine, its bound checks undetermined."""

    def jacobians(self, x, u):
        fx, fu = super().jacobians(x, u)
        return fx * np.nan, fu


class ComplexAtOnce(CaseStudyPlant):
    def step(self, x, u):
        return super().step(x, u) + 1j


def factory_that_raises():
    raise RuntimeError("the factory failed")


def complex_reference(N, m):
    return np.ones((N, m)) + 1j


class NoDriftPlant:
    """A user plant (no :class:`~stages.simulate.plants.Plant` base) that declares no drifting coefficient."""

    n, l, m = 2, 1, 1

    def step(self, x, u):
        return CaseStudyPlant().step(x, u)

    def output(self, x):
        return x[1:]


class DriftRaises(CaseStudyPlant):
    """Declares a drift whose drifted() raises."""

    def drifted(self, scale):
        raise RuntimeError("no drift today")


class DriftedReturnsJunk(CaseStudyPlant):
    """drifted() returns no plant."""

    def drifted(self, scale):
        return None


class DriftMissingAttribute(CaseStudyPlant):
    """drift_parameter names an attribute the plant does not have."""

    drift_parameter = "stiffness"


class DriftFailsLate(CaseStudyPlant):
    """drifted() fails from trial 3 on (scale above 1 + 2.5 * drift): the design ends there, the run goes on."""

    def drifted(self, scale):
        if scale > 1.0 + 2.5 * 0.01:
            raise ValueError(f"scale {scale} out of range")
        return super().drifted(scale)
