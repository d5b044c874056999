"""``ParallelVecEnv``: RingParallelEnvs as one SB3 ``VecEnv``, a row per advised car.

SB3's algorithms are single-agent; with parameter sharing a ring of k advised cars is k
envs of one VecEnv, each car acting on its own observation and its decisions samples of
the one shared policy (the twin's ``TwinVecEnv`` does the same on its rings). A ring's
agents end together, so its rows reset together, with SB3's ``terminal_observation``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from perp_cli.sim.parallel_env import RingParallelEnv


class ParallelVecEnv(VecEnv):
    """The rings ``envs`` (RingParallelEnvs of the same options), ``len · k`` envs."""

    def __init__(self, envs: list[RingParallelEnv]) -> None:
        self.envs = envs
        self.agents = list(envs[0].possible_agents)
        self.cars = len(self.agents)
        self.v_max = envs[0].options.v_max
        self.scenario = envs[0].scenario
        self.render_mode = None
        self._actions: np.ndarray | None = None
        first = self.agents[0]
        super().__init__(
            len(envs) * self.cars, envs[0].observation_space(first), envs[0].action_space(first)
        )

    def reset(self) -> np.ndarray:
        rows = []
        for b, env in enumerate(self.envs):
            obs, _ = env.reset(seed=self._seeds[b * self.cars])
            rows += [obs[agent] for agent in self.agents]
        self._reset_seeds()
        self._reset_options()
        return np.stack(rows)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        k = self.cars
        obs, rewards, dones, infos = [], [], [], []
        for b, env in enumerate(self.envs):
            mine = self._actions[b * k : b * k + k]
            ring_obs, reward, terminated, truncated, info = env.step(
                dict(zip(self.agents, mine, strict=True))
            )
            ended = not env.agents
            if ended:
                terminal = ring_obs
                ring_obs, _ = env.reset()
            for agent in self.agents:
                row = dict(info[agent])
                if ended:
                    row["terminal_observation"] = terminal[agent]
                    row["TimeLimit.truncated"] = truncated[agent] and not terminated[agent]
                obs.append(ring_obs[agent])
                rewards.append(reward[agent])
                dones.append(ended)
                infos.append(row)
        return (
            np.stack(obs),
            np.array(rewards, dtype=np.float32),
            np.array(dones, dtype=bool),
            infos,
        )

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        raise AttributeError(f"ParallelVecEnv sets no per-env attribute ({attr_name})")

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        raise AttributeError(f"ParallelVecEnv has no per-env method {method_name}")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


def parallel_vec_env(n: int, **env_kwargs: Any) -> ParallelVecEnv:
    """``n`` rings of ``env_kwargs`` (``RingParallelEnv``) as one VecEnv of ``n · k`` envs,
    all in this process: the first ring on libsumo, the others over TraCI."""
    return ParallelVecEnv([RingParallelEnv(**env_kwargs) for _ in range(n)])
