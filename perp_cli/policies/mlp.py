"""An SB3 actor copied into numpy: the frozen policies' forward pass at microsecond cost.

SB3's ``model.predict`` costs a torch call and input checks per decision; the advisors call
their actor once per decision inside the simulator loop, and must pickle cheaply into
worker processes. Tests check equality with ``model.predict(deterministic=True)``.
"""

from __future__ import annotations

import numpy as np


class MLPActor:
    """``actor(obs) -> logits`` (discrete) or the Gaussian mean (continuous)."""

    def __init__(self, layers: list[tuple[np.ndarray, np.ndarray]], activation: str) -> None:
        self.layers = layers
        self.activation = activation

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32)
        for weight, bias in self.layers[:-1]:
            x = x @ weight.T + bias
            x = np.tanh(x) if self.activation == "tanh" else np.maximum(x, 0.0)
        weight, bias = self.layers[-1]
        return x @ weight.T + bias

    @classmethod
    def from_sb3(cls, model) -> MLPActor:
        """The actor of an SB3 ``ActorCriticPolicy``: mlp_extractor.policy_net + action_net."""
        import torch

        policy = model.policy
        linears = [m for m in policy.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
        linears.append(policy.action_net)
        layers = [
            (lin.weight.detach().cpu().numpy().copy(), lin.bias.detach().cpu().numpy().copy())
            for lin in linears
        ]
        activation = "tanh" if isinstance(policy.activation_fn(), torch.nn.Tanh) else "relu"
        return cls(layers, activation)
