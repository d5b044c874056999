"""The piecewise-constant policy (PCP) as a frozen advisor: state s → one of 18 speeds.

Loaded from a ``pcp`` artifact's SB3 zip; the actor runs in numpy (``MLPActor``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from perp_cli.policies import trpo
from perp_cli.policies.mlp import MLPActor

if TYPE_CHECKING:
    from perp_cli.store import Artifact

N_SPEEDS = 18
MAX_ADVICE = 35.0
#: The PCP's action i advises speed i·35/17 m/s (SPEC §4).
PCP_SPEEDS = np.arange(N_SPEEDS, dtype=np.float64) * MAX_ADVICE / (N_SPEEDS - 1)
MODEL_FILE = trpo.MODEL_FILE


class PCPAdvisor:
    """``advisor(s) -> advised speed``. Deterministic argmax unless ``sample=True``."""

    def __init__(self, actor: MLPActor, sample: bool = False, seed: int | None = None) -> None:
        self.actor = actor
        self.sample = sample
        self._rng = np.random.default_rng(seed)

    def action(self, state: np.ndarray) -> int:
        logits = self.actor(state)
        if not self.sample:
            return int(np.argmax(logits))
        p = np.exp(logits - logits.max())
        return int(self._rng.choice(len(p), p=p / p.sum()))

    def __call__(self, state: np.ndarray) -> float:
        return float(PCP_SPEEDS[self.action(state)])


def advisor_from_model(model, sample: bool = False, seed: int | None = None) -> PCPAdvisor:
    return PCPAdvisor(MLPActor.from_sb3(model), sample=sample, seed=seed)


def load_model(artifact: Artifact):
    """The artifact's SB3 TRPO model; an unreadable zip is an error naming the file."""
    return trpo.load_model(artifact, f"perp train-pcp --delta {artifact.config.get('delta')}")


def load(artifact: Artifact, sample: bool = False, seed: int | None = None) -> PCPAdvisor:
    """The frozen PCP of a ``pcp`` artifact, what collect, train-perp and eval advise with."""
    return advisor_from_model(load_model(artifact), sample=sample, seed=seed)
