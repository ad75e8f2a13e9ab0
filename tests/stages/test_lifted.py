"""The lifted model G u + d against a step-by-step rollout (eqs. 28-30)."""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stages.design import free_response, markov_blocks, rollout, toeplitz
from stages.errors import ShapeError


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 5),
    l=st.integers(1, 3),
    m=st.integers(1, 3),
    N=st.integers(1, 25),
)
def test_lifted_model_equals_rollout(seed, n, l, m, N):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    A *= 0.95 / max(1e-9, max(abs(np.linalg.eigvals(A))))
    B, C = rng.normal(size=(n, l)), rng.normal(size=(m, n))
    z0, u = rng.normal(size=n), rng.normal(size=(N, l))
    G = toeplitz(markov_blocks(A, B, C, N))
    d = free_response(A, C, z0, N)
    assert G.shape == (N * m, N * l) and d.shape == (N * m,)
    np.testing.assert_allclose(G @ u.reshape(-1) + d, rollout(A, B, C, z0, u).reshape(-1), rtol=1e-10, atol=1e-10)


def test_G_is_block_lower_triangular_toeplitz(rng):
    markov = rng.normal(size=(4, 2, 3))
    G = toeplitz(markov).reshape(4, 2, 4, 3)
    for t in range(4):
        for s in range(4):
            expected = markov[t - s] if t >= s else np.zeros((2, 3))
            np.testing.assert_array_equal(G[t, :, s, :], expected)


def test_overflow_of_an_unstable_model_is_silent():
    """A = 1e200: the blocks and the free response overflow to inf without a warning (the design judges them)."""
    A, B, C = np.array([[1e200]]), np.array([[1.0]]), np.array([[1.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        markov = markov_blocks(A, B, C, 3)
        d = free_response(A, C, np.array([1.0]), 3)
    assert markov.ravel().tolist() == [1.0, 1e200, np.inf]
    assert d.tolist() == [1e200, np.inf, np.inf]


def test_integer_models_are_computed_in_floating_point():
    """A = 2, z0 = 1 as integers: 2^70 is not wrapped around int64 in the free response or the rollout."""
    A, B, C = np.array([[2]]), np.array([[0]]), np.array([[1]])
    powers = 2.0 ** np.arange(1, 71)
    np.testing.assert_array_equal(free_response(A, C, np.array([1]), 70), powers)
    np.testing.assert_array_equal(free_response(A, C, [1], 70), powers)
    np.testing.assert_array_equal(rollout(A, B, C, np.array([1]), np.zeros((70, 1), dtype=int))[:, 0], powers)


# shape checks: each wrong shape raises ShapeError (a ValueError) naming the argument


def _model():
    # n = 3 states, l = 2 inputs, m = 1 output, N = 4 samples
    return {"A": np.eye(3), "B": np.ones((3, 2)), "C": np.ones((1, 3)), "z0": np.ones(3), "u": np.ones((4, 2))}


BAD = [
    ("A", np.ones((3, 2)), "(n, n)"),
    ("A", np.ones((2, 3)), "(n, n)"),
    ("A", np.ones(3), "(n, n)"),
    ("B", np.ones((2, 2)), "(3, l)"),
    ("B", np.ones(3), "(3, l)"),
    ("C", np.ones((1, 2)), "(m, 3)"),
    ("C", np.ones(3), "(m, 3)"),
    ("z0", np.ones(2), "(3,)"),
    ("z0", np.ones((3, 1)), "(3,)"),
    ("u", np.ones((4, 3)), "(N, 2)"),
    ("u", np.ones(4), "(N, 2)"),
]
CALLS = {
    "markov_blocks": (lambda a: markov_blocks(a["A"], a["B"], a["C"], 4), {"A", "B", "C"}),
    "free_response": (lambda a: free_response(a["A"], a["C"], a["z0"], 4), {"A", "C", "z0"}),
    "rollout": (lambda a: rollout(a["A"], a["B"], a["C"], a["z0"], a["u"]), {"A", "B", "C", "z0", "u"}),
}


@pytest.mark.parametrize(
    "function, name, value, expected",
    [(function, *bad) for function, (_, uses) in CALLS.items() for bad in BAD if bad[0] in uses],
)
def test_raise_on_a_wrong_shape_naming_the_argument(function, name, value, expected):
    call, _ = CALLS[function]
    call(_model())  # the good ones fit
    message = "^" + re.escape(f"{name}: expected shape {expected}, found {np.shape(value)}") + "$"
    with pytest.raises(ShapeError, match=message) as info:
        call(_model() | {name: value})
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize("markov", [np.ones((4, 2)), np.ones((4, 1, 2, 1))])
def test_toeplitz_raises_on_non_3d_markov_blocks(markov):
    message = "^" + re.escape(f"markov: expected shape (N, m, l), found {markov.shape}") + "$"
    with pytest.raises(ShapeError, match=message):
        toeplitz(markov)
