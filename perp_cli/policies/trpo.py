"""TRPO training shared by the PCP and the residual policies (sb3-contrib).

One iteration is one episode per environment (``n_steps`` = decisions in a horizon), as in
the paper. The callback records a training curve row per iteration and drives the progress
bar; Ctrl-C propagates so that the store discards the half-built artifact.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from perp_cli.config import TRPOConfig

#: The state's speed normaliser v_max (design §3).
MAX_SPEED = 35.0
#: Every TRPO artifact keeps its SB3 checkpoint under this name.
MODEL_FILE = "model.zip"


@dataclass
class TrainingRun:
    model: Any
    curve: list[dict[str, float]] = field(default_factory=list)
    wall_seconds: float = 0.0
    sim_steps: int = 0

    @property
    def final_mean_ego_speed(self) -> float:
        return self.curve[-1]["mean_ego_speed"] if self.curve else float("nan")


def load_model(artifact, rebuild: str):
    """An artifact's SB3 TRPO ``model.zip``; one that cannot be loaded is an error naming the
    artifact, the file and the command that rebuilds it (``rebuild``)."""
    from sb3_contrib import TRPO

    from perp_cli.errors import ArtifactError

    path = artifact.file(MODEL_FILE)
    try:
        return TRPO.load(path, device="cpu")
    except Exception as exc:  # SB3 raises zipfile, pickle or torch errors for a bad zip
        raise ArtifactError(
            f"{artifact.kind} artifact {artifact.id}: {MODEL_FILE} cannot be loaded "
            f"({type(exc).__name__}): rebuild it with `{rebuild} --force`."
        ) from None


#: What SB3 would save that says when or where a model was trained, not what it is.
_UNSTABLE = ("start_time", "tensorboard_log", "ep_info_buffer", "ep_success_buffer")
#: The timestamp of every member of a saved zip (zip's epoch).
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


def save_model(model, path: Path) -> None:
    """``model.save(path)``, byte for byte the same for the same weights: SB3 stamps the
    wall-clock start time, the staging directory's TensorBoard path, the episodes' times
    and every zip member's mtime into its zip, so two identical trainings differed."""
    import zipfile

    model.save(path, exclude=list(_UNSTABLE))
    with zipfile.ZipFile(path) as source:
        members = [(info, source.read(info.filename)) for info in source.infolist()]
    with zipfile.ZipFile(path, "w") as target:
        for info, data in members:
            stable = zipfile.ZipInfo(info.filename, date_time=_ZIP_TIME)
            stable.compress_type = info.compress_type
            stable.external_attr = info.external_attr
            target.writestr(stable, data)


def decisions_per_episode(horizon: int, hold_length: int) -> int:
    return math.ceil(horizon / hold_length)


def make_training_env(n_envs: int, seed: int, **env_kwargs: Any):
    """One env in-process (no IPC cost), or ``n_envs`` SUMO processes."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

    from perp_cli.sim import RingEnv, make_vec_env

    if n_envs == 1:
        venv = DummyVecEnv([lambda: RingEnv(**env_kwargs)])
    else:
        venv = make_vec_env(n_envs, seed=seed, **env_kwargs)
    venv.seed(seed)
    return VecMonitor(venv)


def train_trpo(
    venv,
    settings: TRPOConfig,
    *,
    hold_length: int,
    seed: int,
    tensorboard_dir: Path | None,
    on_iteration: Callable[[dict[str, float]], None] | None = None,
    speed_of_reward: Callable[[np.ndarray], np.ndarray] | None = None,
) -> TrainingRun:
    """Train TRPO for ``settings.iterations`` episodes per env; the model and its curve.

    ``speed_of_reward`` turns a decision's rewards into the ego's mean speed over the hold
    (for the PCP the reward *is* v_ego/35); without it the ego's speed at the end of each
    hold (observation[0] · 35) is averaged instead.
    """
    import torch
    from sb3_contrib import TRPO
    from stable_baselines3.common.callbacks import BaseCallback

    n_envs = venv.num_envs
    n_steps = decisions_per_episode(settings.horizon, hold_length)
    iterations, warmup_steps = settings.iterations, settings.warmup_steps
    run = TrainingRun(model=None)
    started = time.perf_counter()

    class _Curve(BaseCallback):
        def _on_rollout_start(self) -> None:
            self._speeds: list[float] = []

        def _on_step(self) -> bool:
            if speed_of_reward is not None:
                speeds = speed_of_reward(self.locals["rewards"])
            else:
                speeds = np.asarray(self.locals["new_obs"])[:, 0] * MAX_SPEED
            self._speeds.extend(float(v) for v in speeds)
            return True

        def _on_rollout_end(self) -> None:
            episodes = [info["r"] for info in self.model.ep_info_buffer]
            row = {
                "iteration": len(run.curve) + 1,
                "timesteps": int(self.num_timesteps),
                "mean_episode_reward": float(np.mean(episodes[-n_envs:])) if episodes else math.nan,
                "mean_ego_speed": float(np.mean(self._speeds)) if self._speeds else math.nan,
                "wall_seconds": time.perf_counter() - started,
            }
            run.curve.append(row)
            if on_iteration is not None:
                on_iteration(row)

    # A (64, 64) MLP gains nothing from intra-op threads, which only oversubscribe the cores
    # that SUMO needs; one thread also makes the float reductions, and so the trained
    # weights, the same on a machine with any number of cores.
    torch.set_num_threads(1)
    activation_fn = torch.nn.Tanh if settings.activation == "tanh" else torch.nn.ReLU
    # SB3 warns when the critic's minibatch (128) does not divide the rollout; the last
    # minibatch is then smaller, which is what the paper's setup did too.
    warnings.filterwarnings("ignore", message="You have specified a mini-batch size")
    model = TRPO(
        "MlpPolicy",
        venv,
        learning_rate=settings.learning_rate,
        n_steps=n_steps,
        batch_size=min(128, n_steps * n_envs),
        gamma=settings.gamma,
        target_kl=settings.target_kl,
        policy_kwargs={"net_arch": list(settings.net_arch), "activation_fn": activation_fn},
        tensorboard_log=str(tensorboard_dir) if tensorboard_dir is not None else None,
        seed=seed,
        device="cpu",
        verbose=0,
    )
    model.learn(
        total_timesteps=iterations * n_steps * n_envs,
        callback=_Curve(),
        tb_log_name="trpo",
        progress_bar=False,
    )
    run.model = model
    run.wall_seconds = time.perf_counter() - started
    # Every episode simulates its warm-up too: that is real cost, so it is counted.
    run.sim_steps = iterations * n_envs * (warmup_steps + n_steps * hold_length)
    return run
