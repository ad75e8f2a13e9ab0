"""Lifting bases ``psi(x)`` for EDMD (paper eqs. 6-9).

``psi(x) = [x; basis(x); 1]``: the state itself when ``include_state``, then the
basis functions, then a constant observable when ``constant``.  Bases:

- ``tps``: thin-plate splines ``||x - c_i||^2 log ||x - c_i||`` (eq. 9), 0 at ``x = c_i``;
- ``gaussian``: ``exp(-||x - c_i||^2 / (2 sigma^2))`` (eq. 8);
- ``polynomial``: monomials of degree 2..``degree`` (degree 1 too when the state is
  not included) (eq. 7);
- ``state``: no basis functions (identity lifting: exact for linear plants).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from stages._types import FloatArray
from stages.errors import ParameterError, ShapeError

BASES = ("tps", "gaussian", "polynomial", "state")


@dataclass(frozen=True)
class Lifting:
    """A lifting ``psi: R^n -> R^{N_psi}``.  ``centers``: ``(n_centers, n)`` (radial bases)."""

    basis: str
    n: int
    centers: FloatArray
    sigma: float = 1.0
    degree: int = 2
    include_state: bool = True
    constant: bool = False

    def __post_init__(self) -> None:
        if self.basis not in BASES:
            raise ParameterError("basis", repr(self.basis), f"one of {BASES}")
        if self.basis in ("tps", "gaussian") and (self.centers.ndim != 2 or self.centers.shape[1] != self.n):
            raise ShapeError("centers", f"(n_centers, {self.n})", self.centers.shape)

    @property
    def size(self) -> int:
        """``N_psi``, the dimension of the lifted state."""
        size: int = self(np.zeros((1, self.n))).shape[1]
        return size

    def __call__(self, X: FloatArray) -> FloatArray:
        """Lift the rows of ``X`` (shape ``(T, n)``); returns ``(T, N_psi)``."""
        X = np.atleast_2d(X)
        parts = [X] if self.include_state else []
        if self.basis in ("tps", "gaussian"):
            r2 = np.sum((X[:, None, :] - self.centers[None, :, :]) ** 2, axis=2)
            if self.basis == "tps":
                with np.errstate(divide="ignore", invalid="ignore"):
                    parts.append(np.where(r2 > 0, 0.5 * r2 * np.log(r2), 0.0))
            else:
                parts.append(np.exp(-r2 / (2 * self.sigma**2)))
        elif self.basis == "polynomial":
            first = 2 if self.include_state else 1
            for degree in range(first, self.degree + 1):
                for idx in itertools.combinations_with_replacement(range(self.n), degree):
                    parts.append(np.prod(X[:, idx], axis=1, keepdims=True))
        if self.constant:
            parts.append(np.ones((X.shape[0], 1)))
        if not parts:
            raise ParameterError("lifting", "an empty lifting", "the state, a basis or a constant")
        return np.hstack(parts)
