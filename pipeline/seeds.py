"""Random streams: one independent child of the root ``SeedSequence`` per random thing.

A stream is named (``initial_input``, ``poilc.centers``, ...).  Its spawn key is
derived from the name alone (the first 8 bytes of its SHA-256), so adding or
removing a stream never shifts another, and no central table needs editing when a
design adds one.

The runs of a sweep are independent children of one root: run ``i`` has the
run-level spawn key ``(i,)`` (parameter ``spawn_key: [i]``), which prefixes each
of its named streams' keys, so that run's streams are
``SeedSequence(seed).spawn(...)`` descendants of child ``i`` and no two runs
share a stream.  A single run has the empty prefix.

A stream drawn afresh on every trial (the noise of ``uncertainty.*``) has one child per
trial: trial ``k`` draws from the key of its name followed by ``k``
(:meth:`Streams.child`), so trial ``k``'s draws depend on nothing but the seed, the name
and ``k``.
"""

from __future__ import annotations

import hashlib

import numpy as np


def spawn_key(name: str) -> tuple[int]:
    """The spawn key of stream ``name``: deterministic, independent of every other name."""
    return (int.from_bytes(hashlib.sha256(name.encode()).digest()[:8], "little"),)


class Streams:
    """Hands out the named streams of one root seed and remembers which were used."""

    def __init__(self, seed: int, prefix: tuple[int, ...] | list[int] = ()):
        self.seed = seed
        #: the run's own spawn key below the root (``(i,)`` for seed ``i`` of a sweep)
        self.prefix = tuple(prefix)
        self.used: dict[str, list[int]] = {}

    def __call__(self, name: str) -> np.random.Generator:
        key = self.prefix + spawn_key(name)
        self.used[name] = list(key)
        return np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=key))

    def child_key(self, name: str) -> tuple[int, ...]:
        """The key of stream ``name`` whose children are drawn per trial, recorded in :attr:`used` as
        ``name[k]`` (child ``k``'s key is it followed by ``k``)."""
        key = self.prefix + spawn_key(name)
        self.used[f"{name}[k]"] = list(key)
        return key

    def child(self, name: str, k: int) -> np.random.Generator:
        """Child ``k`` of stream ``name`` (trial ``k``'s draws), recorded as :meth:`child_key` says."""
        return np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=self.child_key(name) + (int(k),)))
