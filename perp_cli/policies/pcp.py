"""The piecewise-constant policy (PCP) as a frozen advisor: state s → one of its levels'
speeds (the paper's 18 over [0, 35] m/s; ``pcp.levels`` and ``pcp.speed_range``).

Loaded from a ``pcp`` artifact: perp's own (an SB3 zip whose weights are read without
unpickling and checked against the artifact's config, ``perp_cli.policies.weights``; the
actor runs in numpy, ``MLPActor``) or the authors' imported release
(``perp_cli.policies.authors``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from perp_cli.names import PCP_LEVELS, pcp_speed
from perp_cli.policies import trpo_model, weights
from perp_cli.policies.mlp import MLPActor

if TYPE_CHECKING:
    from perp_cli.config import ScenarioConfig
    from perp_cli.store import Artifact

MODEL_FILE = trpo_model.MODEL_FILE


class PCPAdvisor:
    """``advisor(s) -> advised speed``. Deterministic argmax unless ``sample=True``."""

    def __init__(
        self,
        actor: MLPActor,
        v_max: float,
        sample: bool = False,
        seed: int | None = None,
        levels: int = PCP_LEVELS,
        speed_range: tuple[float, float] | None = None,
    ) -> None:
        self.actor = actor
        self.v_max = float(v_max)
        self.sample = sample
        self.levels = levels
        self.speed_range = speed_range
        self._rng = np.random.default_rng(seed)

    def reseed(self, seed: int) -> None:
        """Restart the sampling stream: evaluation does so per rollout, so that a sampled
        policy's advice depends on the rollout's seed, never on which process ran it."""
        self._rng = np.random.default_rng(seed)

    def action(self, state: np.ndarray) -> int:
        logits = self.actor(state)
        if not self.sample:
            return int(np.argmax(logits))
        p = np.exp(logits - logits.max())
        return int(self._rng.choice(len(p), p=p / p.sum()))

    def __call__(self, state: np.ndarray) -> float:
        return min(pcp_speed(self.action(state), self.v_max, *self._levels()), self.v_max)

    def _levels(self) -> tuple[int, float, float]:
        low, high = self.speed_range or (0.0, self.v_max)
        return self.levels, low, high

    @property
    def env_kwargs(self) -> dict:
        """The env's settings for this PCP's levels (a RingEnv with ``action="pcp"``)."""
        return {"pcp_levels": self.levels, "pcp_speed_range": self.speed_range}


def speeds(
    v_max: float, levels: int = PCP_LEVELS, speed_range: tuple[float, float] | None = None
) -> np.ndarray:
    """Every speed a PCP can advise, level by level."""
    low, high = speed_range or (0.0, v_max)
    return np.array([pcp_speed(i, v_max, levels, low, high) for i in range(levels)])


def advisor_from_model(
    model,
    v_max: float,
    sample: bool = False,
    seed: int | None = None,
    levels: int = PCP_LEVELS,
    speed_range: tuple[float, float] | None = None,
) -> PCPAdvisor:
    actor = MLPActor.from_sb3(model)
    return PCPAdvisor(actor, v_max, sample, seed, levels, speed_range)


def architecture(artifact: Artifact) -> weights.Architecture:
    """What the artifact's config says its network is: the 3-d state in, 18 logits out."""
    config = artifact.settings
    return weights.Architecture(
        label=f"pcp artifact {artifact.id}",
        rebuild=f"perp train-pcp --delta {config.delta}",
        hidden=config.pcp.net_arch,
        activation=config.pcp.activation,
        observation_dim=weights.STATE_DIM,
        actions=config.pcp.levels,
        continuous=False,
    )


def load_model(artifact: Artifact):
    """The artifact's policy as an sb3-contrib TRPO (for ``model.predict``), built from its
    config and given its weights; nothing of the zip is unpickled."""
    config = artifact.settings
    return weights.sb3_model(artifact, architecture(artifact), config.pcp, config.delta)


def load(
    artifact: Artifact,
    sample: bool = False,
    seed: int | None = None,
    scenario: ScenarioConfig | None = None,
):
    """The frozen PCP of a ``pcp`` artifact, what collect, train-perp and eval advise with,
    on ``scenario``'s ring (default: the one it was trained on)."""
    from perp_cli.config import ScenarioConfig

    if scenario is None:
        trained_on = artifact.config.get("scenario")
        scenario = ScenarioConfig.model_validate(trained_on) if trained_on else ScenarioConfig()
    if artifact.config.get("source") == "authors":
        from perp_cli.policies import authors

        return authors.load(artifact, scenario, seed=seed)
    shape = architecture(artifact)
    actor = weights.actor(weights.read_weights(artifact, shape), shape)
    pcp = artifact.settings.pcp
    return PCPAdvisor(actor, scenario.max_speed, sample, seed, pcp.levels, pcp.speed_range)
