"""Plants: discrete-time systems ``x(t+1) = f(x(t), u(t)), y(t) = h(x(t))``.

A plant declares its dimensions ``n`` (states), ``l`` (inputs), ``m`` (outputs) and
implements :meth:`Plant.step` and :meth:`Plant.output`.  It may also give its own
Jacobians (:meth:`Plant.jacobians`, :meth:`Plant.output_jacobian`); where it does
not, the simulate stage uses central finite differences.

Plants are named in ``params.yaml`` (``plant.name``) either by a key of
:data:`PLANTS` or as ``module:attribute``, where the attribute is a
:class:`Plant` instance or a class / factory called with no arguments.
"""

from __future__ import annotations

import inspect
from typing import Callable

import numpy as np
import scipy.linalg

from stages.errors import ParameterError
from stages.registry import import_attribute


class Plant:
    """Base class (and protocol) of a plant.  Subclasses set ``n``, ``l``, ``m``."""

    n: int
    l: int  # noqa: E741 - the paper's name for the number of inputs
    m: int
    #: whether :meth:`jacobians` and :meth:`output_jacobian` are implemented
    has_jacobians: bool = False

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``f(x, u)``: the next state, shape ``(n,)``."""
        raise NotImplementedError

    def output(self, x: np.ndarray) -> np.ndarray:
        """``h(x)``: the output, shape ``(m,)``."""
        raise NotImplementedError

    def jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(df/dx, df/du)`` at ``(x, u)``, shapes ``(n, n)`` and ``(n, l)``."""
        raise NotImplementedError

    def output_jacobian(self, x: np.ndarray) -> np.ndarray:
        """``dh/dx`` at ``x``, shape ``(m, n)``."""
        raise NotImplementedError


class CaseStudyPlant(Plant):
    """The nonlinear plant of the paper's section 5.

    ``x1(t+1) = cos(x1) + 0.3 x1 x2``, ``x2(t+1) = 0.4 sin(x1) + cos(x2) + u``,
    ``y = x2``.
    """

    n, l, m = 2, 1, 1
    has_jacobians = True
    _C = np.array([[0.0, 1.0]])

    def step(self, x, u):
        x1, x2 = x
        return np.array([np.cos(x1) + 0.3 * x1 * x2, 0.4 * np.sin(x1) + np.cos(x2) + u[0]])

    def output(self, x):
        return self._C @ x

    def jacobians(self, x, u):
        x1, x2 = x
        fx = np.array([[-np.sin(x1) + 0.3 * x2, 0.3 * x1], [0.4 * np.cos(x1), -np.sin(x2)]])
        return fx, np.array([[0.0], [1.0]])

    def output_jacobian(self, x):
        return self._C


class LinearPlant(Plant):
    """``x(t+1) = A x + B u``, ``y = C x``: the exact oracle for identification tests."""

    has_jacobians = True

    def __init__(self, A, B, C):
        self.A, self.B, self.C = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, C))
        self.n, self.l, self.m = self.A.shape[0], self.B.shape[1], self.C.shape[0]
        if self.A.shape != (self.n, self.n) or self.B.shape[0] != self.n or self.C.shape[1] != self.n:
            raise ValueError(f"LinearPlant: inconsistent shapes A{self.A.shape} B{self.B.shape} C{self.C.shape}")

    def step(self, x, u):
        return self.A @ x + self.B @ u

    def output(self, x):
        return self.C @ x

    def jacobians(self, x, u):
        return self.A, self.B

    def output_jacobian(self, x):
        return self.C


def mass_spring_damper(mass=1.0, stiffness=100.0, damping=0.2, dt=0.01) -> LinearPlant:
    """A mass-spring-damper, force in, position out, sampled with a zero-order hold.

    The defaults (natural frequency 10 rad/s, damping ratio 0.01, 100 Hz) give a
    lightly damped, ill-conditioned lifted model: a stress test for gain design.
    """
    Ac = np.array([[0.0, 1.0], [-stiffness / mass, -damping / mass]])
    Bc = np.array([[0.0], [1.0 / mass]])
    M = scipy.linalg.expm(np.block([[Ac, Bc], [np.zeros((1, 3))]]) * dt)
    return LinearPlant(M[:2, :2], M[:2, 2:], [[1.0, 0.0]])


def mimo_linear() -> LinearPlant:
    """A stable two-input two-output linear plant (discretised coupled masses)."""
    A = np.array([[0.9, 0.1, 0.0, 0.0], [-0.2, 0.8, 0.05, 0.0], [0.0, 0.0, 0.85, 0.1], [0.05, 0.0, -0.1, 0.9]])
    B = np.array([[0.0, 0.0], [0.5, 0.0], [0.0, 0.0], [0.1, 0.4]])
    C = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    return LinearPlant(A, B, C)


#: registered plants: name -> factory with no arguments
PLANTS: dict[str, Callable[[], Plant]] = {
    "case_study": CaseStudyPlant,
    "mass_spring_damper": mass_spring_damper,
    "mimo_linear": mimo_linear,
}


def resolve_plant(spec: str, key: str = "plant.name") -> Plant:
    """The plant named by ``spec`` (see the module docstring), checked for the protocol."""
    if spec in PLANTS:
        plant = PLANTS[spec]()
    else:
        obj = import_attribute(spec, key, PLANTS)
        if isinstance(obj, type) or (callable(obj) and not hasattr(obj, "step")):
            if inspect.isbuiltin(obj):  # os:system, os:abort: never a plant factory, and not to be called
                raise ParameterError(key, f"{spec!r}, a built-in function", "a Plant instance, or a class or function that returns one")
            try:
                plant = obj()
            except Exception as exc:  # the user's factory fails: a parameter problem, reported in one line
                raise ParameterError(key, f"{spec!r}, whose call with no arguments raised {type(exc).__name__}: {exc}",
                                     "a Plant instance, or a class or function that returns one") from None
        else:
            plant = obj
    for attr in ("n", "l", "m"):
        try:
            value = getattr(plant, attr, None)
        except Exception:  # a property that raises
            value = None
        if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
            raise ParameterError(key, repr(spec), f"a plant with a positive integer attribute {attr!r}, found {value!r}")
    for method in ("step", "output"):
        if not callable(getattr(plant, method, None)):
            raise ParameterError(key, repr(spec), f"a plant with a method {method!r}")
    return plant
