"""Residual advisors (PeRP, V-RP, TA-RP): a correction in [-b, b] m/s on the PCP's advice.

What each variant observes (design §4.3): the PCP state s and the PCP's advice for all three;
TA-RP also the true trait, PeRP the DTI latent z of the last T sim-step states.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from perp_cli.policies import trpo_model, weights
from perp_cli.policies.mlp import MLPActor

if TYPE_CHECKING:
    from perp_cli.store import Artifact

#: The env's ``observe`` extras per variant, in the env's order.
OBSERVE: dict[str, tuple[str, ...]] = {
    "vrp": ("base_speed",),
    "tarp": ("base_speed", "trait"),
    "perp": ("base_speed", "latent"),
}
MODEL_FILE = trpo_model.MODEL_FILE
#: Observation values each extra adds after the 3-d state (a latent adds its DTI's size).
_EXTRA_SIZES = {"base_speed": 1, "trait": 1}


class ResidualAdvisor:
    """``advisor.residual(obs)`` is the deterministic residual (the Gaussian mean, clipped);
    ``advisor(obs, info)`` the advised speed clip(a_PCP + residual, 0, v_max)."""

    def __init__(self, actor: MLPActor, bound: float, variant: str, v_max: float) -> None:
        self.actor = actor
        self.bound = bound
        self.variant = variant
        self.v_max = v_max

    def residual(self, obs: np.ndarray) -> float:
        return float(np.clip(self.actor(obs)[0], -self.bound, self.bound))

    def __call__(self, obs: np.ndarray, info: dict[str, Any] | None = None) -> float:
        # The env puts a_PCP/v_max right after the 3-d state for every variant.
        base = float(obs[3]) * self.v_max
        return float(np.clip(base + self.residual(obs), 0.0, self.v_max))


def architecture(artifact: Artifact, latent_dim: int | None = None) -> weights.Architecture:
    """What the artifact's config says its network is: the state and its variant's extras
    in, one residual out. A PeRP's latent is its DTI's size: ``latent_dim`` if known."""
    config = artifact.settings
    extras = OBSERVE[config.variant]
    fixed = weights.STATE_DIM + sum(_EXTRA_SIZES.get(extra, 0) for extra in extras)
    observed: int | None = fixed
    if "latent" in extras:
        observed = fixed + latent_dim if latent_dim is not None else None
    return weights.Architecture(
        label=f"residual artifact {artifact.id}",
        rebuild=f"perp train-perp --delta {config.delta} --variant {config.variant}",
        hidden=config.residual.net_arch,
        activation=config.residual.activation,
        observation_dim=observed,
        actions=1,
        continuous=True,
        min_observation_dim=fixed + ("latent" in extras),
        action_bound=config.residual.residual_bound,
    )


def load_model(artifact: Artifact):
    """The artifact's policy as an sb3-contrib TRPO (for ``model.predict``), built from its
    config and given its weights; nothing of the zip is unpickled."""
    config = artifact.settings
    return weights.sb3_model(artifact, architecture(artifact), config.residual, config.delta)


def load(artifact: Artifact, latent_dim: int | None = None) -> ResidualAdvisor:
    """The residual policy of a ``residual`` artifact (``latent_dim``: its DTI's, to check a
    PeRP's first layer against; the rest is checked against the artifact's config)."""
    config = artifact.settings
    shape = architecture(artifact, latent_dim)
    return ResidualAdvisor(
        weights.actor(weights.read_weights(artifact, shape), shape),
        bound=config.residual.residual_bound,
        variant=config.variant,
        v_max=config.scenario.max_speed,
    )
