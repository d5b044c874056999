"""A TRPO artifact's policy rebuilt from its manifest's config and weights, never unpickled.

SB3's ``TRPO.load`` unpickles the zip's ``data`` member (cloudpickle), so a ``model.zip``
from elsewhere would run whatever code it holds, and ``custom_objects`` cannot stop a
payload under a new key. perp never reads ``data``: the weights come from the zip's ``.pth``
members through ``torch.load(weights_only=True)``, which restores tensors and plain
containers and refuses anything else, and everything else a network is (its hidden layers,
activation, observation and action) comes from the artifact's config, which the store has
already parsed with the CLI's models. Every tensor's name, shape and dtype is checked
against that architecture, so a zip that does not fit its config is one sentence, never a
wrong advice or a traceback mid-rollout. The saved files are SB3's own, unchanged.

The numpy actor (``actor``) is what perp advises with; a full SB3 model (``sb3_model``),
for a user who wants ``model.predict``, is built from the config and given the same weights
with ``set_parameters``.
"""

from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from perp_cli.errors import ArtifactError, ArtifactValueError
from perp_cli.policies.budget import decisions_per_episode
from perp_cli.policies.mlp import MLPActor
from perp_cli.policies.trpo_model import MODEL_FILE, new_model, trpo_class

if TYPE_CHECKING:
    from perp_cli.config import TRPOConfig
    from perp_cli.store import Artifact

#: The ring's state s = (v_ego/v_max, v_leader/v_max, headway/L) every policy observes
#: first (``perp_cli.sim.mdp.Observation``).
STATE_DIM = 3
#: The zip member that holds the policy's state_dict (SB3's name for it).
POLICY_MEMBER = "policy.pth"
#: What ``load_from_zip_file`` may hand back for a TRPO: the policy and its critic's Adam.
_PARAMETERS = {"policy", "policy.optimizer"}

Weights = dict[str, np.ndarray]


@dataclass(frozen=True)
class Architecture:
    """What the config says an SB3 ``MlpPolicy`` of an artifact is.

    ``observation_dim`` None means at least ``min_observation_dim`` (a PeRP's latent size is
    its DTI's, which the residual's own config does not hold). ``actions``: 18 logits for a
    PCP; one Gaussian mean for a residual (``continuous``, with its ``log_std``, its actions
    in [-``action_bound``, ``action_bound``]).
    """

    label: str
    rebuild: str
    hidden: tuple[int, ...]
    activation: str
    observation_dim: int | None
    actions: int
    continuous: bool
    min_observation_dim: int = 1
    action_bound: float | None = None

    def shapes(self, observation_dim: int) -> dict[str, tuple[int, ...]]:
        """Every tensor of the policy's state_dict and its shape (SB3's names, in order)."""
        shapes: dict[str, tuple[int, ...]] = {}
        if self.continuous:
            shapes["log_std"] = (self.actions,)
        for net in ("policy_net", "value_net"):
            width = observation_dim
            for i, size in enumerate(self.hidden):
                # Linear layers sit at 0, 2, 4 ...: the activations between them hold nothing.
                shapes[f"mlp_extractor.{net}.{2 * i}.weight"] = (size, width)
                shapes[f"mlp_extractor.{net}.{2 * i}.bias"] = (size,)
                width = size
        last = self.hidden[-1] if self.hidden else observation_dim
        shapes |= {
            "action_net.weight": (self.actions, last),
            "action_net.bias": (self.actions,),
            "value_net.weight": (1, last),
            "value_net.bias": (1,),
        }
        return shapes


def _model_path(artifact: Artifact):
    # Artifact.file refuses a name the manifest does not list, or a link out of the artifact.
    return artifact.file(MODEL_FILE)


def _unreadable(architecture: Architecture, why: str) -> ArtifactError:
    return ArtifactError(
        f"{architecture.label}: {MODEL_FILE} {why}: rebuild it with "
        f"`{architecture.rebuild} --force`."
    )


def read_weights(artifact: Artifact, architecture: Architecture) -> Weights:
    """The policy's tensors as float32 numpy arrays, from ``policy.pth`` alone (``data`` is
    never opened), checked against ``architecture``."""
    import torch

    path = _model_path(artifact)
    try:
        with zipfile.ZipFile(path) as archive:
            raw = archive.read(POLICY_MEMBER)
        state = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except KeyError:
        raise _unreadable(architecture, f"has no {POLICY_MEMBER}") from None
    except Exception as exc:  # zipfile, torch's refusal of a non-tensor, EOF, ...
        raise _unreadable(architecture, f"cannot be read ({type(exc).__name__})") from None
    return check(state, architecture)


