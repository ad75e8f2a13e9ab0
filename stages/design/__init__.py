"""Design stage: from a model to a learning gain.

``lifted`` builds the lifted model ``G_k``, ``d_k`` (eqs. 28-30); ``riccati`` solves
the discounted Riccati equation (39) for ``P_k`` and ``L_k`` by either solver.
"""

from stages.design.lifted import free_response, markov_blocks, rollout, toeplitz
from stages.design.riccati import SOLVERS, RiccatiSolution, is_diagonal, residual, solve, solve_exact, solve_iteration

__all__ = [
    "SOLVERS",
    "RiccatiSolution",
    "free_response",
    "is_diagonal",
    "markov_blocks",
    "residual",
    "rollout",
    "solve",
    "solve_exact",
    "solve_iteration",
    "toeplitz",
]
