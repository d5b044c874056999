"""One root seed, expanded deterministically into every generator a stage needs.

One number then reproduces a whole run, and it is the one thing an artifact's id needs to
know about randomness.

``derive_seed(root, "pcp", 20, "trial", 1)`` is a stable function of its arguments, so a
stage's seeds never depend on the order in which other stages ran.
"""

from __future__ import annotations

import hashlib

import numpy as np


def derive_seed(root: int, *labels: object) -> int:
    """A 31-bit seed (SUMO's ``--seed`` is a signed int) for the stream named by ``labels``."""
    key = hashlib.sha256("/".join(str(label) for label in labels).encode()).digest()
    spawn_key = tuple(int.from_bytes(key[i : i + 4], "little") for i in range(0, 16, 4))
    sequence = np.random.SeedSequence(entropy=root, spawn_key=spawn_key)
    return int(sequence.generate_state(1, dtype=np.uint32)[0] >> 1)


def episode_seeds(root: int, purpose: str, count: int) -> list[int]:
    """The episode seeds of ``count`` rollouts: the same list for every policy evaluated
    under one purpose, which is what makes comparisons paired (common random numbers)."""
    return [derive_seed(root, purpose, "episode", i) for i in range(count)]
