"""The lifted model G u + d against a step-by-step rollout (eqs. 28-30)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from stages.design import free_response, markov_blocks, rollout, toeplitz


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