def check(state: Any, architecture: Architecture) -> Weights:
    """``state`` (a state_dict) as numpy arrays if it is exactly the architecture's tensors;
    else one sentence saying the first that is not."""
    import torch

    if not isinstance(state, dict) or not all(
        isinstance(name, str) and isinstance(value, torch.Tensor) for name, value in state.items()
    ):
        raise _unreadable(architecture, "does not hold a state_dict of tensors")
    first = state.get("mlp_extractor.policy_net.0.weight", state.get("action_net.weight"))
    observed = architecture.observation_dim
    if observed is None:
        observed = int(first.shape[-1]) if first is not None and first.dim() == 2 else 0
    expected = architecture.shapes(observed)

    def mismatch(what: str) -> ArtifactValueError:
        return ArtifactValueError(
            f"{architecture.label}: the weights in its {MODEL_FILE} do not fit its config "
            f"({what}; net_arch {list(architecture.hidden)}, {observed}-d observation, "
            f"{architecture.actions} action output(s)): rebuild it with "
            f"`{architecture.rebuild} --force`, or get the store again."
        )

    if observed < architecture.min_observation_dim:
        raise mismatch(f"an observation of {observed} values, fewer than the variant observes")
    missing = [name for name in expected if name not in state]
    extra = [name for name in state if name not in expected]
    if missing:
        raise mismatch(f"no tensor {missing[0]}")
    if extra:
        raise mismatch(f"an extra tensor {extra[0]}")
    weights = {}
    for name, shape in expected.items():
        tensor = state[name]
        if tuple(tensor.shape) != shape:
            raise mismatch(f"{name} is {tuple(tensor.shape)}, the config needs {shape}")
        if tensor.dtype != torch.float32:
            raise mismatch(f"{name} is {tensor.dtype}, SB3 saves float32")
        weights[name] = tensor.detach().numpy().copy()
    return weights


def actor(weights: Weights, architecture: Architecture) -> MLPActor:
    """The numpy actor: mlp_extractor.policy_net's Linear layers, then action_net (what
    ``MLPActor.from_sb3`` copies out of a loaded model, tensor for tensor)."""
    layers = [
        (
            weights[f"mlp_extractor.policy_net.{2 * i}.weight"],
            weights[f"mlp_extractor.policy_net.{2 * i}.bias"],
        )
        for i in range(len(architecture.hidden))
    ]
    layers.append((weights["action_net.weight"], weights["action_net.bias"]))
    return MLPActor(layers, architecture.activation)


def observation_dim(weights: Weights, architecture: Architecture) -> int:
    """The size of the observation the checked ``weights`` take."""
    first = "mlp_extractor.policy_net.0.weight" if architecture.hidden else "action_net.weight"
    return int(weights[first].shape[1])


def sb3_model(artifact: Artifact, architecture: Architecture, settings: TRPOConfig, delta: int):
    """An sb3-contrib TRPO with the artifact's weights and its critic's optimizer state,
    built from the config (``TRPO.load`` would unpickle ``data``). It has no simulator: it
    predicts (``model.predict``), and training goes through ``trpo.train_trpo``."""
    import gymnasium
    from gymnasium import spaces
    from stable_baselines3.common.save_util import load_from_zip_file
    from stable_baselines3.common.vec_env import DummyVecEnv

    path = _model_path(artifact)
    try:
        _, params, _ = load_from_zip_file(path, load_data=False, device="cpu")
    except Exception as exc:  # zipfile, torch's refusal of a non-tensor, EOF, ...
        raise _unreadable(architecture, f"cannot be read ({type(exc).__name__})") from None
    # Only these: set_parameters looks every name up as an attribute of the model.
    if set(params) != _PARAMETERS:
        raise _unreadable(architecture, f"holds {sorted(params)}, not {sorted(_PARAMETERS)}")
    observed = observation_dim(check(params["policy"], architecture), architecture)
    # The env's own bounds do not matter to predict, which checks the observation's shape.
    observation = spaces.Box(-np.inf, np.inf, (observed,), dtype=np.float32)
    if architecture.continuous:
        bound = architecture.action_bound
        action = spaces.Box(-bound, bound, (architecture.actions,), dtype=np.float32)
    else:
        action = spaces.Discrete(architecture.actions)

    class SpacesOnly(gymnasium.Env):
        """Only its spaces: enough to build an SB3 model around, nothing to simulate."""

        observation_space, action_space = observation, action

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            return np.zeros(observation.shape, np.float32), {}

        def step(self, action):
            raise NotImplementedError("a policy loaded from an artifact predicts; it has no env")

    venv = DummyVecEnv([SpacesOnly])
    n_steps = decisions_per_episode(settings.horizon, delta)
    model = new_model(trpo_class(settings), venv, settings, n_steps)
    try:
        model.set_parameters(params, exact_match=True, device="cpu")
    except (RuntimeError, ValueError) as exc:  # an optimizer state that is not this one's
        raise _unreadable(architecture, f"does not fit its policy ({type(exc).__name__})") from None
    return model
