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

import copy
import inspect
import traceback
from collections.abc import Callable
from typing import Literal, Protocol, cast, overload

import numpy as np
from numpy.typing import ArrayLike

from stages._types import FloatArray
from stages.errors import ParameterError, PlantError
from stages.user_code import import_attribute


def plant_error(exc: Exception, trial: int, sample: int, call: str) -> PlantError:
    """The :class:`PlantError` for an exception the plant raised, with its last frames as the traceback."""
    frames = traceback.format_exception(type(exc), exc, exc.__traceback__, limit=-PLANT_TRACEBACK_FRAMES)
    return PlantError(trial, sample, call, f"raised {type(exc).__name__}: {_short(exc)}", "".join(frames))


#: frames of the plant's traceback kept in the error (a recursion has a thousand)
PLANT_TRACEBACK_FRAMES = 20


def _short(exc: object, limit: int = 200) -> str:
    text = " ".join(str(exc).split()) or "(no message)"
    return text if len(text) <= limit else text[: limit - 3] + "..."


class Plant:
    """Base class (and protocol) of a plant.  Subclasses set ``n``, ``l``, ``m``."""

    n: int
    l: int  # noqa: E741 - the paper's name for the number of inputs
    m: int
    #: whether :meth:`jacobians` and :meth:`output_jacobian` are implemented
    has_jacobians: bool = False
    #: the attribute holding the coefficient ``uncertainty.drift`` scales, or None: the plant does not drift
    drift_parameter: str | None = None

    def drifted(self, scale: float) -> Plant:
        """This plant with its drifting coefficient (the attribute named by :attr:`drift_parameter`)
        multiplied by ``scale``: a shallow copy with that attribute replaced.  A plant whose
        coefficient enters constants computed once overrides this."""
        if self.drift_parameter is None:
            raise NotImplementedError(f"{type(self).__name__} declares no drift_parameter")
        new = copy.copy(self)
        setattr(new, self.drift_parameter, getattr(self, self.drift_parameter) * scale)
        return new

    def step(self, x: FloatArray, u: FloatArray) -> FloatArray:
        """``f(x, u)``: the next state, shape ``(n,)``."""
        raise NotImplementedError

    def output(self, x: FloatArray) -> FloatArray:
        """``h(x)``: the output, shape ``(m,)``."""
        raise NotImplementedError

    def jacobians(self, x: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(df/dx, df/du)`` at ``(x, u)``, shapes ``(n, n)`` and ``(n, l)``."""
        raise NotImplementedError

    def output_jacobian(self, x: FloatArray) -> FloatArray:
        """``dh/dx`` at ``x``, shape ``(m, n)``."""
        raise NotImplementedError


class CaseStudyPlant(Plant):
    """The nonlinear plant of the paper's section 5.

    ``x1(t+1) = cos(x1) + 0.3 x1 x2``, ``x2(t+1) = 0.4 sin(x1) + cos(x2) + u``,
    ``y = x2``.  The coupling ``0.3`` is :attr:`coupling`, the coefficient that drifts.
    """

    n, l, m = 2, 1, 1
    has_jacobians = True
    drift_parameter = "coupling"
    coupling = 0.3
    _C: FloatArray = np.array([[0.0, 1.0]])

    def step(self, x: FloatArray, u: FloatArray) -> FloatArray:
        x1, x2 = x
        return np.array([np.cos(x1) + self.coupling * x1 * x2, 0.4 * np.sin(x1) + np.cos(x2) + u[0]])

    def output(self, x: FloatArray) -> FloatArray:
        return self._C @ x

    def jacobians(self, x: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray]:
        x1, x2 = x
        fx = np.array([[-np.sin(x1) + self.coupling * x2, self.coupling * x1], [0.4 * np.cos(x1), -np.sin(x2)]])
        return fx, np.array([[0.0], [1.0]])

    def output_jacobian(self, x: FloatArray) -> FloatArray:
        return self._C


class LinearPlant(Plant):
    """``x(t+1) = A x + B u``, ``y = C x``: the exact oracle for identification tests.  The input
    matrix ``B`` drifts (an actuator whose gain changes)."""

    has_jacobians = True
    drift_parameter = "B"
    A: FloatArray
    B: FloatArray
    C: FloatArray

    def __init__(self, A: ArrayLike, B: ArrayLike, C: ArrayLike) -> None:
        self.A, self.B, self.C = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, C))
        self.n, self.l, self.m = self.A.shape[0], self.B.shape[1], self.C.shape[0]
        if self.A.shape != (self.n, self.n) or self.B.shape[0] != self.n or self.C.shape[1] != self.n:
            raise ParameterError(
                "LinearPlant", f"A{self.A.shape} B{self.B.shape} C{self.C.shape}", "shapes A (n, n), B (n, l), C (m, n)"
            )

    def step(self, x: FloatArray, u: FloatArray) -> FloatArray:
        return self.A @ x + self.B @ u

    def output(self, x: FloatArray) -> FloatArray:
        return self.C @ x

    def jacobians(self, x: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray]:
        return self.A, self.B

    def output_jacobian(self, x: FloatArray) -> FloatArray:
        return self.C


def mass_spring_damper(
    mass: float = 1.0, stiffness: float = 100.0, damping: float = 0.2, dt: float = 0.01
) -> LinearPlant:
    """A mass-spring-damper, force in, position out, sampled with a zero-order hold.

    The defaults (natural frequency 10 rad/s, damping ratio 0.01, 100 Hz) give a
    lightly damped, ill-conditioned lifted model: a stress test for gain design.
    """
    import scipy.linalg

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


class Dynamics(Protocol):
    """A continuous-time vector field ``dynamics(x, u, jacobians)``: ``F(x, u)``, with ``jacobians`` also
    ``dF/dx`` and ``dF/du`` (see :func:`rk4_step`)."""

    @overload
    def __call__(self, x: FloatArray, u: FloatArray, jacobians: Literal[False]) -> FloatArray: ...
    @overload
    def __call__(
        self, x: FloatArray, u: FloatArray, jacobians: Literal[True]
    ) -> tuple[FloatArray, FloatArray, FloatArray]: ...


@overload
def rk4_step(
    dynamics: Dynamics, x: ArrayLike, u: ArrayLike, dt: float, substeps: int = 1, jacobians: Literal[False] = False
) -> FloatArray: ...
@overload
def rk4_step(
    dynamics: Dynamics, x: ArrayLike, u: ArrayLike, dt: float, substeps: int = 1, *, jacobians: Literal[True]
) -> tuple[FloatArray, FloatArray, FloatArray]: ...
def rk4_step(
    dynamics: Dynamics, x: ArrayLike, u: ArrayLike, dt: float, substeps: int = 1, jacobians: bool = False
) -> FloatArray | tuple[FloatArray, FloatArray, FloatArray]:
    """``substeps`` classical RK4 steps of ``x' = F(x, u)`` over ``dt``, ``u`` held (zero-order hold).

    ``dynamics(x, u, jacobians)`` returns ``F`` or, with ``jacobians``, ``(F, dF/dx, dF/du)``.
    With ``jacobians`` the result is ``(x(t + dt), dx(t + dt)/dx(t), dx(t + dt)/du)``: the chain
    rule through the four stages of each substep and through the substeps, the exact Jacobian
    of the discrete map (not of the continuous flow).
    """
    h = dt / substeps
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    if not jacobians:
        for _ in range(substeps):
            k1 = dynamics(x, u, False)
            k2 = dynamics(x + 0.5 * h * k1, u, False)
            k3 = dynamics(x + 0.5 * h * k2, u, False)
            k4 = dynamics(x + h * k3, u, False)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return x
    n, l = x.shape[0], u.shape[0]
    eye = np.eye(n)
    Jx, Ju = eye.copy(), np.zeros((n, l))  # d x / d x(t), d x / d u along the substeps
    for _ in range(substeps):
        k1, A1, B1 = dynamics(x, u, True)
        K1x, K1u = A1, B1
        k2, A2, B2 = dynamics(x + 0.5 * h * k1, u, True)
        K2x, K2u = A2 @ (eye + 0.5 * h * K1x), A2 @ (0.5 * h * K1u) + B2
        k3, A3, B3 = dynamics(x + 0.5 * h * k2, u, True)
        K3x, K3u = A3 @ (eye + 0.5 * h * K2x), A3 @ (0.5 * h * K2u) + B3
        k4, A4, B4 = dynamics(x + h * k3, u, True)
        K4x, K4u = A4 @ (eye + h * K3x), A4 @ (h * K3u) + B4
        Sx = eye + (h / 6.0) * (K1x + 2.0 * K2x + 2.0 * K3x + K4x)  # this substep's d x+ / d x
        Su = (h / 6.0) * (K1u + 2.0 * K2u + 2.0 * K3u + K4u)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        Jx, Ju = Sx @ Jx, Sx @ Ju + Su
    return x, Jx, Ju


class SampledPlant(Plant):
    """A continuous-time plant ``x' = F(x, u)``, ``y = C x`` sampled every ``dt`` by :func:`rk4_step`
    (``substeps`` RK4 steps, ``u`` held): subclasses give ``dynamics(x, u, jacobians)``, ``dt``,
    ``substeps`` and the output matrix ``_C``; the step's Jacobians are those of the discrete map."""

    has_jacobians = True
    _C: FloatArray
    dt: float
    substeps: int

    @overload
    def dynamics(self, x: FloatArray, u: FloatArray, jacobians: Literal[False] = False) -> FloatArray: ...
    @overload
    def dynamics(
        self, x: FloatArray, u: FloatArray, jacobians: Literal[True]
    ) -> tuple[FloatArray, FloatArray, FloatArray]: ...
    def dynamics(
        self, x: FloatArray, u: FloatArray, jacobians: bool = False
    ) -> FloatArray | tuple[FloatArray, FloatArray, FloatArray]:
        """``F(x, u)``, with ``jacobians`` also ``(F, dF/dx, dF/du)``."""
        raise NotImplementedError

    def step(self, x: FloatArray, u: FloatArray) -> FloatArray:
        return rk4_step(self.dynamics, x, u, self.dt, self.substeps)

    def output(self, x: FloatArray) -> FloatArray:
        return self._C @ x

    def jacobians(self, x: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray]:
        _, fx, fu = rk4_step(self.dynamics, x, u, self.dt, self.substeps, jacobians=True)
        return fx, fu

    def output_jacobian(self, x: FloatArray) -> FloatArray:
        return self._C


class VanDerPolPlant(SampledPlant):
    """A forced Van der Pol oscillator, sampled: ``x1' = x2``, ``x2' = mu (1 - x1^2) x2 - x1 + u``, ``y = x1``.

    Discretised with ``substeps`` classical RK4 steps per sample period ``dt`` (seconds), ``u``
    held over the period; :meth:`jacobians` is the exact Jacobian of that discrete map (chain
    rule through the RK4 stages).  Defaults ``mu = 1``, ``dt = 0.1`` s, one RK4 step per sample:
    the limit cycle (amplitude about 2.01) has a period of about 6.66 s, so ``N = 50`` samples
    (5 s) cover three quarters of a cycle.  ``mu`` drifts.  See ``docs/plants.md``.
    """

    n, l, m = 2, 1, 1
    drift_parameter = "mu"
    _C = np.array([[1.0, 0.0]])

    def __init__(self, mu: float = 1.0, dt: float = 0.1, substeps: int = 1) -> None:
        self.mu, self.dt, self.substeps = float(mu), float(dt), int(substeps)

    @overload
    def dynamics(self, x: FloatArray, u: FloatArray, jacobians: Literal[False] = False) -> FloatArray: ...
    @overload
    def dynamics(
        self, x: FloatArray, u: FloatArray, jacobians: Literal[True]
    ) -> tuple[FloatArray, FloatArray, FloatArray]: ...
    def dynamics(
        self, x: FloatArray, u: FloatArray, jacobians: bool = False
    ) -> FloatArray | tuple[FloatArray, FloatArray, FloatArray]:
        """The continuous-time vector field ``F(x, u)`` (and ``dF/dx``, ``dF/du``)."""
        x1, x2 = x
        F = np.array([x2, self.mu * (1.0 - x1 * x1) * x2 - x1 + u[0]])
        if not jacobians:
            return F
        A = np.array([[0.0, 1.0], [-2.0 * self.mu * x1 * x2 - 1.0, self.mu * (1.0 - x1 * x1)]])
        return F, A, np.array([[0.0], [1.0]])


class TwoLinkArmPlant(SampledPlant):
    """A two-link planar arm: ``M(q) q'' + C(q, q') q' + D q' + g(q) = tau``, ``y = q``.

    State ``x = (q1, q2, q1', q2')`` (rad, rad/s; ``q2`` relative to link 1), input the joint
    torques ``tau`` (N m), output the joint angles.  Uniform rods of masses ``m1``, ``m2`` (kg)
    and lengths ``l1``, ``l2`` (m): centres of mass at half length, inertias ``m l^2 / 12``
    about them; viscous joint friction ``D = damping * I`` (N m s/rad); ``gravity`` (m/s^2)
    acts in the plane along ``-y`` with ``q1`` measured from ``+x`` (default 0: the arm moves
    in a horizontal plane).  Discretised with ``substeps`` classical RK4 steps per sample
    period ``dt`` (s), the torque held over the period; :meth:`jacobians` is the exact Jacobian
    of that map (chain rule through the stages, ``d(M^-1)/dq2 = -M^-1 (dM/dq2) M^-1``).
    Defaults: 1 kg, 1 m links, damping 0.1, no gravity, ``dt = 0.05`` s (``N = 50``: 2.5 s).
    The mass ``m2`` of link 2 drifts (a payload that changes).
    """

    n, l, m = 4, 2, 2
    drift_parameter = "m2"
    _C = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])

    def drifted(self, scale: float) -> TwoLinkArmPlant:
        return TwoLinkArmPlant(
            m1=self.m1,
            m2=self.m2 * scale,
            l1=self.l1,
            l2=self.l2,
            damping=self.damping,
            gravity=self.gravity,
            dt=self.dt,
            substeps=self.substeps,
        )

    def __init__(
        self,
        m1: float = 1.0,
        m2: float = 1.0,
        l1: float = 1.0,
        l2: float = 1.0,
        damping: float = 0.1,
        gravity: float = 0.0,
        dt: float = 0.05,
        substeps: int = 1,
    ) -> None:
        self.m1, self.m2, self.l1, self.l2 = float(m1), float(m2), float(l1), float(l2)
        self.damping, self.gravity, self.dt, self.substeps = float(damping), float(gravity), float(dt), int(substeps)
        lc1, lc2 = self.l1 / 2, self.l2 / 2
        I1, I2 = self.m1 * self.l1**2 / 12, self.m2 * self.l2**2 / 12
        # M(q) = [[a + 2 b cos q2, d + b cos q2], [d + b cos q2, d]]
        self._a = I1 + I2 + self.m1 * lc1**2 + self.m2 * (self.l1**2 + lc2**2)
        self._b = self.m2 * self.l1 * lc2
        self._d = I2 + self.m2 * lc2**2
        # g(q) = [g1 cos q1 + g2 cos(q1 + q2), g2 cos(q1 + q2)]
        self._g1 = (self.m1 * lc1 + self.m2 * self.l1) * self.gravity
        self._g2 = self.m2 * lc2 * self.gravity

    def mass_matrix(self, q: FloatArray) -> FloatArray:
        c2 = np.cos(q[1])
        off = self._d + self._b * c2
        return np.array([[self._a + 2 * self._b * c2, off], [off, self._d]])

    def energy(self, x: FloatArray) -> float:
        """Kinetic plus potential energy (J), conserved without torque and damping."""
        q, w = x[:2], x[2:]
        potential = self._g1 * np.sin(q[0]) + self._g2 * np.sin(q[0] + q[1])
        energy: float = 0.5 * w @ self.mass_matrix(q) @ w + potential  # (a float64)
        return energy

    @overload
    def dynamics(self, x: FloatArray, u: FloatArray, jacobians: Literal[False] = False) -> FloatArray: ...
    @overload
    def dynamics(
        self, x: FloatArray, u: FloatArray, jacobians: Literal[True]
    ) -> tuple[FloatArray, FloatArray, FloatArray]: ...
    def dynamics(
        self, x: FloatArray, u: FloatArray, jacobians: bool = False
    ) -> FloatArray | tuple[FloatArray, FloatArray, FloatArray]:
        """The continuous-time vector field ``F(x, u) = (q', q'')`` (and ``dF/dx``, ``dF/du``)."""
        q1, q2, w1, w2 = x
        s2, c2 = np.sin(q2), np.cos(q2)
        s12, c12 = np.sin(q1 + q2), np.cos(q1 + q2)
        h = self._b * s2
        coriolis = np.array([-h * (2 * w1 * w2 + w2 * w2), h * w1 * w1])
        grav = np.array([self._g1 * np.cos(q1) + self._g2 * c12, self._g2 * c12])
        M = self.mass_matrix(x[:2])
        Minv = np.linalg.inv(M)
        rhs = u - coriolis - self.damping * x[2:] - grav
        qdd = Minv @ rhs
        F = np.concatenate([x[2:], qdd])
        if not jacobians:
            return F
        hp = self._b * c2  # dh/dq2
        drhs_dq = np.array(
            [  # d rhs / d(q1, q2)
                [self._g1 * np.sin(q1) + self._g2 * s12, self._g2 * s12 + hp * (2 * w1 * w2 + w2 * w2)],
                [self._g2 * s12, self._g2 * s12 - hp * w1 * w1],
            ]
        )
        dM_dq2 = np.array([[-2 * self._b * s2, -self._b * s2], [-self._b * s2, 0.0]])
        dqdd_dq = Minv @ drhs_dq
        dqdd_dq[:, 1] -= Minv @ (dM_dq2 @ qdd)  # d(M^-1)/dq2 rhs = -M^-1 (dM/dq2) M^-1 rhs
        dcor_dw = np.array([[-2 * h * w2, -2 * h * (w1 + w2)], [2 * h * w1, 0.0]])
        dqdd_dw = Minv @ (-dcor_dw - self.damping * np.eye(2))
        A = np.block([[np.zeros((2, 2)), np.eye(2)], [dqdd_dq, dqdd_dw]])
        return F, A, np.vstack([np.zeros((2, 2)), Minv])


