"""Typed artifacts exchanged between stages.

An artifact is a frozen dataclass whose fields are numpy arrays or scalars
(``int``, ``float``, ``str``, ``bool``).  Arrays are stored C-ordered and read-only, so
that an artifact cannot change after a stage returned it.  Each artifact class has
exactly one schema in the log (``pipeline.store.schema`` derives a protobuf message from
the field list), and encoding then decoding it is lossless, bit for bit.

Conventions (paper eqs. 19-23; docs/decisions.md, "Conventions and shapes"): a
trial has ``N`` samples; inputs ``u(0..N-1)`` with ``l`` channels, states
``x(0..N)`` with ``n`` channels, outputs ``y(1..N)`` with ``m`` channels.  Lifted
("super") vectors stack time-major: ``u.ravel()`` of an ``(N, l)`` array is
``[u(0)^T, u(1)^T, ...]^T``.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import typing
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from stages._types import FloatArray

SCALAR_TYPES = (int, float, str, bool)


class Artifact:
    """Base class of every artifact; subclasses are ``@artifact`` dataclasses.

    Every artifact carries ``trial``: the index ``k`` of the trial it belongs to.
    """

    trial: int

    def __post_init__(self) -> None:
        for name, kind in field_kinds(type(self)).items():
            value = getattr(self, name)
            if kind is np.ndarray:
                # C order always: a stage computes the same bits from an artifact made in
                # the run and from one decoded from the log (BLAS sums in an order that
                # depends on memory layout, e.g. L @ e with L in Fortran order)
                array = np.ascontiguousarray(value).view()
                array.flags.writeable = False
                object.__setattr__(self, name, array)
            elif kind is float:
                object.__setattr__(self, name, float(value))
            elif kind is int:
                if isinstance(value, (bool, np.bool_)) or int(value) != value:
                    raise TypeError(f"{type(self).__name__}.{name}: expected an integer, found {value!r}")
                object.__setattr__(self, name, int(value))
            elif kind is bool:
                object.__setattr__(self, name, bool(value))
            elif kind is str:
                object.__setattr__(self, name, str(value))

    def __eq__(self, other: object) -> bool:
        """Bitwise equality: same type, same scalars, arrays with equal dtype, shape and bytes."""
        if type(self) is not type(other):
            return NotImplemented
        for name, kind in field_kinds(type(self)).items():
            a, b = getattr(self, name), getattr(other, name)
            if kind is np.ndarray:
                if a.dtype != b.dtype or a.shape != b.shape or a.tobytes() != b.tobytes():
                    return False
            elif kind is float:
                if np.float64(a).tobytes() != np.float64(b).tobytes():
                    return False
            elif a != b:
                return False
        return True

    # mutable, compared by value: unhashable, as a dataclass with eq and without frozen (typeshed types
    # object.__hash__ as a method, so None is an assignment mypy refuses)
    __hash__ = None  # type: ignore[assignment]

    def for_log(self) -> Artifact:
        """The artifact as it is logged: itself, unless a subclass leaves out what can be recomputed."""
        return self

    @property
    def digest_only(self) -> bool:
        """True for an artifact read from a log that holds only the digests of what
        :meth:`for_log` leaves out (e.g. POILC's gain with ``poilc.gain_storage: digest``)."""
        return False


def array_digest(a: NDArray[np.generic]) -> str:
    """SHA-256 of an array's dtype, shape and C-order bytes: equal digests mean bitwise-equal arrays."""
    a = np.ascontiguousarray(a)
    h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())
    return h.hexdigest()


ArtifactT = TypeVar("ArtifactT", bound=Artifact)


@typing.dataclass_transform(frozen_default=True, eq_default=False, kw_only_default=True)
def artifact(cls: type[ArtifactT]) -> type[ArtifactT]:
    """Class decorator: a frozen, keyword-only dataclass deriving from :class:`Artifact`."""
    cls = dataclasses.dataclass(frozen=True, eq=False, kw_only=True)(cls)
    field_kinds(cls)  # validates the annotations once, at import time
    return cls


_KINDS: dict[type, dict[str, type]] = {}


