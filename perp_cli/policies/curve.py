"""The callback of every TRPO training: a training-curve row per iteration (one episode per
env), the progress bar fed through ``on_iteration``, and the resume checkpoints written
between iterations (``perp_cli.policies.resume``). Ctrl-C is never caught here: it
propagates, so that the store discards the half-built artifact.

It imports SB3 at the top (a callback must subclass ``BaseCallback``), so only
``perp_cli.policies.trpo.train_trpo`` imports it, inside the function.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from perp_cli.policies.resume import CheckpointWriter, Resumed


class TrainingCurve(BaseCallback):
    """The curve of a training of ``iterations`` iterations on ``n_envs`` envs, timed from
    ``started`` (``time.perf_counter``); ``rows`` holds one dict per iteration done.

    The ego's speed of a decision is ``speed_of_reward(rewards)`` where the reward says it
    (the PCP's is v_ego/v_max averaged over the hold), else the ego's speed at the end of
    the hold, ``observation[0] · v_max``. With a ``writer``, its checkpoints are written
    before every ``every``-th iteration's rollout and once at the end.
    """

    def __init__(
        self,
        *,
        iterations: int,
        n_envs: int,
        started: float,
        v_max: float | None,
        speed_of_reward: Callable[[np.ndarray], np.ndarray] | None = None,
        on_iteration: Callable[[dict[str, float]], None] | None = None,
        writer: CheckpointWriter | None = None,
        observe: Callable[[dict[str, float], Any], None] | None = None,
    ) -> None:
        super().__init__()
        if speed_of_reward is None and v_max is None:
            raise ValueError("the ego's speed needs speed_of_reward or v_max")
        self.iterations, self.n_envs, self.started = iterations, n_envs, started
        self.v_max, self.speed_of_reward = v_max, speed_of_reward
        self.on_iteration, self.writer = on_iteration, writer
        #: Called with each new row and the model as it is before that iteration's update
        #: (``perp tune``'s pruner scores it); it must not change the model or its RNG.
        self.observe = observe
        self.rows: list[dict[str, float]] = []
        self._speeds: list[float] = []

    def resume(self, resumed: Resumed) -> None:
        """Go on from a checkpoint: its rows (replayed to ``on_iteration``), its clock."""
        assert self.writer is not None, "only a training with checkpoints resumes"
        self.rows = resumed.curve
        self.started -= resumed.wall_seconds
        self.writer.tracker, self.writer.resumed_at = resumed.tracker, resumed.iteration
        if self.on_iteration is not None:
            for row in self.rows:
                self.on_iteration(row)

    def _on_training_start(self) -> None:
        if self.writer is not None:
            self.writer.start()

    def _on_rollout_start(self) -> None:
        self._speeds = []
        if self.writer is not None and self.writer.due(len(self.rows), self.iterations):
            self._checkpoint()

    def _on_step(self) -> bool:
        if self.speed_of_reward is not None:
            speeds = self.speed_of_reward(self.locals["rewards"])
        else:
            speeds = np.asarray(self.locals["new_obs"])[:, 0] * self.v_max
        self._speeds.extend(np.asarray(speeds).tolist())
        if self.writer is not None and self.writer.tracker is not None:
            self.writer.tracker.step(self.locals["clipped_actions"], bool(self.locals["dones"][0]))
        return True

    def _on_rollout_end(self) -> None:
        episodes = [info["r"] for info in self.model.ep_info_buffer]
        speeds, n_envs = self._speeds, self.n_envs
        row = {
            "iteration": len(self.rows) + 1,
            "timesteps": int(self.num_timesteps),
            "mean_episode_reward": float(np.mean(episodes[-n_envs:])) if episodes else math.nan,
            "mean_ego_speed": float(np.mean(speeds)) if speeds else math.nan,
            "wall_seconds": time.perf_counter() - self.started,
        }
        self.rows.append(row)
        if self.on_iteration is not None:
            self.on_iteration(row)
        if self.observe is not None:
            self.observe(row, self.model)

    def _on_training_end(self) -> None:
        # The last one too: a rerun interrupted after training (scoring the trials, say)
        # then only loads the model.
        if self.writer is not None and len(self.rows) == self.iterations:
            self._checkpoint()

    def _checkpoint(self) -> None:
        wall = time.perf_counter() - self.started
        self.writer.write(self.model, len(self.rows), self.rows, wall)