#: registered plants: name -> factory with no arguments
PLANTS: dict[str, Callable[[], Plant]] = {
    "case_study": CaseStudyPlant,
    "mass_spring_damper": mass_spring_damper,
    "mimo_linear": mimo_linear,
    "van_der_pol": VanDerPolPlant,
    "two_link_arm": TwoLinkArmPlant,
}


def resolve_plant(spec: str, key: str = "plant.name") -> Plant:
    """The plant named by ``spec`` (see the module docstring), checked for the protocol."""
    plant: object
    if spec in PLANTS:
        plant = PLANTS[spec]()
    else:
        obj = import_attribute(spec, key, PLANTS)
        if isinstance(obj, type) or (callable(obj) and not hasattr(obj, "step")):
            if inspect.isbuiltin(obj):  # os:system, os:abort: never a plant factory, and not to be called
                raise ParameterError(
                    key, f"{spec!r}, a built-in function", "a Plant instance, or a class or function that returns one"
                )
            try:
                plant = obj()
            except Exception as exc:  # the user's factory fails: a parameter problem, reported in one line
                raise ParameterError(
                    key,
                    f"{spec!r}, whose call with no arguments raised {type(exc).__name__}: {exc}",
                    "a Plant instance, or a class or function that returns one",
                ) from None
        else:
            plant = obj
    for attr in ("n", "l", "m"):
        try:
            value = getattr(plant, attr, None)
        except Exception:  # a property that raises
            value = None
        if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
            raise ParameterError(
                key, repr(spec), f"a plant with a positive integer attribute {attr!r}, found {value!r}"
            )
    for method in ("step", "output"):
        if not callable(getattr(plant, method, None)):
            raise ParameterError(key, repr(spec), f"a plant with a method {method!r}")
    # the checks above are the protocol's (a user's plant need not derive from Plant)
    return cast(Plant, plant)
