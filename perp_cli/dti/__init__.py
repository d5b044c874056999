"""Driver trait inference (design §5): what PeRP calls to turn recent ego states into a trait z.

``load(artifact)`` gives a ``TraitEncoder``: a window of the last T sim-step states
``(v_ego/35, v_leader/35, headway/circumference)`` in, ``z = mu`` out (deterministic, as
design §5.3 asks; the reference code's sampled z is not copied). ``save_model`` writes the
two files a ``dti`` artifact holds: ``model.pt`` (a torch state_dict) and ``model.json``
(the network's shape).

Importing this package stays cheap: torch is imported only when a model is built, so
the CLI can import it at start-up. The dataset (``windows``), the network (``vae``) and
its training (``training``) are submodules imported on demand.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from perp_cli.errors import ArtifactError

if TYPE_CHECKING:
    from perp_cli.dti.training import TrainResult
    from perp_cli.dti.vae import TraitVAE

__all__ = ["MODEL_CONFIG_FILE", "MODEL_FILE", "TraitEncoder", "load", "save_model"]

MODEL_FILE = "model.pt"
MODEL_CONFIG_FILE = "model.json"
_CONFIG_KEYS = ("input_dim", "hidden_size", "latent_dim", "window")


class _Artifact(Protocol):
    """What ``load`` needs from a store artifact."""

    id: str

    def file(self, name: str) -> Path: ...


class TraitEncoder:
    """The VAE's encoder as a function ``window (T, 3) → z (latent_dim,)`` with ``z = mu``.

    Picklable, so it can travel to SB3 ``SubprocVecEnv`` workers: it pickles its weights
    as numpy arrays and rebuilds the torch module on first use in the new process.
    """

    def __init__(
        self,
        state_dict: dict[str, Any],
        model_config: dict[str, int],
        artifact_id: str | None = None,
    ) -> None:
        self.model_config = {key: int(model_config[key]) for key in _CONFIG_KEYS}
        self.artifact_id = artifact_id
        # numpy, not tensors: pickles without torch's shared-memory file descriptors.
        self._weights = {
            name: np.array(value.detach().cpu().numpy() if hasattr(value, "detach") else value)
            for name, value in state_dict.items()
        }
        self._model: TraitVAE | None = None

    @property
    def window(self) -> int:
        return self.model_config["window"]

    @property
    def latent_dim(self) -> int:
        return self.model_config["latent_dim"]

    def __call__(self, window: np.ndarray) -> np.ndarray:
        """``z = mu`` (latent_dim,) float32 of one window of T states."""
        import torch

        x = np.ascontiguousarray(window, dtype=np.float32)
        expected = (self.model_config["window"], self.model_config["input_dim"])
        if x.shape != expected:
            raise ValueError(f"the trait encoder takes a {expected} window, got {x.shape}")
        model = self._model if self._model is not None else self._build()
        with torch.inference_mode():
            mu, _ = model.encode(torch.from_numpy(x).unsqueeze(0))
        return mu[0].numpy().copy()

    def encode_batch(self, x: np.ndarray) -> np.ndarray:
        """``z = mu`` (n, latent_dim) float32 of ``x`` (n, T, 3)."""
        from perp_cli.dti.training import encode_mu

        x = np.ascontiguousarray(x, dtype=np.float32)
        expected = (self.model_config["window"], self.model_config["input_dim"])
        if x.ndim != 3 or x.shape[1:] != expected:
            raise ValueError(f"the trait encoder takes (n, *{expected}) windows, got {x.shape}")
        model = self._model if self._model is not None else self._build()
        return encode_mu(model, x)

    def _build(self) -> TraitVAE:
        import torch

        from perp_cli.dti.vae import TraitVAE

        model = TraitVAE(**self.model_config)
        state = {name: torch.from_numpy(value.copy()) for name, value in self._weights.items()}
        try:
            model.load_state_dict(state)
        except RuntimeError:
            where = f"dti artifact {self.artifact_id}" if self.artifact_id else "the trait encoder"
            raise ArtifactError(
                f"{where}: the weights in {MODEL_FILE} do not fit the network described by "
                f"{MODEL_CONFIG_FILE}: rebuild it with `perp train-dti --force`."
            ) from None
        model.eval()
        # The encoder runs one 20-step window per decision inside the simulator loop: extra
        # intra-op threads only add wake-up latency, and beside a busy SUMO on every core
        # they made each call ~100x slower (measured in the paper run).
        torch.set_num_threads(1)
        self._model = model
        return model

    def __getstate__(self) -> dict[str, Any]:
        return {
            "model_config": self.model_config,
            "artifact_id": self.artifact_id,
            "weights": self._weights,
        }

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.model_config = state["model_config"]
        self.artifact_id = state["artifact_id"]
        self._weights = state["weights"]
        self._model = None


def load(artifact: _Artifact) -> TraitEncoder:
    """The trait encoder stored in a ``dti`` artifact; any unreadable file is an ArtifactError."""
    import torch

    rebuild = "rebuild it with `perp train-dti --force`"
    config_path = artifact.file(MODEL_CONFIG_FILE)
    try:
        config = json.loads(Path(config_path).read_text(encoding="utf-8"))
        model_config = {key: int(config[key]) for key in _CONFIG_KEYS}
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError):
        raise ArtifactError(
            f"dti artifact {artifact.id}: {MODEL_CONFIG_FILE} is not a JSON object with integer "
            f"{', '.join(_CONFIG_KEYS)}: {rebuild}."
        ) from None

    model_path = artifact.file(MODEL_FILE)
    try:
        state_dict = torch.load(Path(model_path), map_location="cpu", weights_only=True)
    except Exception:
        # torch.load raises anything from RuntimeError to UnpicklingError or EOFError for a
        # damaged file; whichever it is, the user's remedy is the same.
        raise ArtifactError(
            f"dti artifact {artifact.id}: torch cannot load {MODEL_FILE} (corrupted or not a "
            f"state_dict): {rebuild}."
        ) from None
    if not isinstance(state_dict, dict):
        raise ArtifactError(
            f"dti artifact {artifact.id}: {MODEL_FILE} holds a {type(state_dict).__name__}, "
            f"not a state_dict: {rebuild}."
        )
    encoder = TraitEncoder(state_dict, model_config, artifact_id=artifact.id)
    encoder._build()  # a mismatch between the two files surfaces here, not mid-rollout
    return encoder


def save_model(result: TrainResult, directory: Path) -> list[Path]:
    """Write ``model.pt`` and ``model.json`` of a training result into ``directory``."""
    import torch

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    model_path = directory / MODEL_FILE
    config_path = directory / MODEL_CONFIG_FILE
    torch.save(
        {name: value.detach().cpu() for name, value in result.state_dict.items()}, model_path
    )
    config = {key: int(result.model_config[key]) for key in _CONFIG_KEYS}
    config_path.write_text(json.dumps(config, sort_keys=True, indent=2) + "\n", encoding="utf-8")
    return [model_path, config_path]