def field_kinds(cls: type) -> dict[str, type]:
    """Map each field of an artifact class to ``np.ndarray`` or a scalar type, in order.

    An array field is annotated ``np.ndarray`` or a parametrised one (``FloatArray``,
    ``NDArray[np.bool_]``, ...): its kind is ``np.ndarray`` either way."""
    kinds = _KINDS.get(cls)
    if kinds is None:
        hints = typing.get_type_hints(cls)
        kinds = {}
        for f in dataclasses.fields(cls):
            kind = hints[f.name]
            if typing.get_origin(kind) is np.ndarray:
                kind = np.ndarray
            if kind is not np.ndarray and kind not in SCALAR_TYPES:
                raise TypeError(f"{cls.__name__}.{f.name}: artifact fields are arrays or scalars, not {kind}")
            kinds[f.name] = kind
        _KINDS[cls] = kinds
    return kinds


def fields_of(obj: Artifact) -> dict[str, object]:
    """The artifact's fields as a name -> value dict (no copies)."""
    return {name: getattr(obj, name) for name in field_kinds(type(obj))}


@artifact
class Trial(Artifact):
    """One run of the plant (output of the simulate stage).

    Fields (``N`` samples; ``n`` states, ``l`` inputs, ``m`` outputs):

    - ``u``: input ``u_k(0..N-1)``, shape ``(N, l)``.
    - ``x``: state ``x_k(0..N)``, shape ``(N+1, n)``.
    - ``y0``: output at ``t = 0``, ``h(x_k(0))``, shape ``(m,)`` (used by EDMD's ``C`` fit).
    - ``y``: output ``y_k(1..N)``, shape ``(N, m)``.
    - ``r``: reference ``y_r(1..N)``, shape ``(N, m)``.
    - ``e``: error ``r - y``, shape ``(N, m)``.
    - ``fx``, ``fu``: the plant's step Jacobians ``d f / d x`` and ``d f / d u`` at
      ``(x(t), u(t))``, shapes ``(N, n, n)`` and ``(N, n, l)``; ``hx``: the output
      Jacobian ``d h / d x`` at ``x(t+1)``, shape ``(N, m, n)``: the linearisation
      along this trajectory, ``O(N)`` numbers where the lifted Jacobian has ``N^2``.
    - ``jacobian_method``: ``"analytic"`` or ``"finite-difference"``.

    :attr:`jacobian` is the lifted Jacobian ``d y_k / d u_k`` they define.
    """

    trial: int
    u: FloatArray
    x: FloatArray
    y0: FloatArray
    y: FloatArray
    r: FloatArray
    e: FloatArray
    fx: FloatArray
    fu: FloatArray
    hx: FloatArray
    jacobian_method: str

    @functools.cached_property
    def jacobian(self) -> FloatArray:
        """The plant's lifted Jacobian ``d y(1..N) / d u(0..N-1)``, ``(N*m, N*l)``, read-only
        (see :func:`chain_jacobians`)."""
        J = chain_jacobians(self.fx, self.fu, self.hx)
        J.flags.writeable = False
        return J


def chain_jacobians(fx: FloatArray, fu: FloatArray, hx: FloatArray) -> FloatArray:
    """``d y(1..N) / d u(0..N-1)`` from the step and output Jacobians along a trajectory.

    Forward sensitivities ``S(t+1) = F_x(t) S(t) + [F_u(t) at block t]`` and
    ``dy(t+1)/du = H(t) S(t+1)``; block lower triangular, row block ``t`` is
    ``y(t+1)``, column block ``s`` is ``u(s)``; shape ``(N*m, N*l)``.
    """
    N, n, l = fu.shape  # noqa: E741
    m = hx.shape[1]
    jac = np.zeros((N * m, N * l))
    S = np.zeros((n, N * l))  # dx(t+1)/du(0..N-1)
    for t in range(N):
        cols = (t + 1) * l
        S[:, : t * l] = fx[t] @ S[:, : t * l]
        S[:, t * l : cols] = fu[t]
        jac[t * m : (t + 1) * m, :cols] = hx[t] @ S[:, :cols]
    return jac


@artifact
class NextInput(Artifact):
    """Output of the update stage on trial ``k``: the input ``u_{k+1}``, shape ``(N, l)``."""

    trial: int
    u: FloatArray


@artifact
class TrialEnd(Artifact):
    """Marker written after the last artifact of a trial: the trial is complete.

    ``messages`` counts the artifacts of this trial written before the marker.
    """

    trial: int
    messages: int
