"""The SB3 model every TRPO artifact is: which class trains it, how it is built from the
config, and how it is saved so that the same weights always give the same ``model.zip``
bytes (artifact ids and ``perp artifacts reproduce`` compare those bytes).

Torch and SB3 are imported inside the functions, so that importing this module (as the
policies that only read weights do) costs nothing.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from perp_cli.config import TRPOConfig

#: Every TRPO artifact keeps its SB3 checkpoint under this name.
MODEL_FILE = "model.zip"


def trpo_class(settings: TRPOConfig):
    """The class that trains it: sb3-contrib's TRPO, perp's computation of its update
    (``update = "fast"``), or Stable-Baselines3's PPO (``algorithm = "ppo"``)."""
    if settings.algorithm == "ppo":
        from stable_baselines3 import PPO

        return PPO
    if settings.update == "fast":
        from perp_cli.fast_trpo import FastTRPO

        return FastTRPO
    from sb3_contrib import TRPO

    return TRPO


def new_model(
    trpo, venv, settings: TRPOConfig, n_steps: int, tensorboard_dir: Path | None = None,
    seed: int | None = None,
):  # fmt: skip
    """A fresh model of class ``trpo`` on ``venv`` with ``settings``: what a training starts
    from, what a resumed one is rebuilt as, and what an artifact's weights are set into."""
    import torch

    activation_fn = torch.nn.Tanh if settings.activation == "tanh" else torch.nn.ReLU
    if settings.algorithm == "ppo":
        # No KL stop: PPO's clip is its trust region, as SB3's defaults have it.
        algorithm = {"n_epochs": settings.n_epochs, "clip_range": settings.clip_range,
                     "ent_coef": settings.ent_coef}  # fmt: skip
    else:
        algorithm = {"target_kl": settings.target_kl}
    with warnings.catch_warnings():
        # SB3 warns when the minibatch (128) does not divide the rollout; the last minibatch
        # is then smaller, which is what the paper's setup did too.
        warnings.filterwarnings("ignore", message="You have specified a mini-batch size")
        return trpo(
            "MlpPolicy",
            venv,
            learning_rate=settings.learning_rate,
            n_steps=n_steps,
            batch_size=min(128, n_steps * venv.num_envs),
            gamma=settings.gamma,
            policy_kwargs={"net_arch": list(settings.net_arch), "activation_fn": activation_fn},
            tensorboard_log=str(tensorboard_dir) if tensorboard_dir is not None else None,
            seed=seed,
            device="cpu",
            verbose=0,
            **algorithm,
        )


#: What SB3 would save that says when or where a model was trained, not what it is.
_UNSTABLE = ("start_time", "tensorboard_log", "ep_info_buffer", "ep_success_buffer")
#: The timestamp of every member of a saved zip (zip's epoch).
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)
#: A memory address in a repr (`<function f at 0x7f…>`): never in a base64 pickle.
_ADDRESS = re.compile(rb" at 0x[0-9a-f]+")
#: What ``copyreg`` caches on a class the first time an instance of it is pickled or deep-
#: copied in a process (``__slotnames__``): in the listing only after such a copy, so the
#: same training saved by a fresh ``perp train-pcp`` and inside a longer process (``perp
#: tune``'s trials, a test session, a notebook) differed. Either place in the listing.
_SLOTNAMES = re.compile(rb',\n *"__slotnames__": \[[^\]]*\]|\n *"__slotnames__": \[[^\]]*\],')


def save_model(model, path: Path) -> None:
    """``model.save(path)``, byte for byte the same for the same weights: SB3 stamps the
    wall-clock start time, the staging directory's TensorBoard path, the episodes' times
    and every zip member's mtime into its zip, so two identical trainings differed; and
    beside each pickled class (the policy's, the rollout buffer's) it writes a readable
    listing of the class whose functions carry their memory address (``<function
    ActorCriticPolicy.forward at 0x7f…>``), which differs from process to process. SB3's
    ``load`` reads the pickle alone, so the addresses are dropped from the listing, and the
    ``__slotnames__`` an earlier copy leaves on a class (``_SLOTNAMES``); perp itself reads
    neither: only the weights, ``perp_cli.policies.weights``."""
    import zipfile

    model.save(path, exclude=list(_UNSTABLE))
    with zipfile.ZipFile(path) as source:
        members = [(info, source.read(info.filename)) for info in source.infolist()]
    with zipfile.ZipFile(path, "w") as target:
        for info, data in members:
            stable = zipfile.ZipInfo(info.filename, date_time=_ZIP_TIME)
            stable.compress_type = info.compress_type
            stable.external_attr = info.external_attr
            if info.filename == "data":
                data = _SLOTNAMES.sub(b"", _ADDRESS.sub(b"", data))
            target.writestr(stable, data)
