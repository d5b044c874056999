"""The TRPO training's curve callback and checkpoint cadence, without a simulator: the rows
it records from SB3's per-step locals (``perp_cli.policies.curve``)."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from perp_cli.policies.curve import TrainingCurve
from perp_cli.policies.resume import Checkpoints, CheckpointWriter


def _one_iteration(curve: TrainingCurve, steps: list[dict], episode_returns: list[float]):
    """Feed ``curve`` one rollout of ``steps`` (SB3's locals) as ``learn`` would."""
    curve.model = SimpleNamespace(ep_info_buffer=[{"r": r} for r in episode_returns])
    curve._on_rollout_start()
    for step in steps:
        curve.locals = step
        curve._on_step()
    curve.num_timesteps = len(steps) * curve.n_envs
    curve._on_rollout_end()
    return curve.rows[-1]


def test_the_ego_speed_is_the_observation_times_the_env_v_max():
    # A ring whose max_speed is 20 m/s: observation[0] = 0.5 is 10 m/s, not 17.5.
    seen = []
    curve = TrainingCurve(iterations=3, n_envs=2, started=0.0, v_max=20.0, on_iteration=seen.append)
    obs = np.array([[0.5, 0.1, 0.2], [0.25, 0.3, 0.1]], dtype=np.float32)
    row = _one_iteration(curve, [{"new_obs": obs}, {"new_obs": obs}], [9.0, 1.0, 3.0])
    assert row["mean_ego_speed"] == pytest.approx(7.5)
    assert row["mean_episode_reward"] == pytest.approx(2.0), "the last n_envs episodes"
    assert (row["iteration"], row["timesteps"]) == (1, 4)
    assert seen == [row]


def test_a_reward_that_is_the_speed_is_read_as_such():
    curve = TrainingCurve(
        iterations=1, n_envs=1, started=0.0, v_max=None,
        speed_of_reward=lambda rewards: np.asarray(rewards) * 35.0,
    )  # fmt: skip
    row = _one_iteration(curve, [{"rewards": np.array([0.2])}, {"rewards": np.array([0.4])}], [])
    assert row["mean_ego_speed"] == pytest.approx(10.5)
    assert math.isnan(row["mean_episode_reward"]), "no episode ended"


def test_the_ego_speed_needs_a_v_max_or_a_speed_of_reward():
    with pytest.raises(ValueError, match="v_max"):
        TrainingCurve(iterations=1, n_envs=1, started=0.0, v_max=None)


def test_checkpoints_fall_between_every_every_th_iteration_not_at_the_ends():
    checkpoints = Checkpoints(Path("x.ckpt"), every=2, label="pcp", log=print)
    writer = CheckpointWriter(checkpoints, {}, None, env=None)
    assert [done for done in range(7) if writer.due(done, 6)] == [2, 4]
