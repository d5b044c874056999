"""TRPO training shared by the PCP and the residual policies (sb3-contrib, or perp's own
update): ``train_trpo`` and what identifies a training.

One iteration is one episode per environment (``n_steps`` = decisions in a horizon), as in
the paper. The pieces live by concern: the model's class, construction and byte-stable save
in ``trpo_model``, the rollout-size arithmetic in ``budget``, the envs in ``training_env``,
the curve callback in ``curve`` and the resume checkpoints in ``resume``. The stages import
the names they use from here (``__all__``), so that a training is one import away.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from perp_cli.policies import resume
from perp_cli.policies.budget import decisions_per_iteration, rollout_steps, sim_steps
from perp_cli.policies.resume import Checkpoints
from perp_cli.policies.training_env import make_training_env
from perp_cli.policies.trpo_model import MODEL_FILE, new_model, save_model, trpo_class

if TYPE_CHECKING:
    from perp_cli.config import TRPOConfig

__all__ = [
    "MODEL_FILE",
    "Checkpoints",
    "TrainingRun",
    "decisions_per_iteration",
    "make_training_env",
    "save_model",
    "train_trpo",
    "training_code",
]


@dataclass
class TrainingRun:
    model: Any
    curve: list[dict[str, float]] = field(default_factory=list)
    wall_seconds: float = 0.0
    sim_steps: int = 0

    @property
    def final_mean_ego_speed(self) -> float:
        return self.curve[-1]["mean_ego_speed"] if self.curve else float("nan")


def training_code(settings: TRPOConfig) -> dict[str, int]:
    """What a training's id adds to its components' versions: the twin's code version when
    it trained on the twin, perp's TRPO update's when it used that (nothing by default)."""
    from perp_cli.store.versions import component_version

    code = {}
    if settings.backend == "twin":
        code["twin_code"] = component_version("twin")
    if settings.update == "fast":
        code["fast_trpo_code"] = component_version("fast_trpo")
    return code


def train_trpo(
    venv,
    settings: TRPOConfig,
    *,
    hold_length: int,
    seed: int,
    tensorboard_dir: Path | None,
    on_iteration: Callable[[dict[str, float]], None] | None = None,
    speed_of_reward: Callable[[np.ndarray], np.ndarray] | None = None,
    checkpoints: Checkpoints | None = None,
    observe: Callable[[dict[str, float], Any], None] | None = None,
) -> TrainingRun:
    """Train TRPO for ``settings.iterations`` episodes per env; the model and its curve.

    ``speed_of_reward`` turns a decision's rewards into the ego's mean speed over the hold
    (for the PCP the reward *is* v_ego/v_max); without it the ego's speed at the end of each
    hold (observation[0] · the env's ``v_max``) is averaged instead. With ``checkpoints``
    (one env only) an interrupted training resumes from its last checkpoint
    (``perp_cli.policies.resume``). ``observe(row, model)`` sees each iteration's row and the
    model before its update (``perp tune``'s pruner).
    """
    import torch

    from perp_cli.policies.curve import TrainingCurve

    trpo = trpo_class(settings)
    n_envs = venv.num_envs
    # Several advised cars a ring are that many envs of the VecEnv (parameter sharing).
    advised = venv.get_attr("scenario", [0])[0].advised
    n_steps = rollout_steps(settings, hold_length, n_envs, advised)
    iterations = settings.iterations
    started = time.perf_counter()
    writer = resume.writer_for(
        checkpoints, settings, venv, n_steps=n_steps, seed=seed, tensorboard_dir=tensorboard_dir
    )
    # The observation is scaled by the env's own v_max (scenario.max_speed): read it there.
    v_max = None if speed_of_reward is not None else float(venv.get_attr("v_max", [0])[0])
    curve = TrainingCurve(
        iterations=iterations, n_envs=n_envs, started=started, v_max=v_max,
        speed_of_reward=speed_of_reward, on_iteration=on_iteration, writer=writer,
        observe=observe,
    )  # fmt: skip
    # A (64, 64) MLP gains nothing from intra-op threads, which only oversubscribe the cores
    # that SUMO needs; one thread also makes the float reductions, and so the trained
    # weights, the same on a machine with any number of cores.
    torch.set_num_threads(1)

    def build():
        return new_model(trpo, venv, settings, n_steps, tensorboard_dir, seed)

    resumed = resume.load(writer, build, venv) if writer is not None else None
    if resumed is not None:
        curve.resume(resumed)
    model, done = (resumed.model, resumed.iteration) if resumed is not None else (build(), 0)
    if done < iterations:
        model.learn(
            total_timesteps=(iterations - done) * n_steps * n_envs,
            callback=curve,
            tb_log_name=settings.algorithm,
            reset_num_timesteps=done == 0,
            progress_bar=False,
        )
    # What an uninterrupted run leaves, so that the saved zip is the same.
    model._num_timesteps_at_start = 0
    wall = time.perf_counter() - curve.started
    steps = sim_steps(settings, hold_length, n_envs, advised)
    return TrainingRun(model=model, curve=curve.rows, wall_seconds=wall, sim_steps=steps)
