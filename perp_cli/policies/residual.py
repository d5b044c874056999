"""Residual advisors (PeRP, V-RP, TA-RP): a correction in [-b, b] m/s on the PCP's advice.

What each variant observes (design §4.3): the PCP state s and the PCP's advice for all three;
TA-RP also the true trait, PeRP the DTI latent z of the last T sim-step states.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from perp_cli.policies import trpo
from perp_cli.policies.mlp import MLPActor

if TYPE_CHECKING:
    from perp_cli.store import Artifact

#: The env's ``observe`` extras per variant, in the env's order.
OBSERVE: dict[str, tuple[str, ...]] = {
    "vrp": ("base_speed",),
    "tarp": ("base_speed", "trait"),
    "perp": ("base_speed", "latent"),
}
MODEL_FILE = trpo.MODEL_FILE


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


def load_model(artifact: Artifact):
    config = artifact.config
    return trpo.load_model(
        artifact, f"perp train-perp --delta {config.get('delta')} --variant {config.get('variant')}"
    )


def load(artifact: Artifact) -> ResidualAdvisor:
    """The residual policy of a ``residual`` artifact."""
    config = artifact.config
    return ResidualAdvisor(
        MLPActor.from_sb3(load_model(artifact)),
        bound=float(config["residual"]["residual_bound"]),
        variant=config["variant"],
        v_max=float(config["scenario"]["max_speed"]),
    )
