"""``RingParallelEnv``: the ring with ``scenario.advised`` advised cars, as a PettingZoo
``ParallelEnv`` (the multi-agent API of the ecosystem).

Each advised car is an agent (named by its vehicle id: ``ego`` first, then
``advised_<index>``, spread evenly around the ring). Each has its own driver, whose trait is
drawn per car per episode (``perp_cli.sim.mdp.draw_episode``), and its own observation: its
speed, its leader's and its gap, then the extras (its own base advice, trait, and DTI
latent from its own window). All agents act at once; an advice is held for δ sim steps by
every car together. The decision problem is ``perp_cli.sim.mdp``'s objects on a batch of one
row per advised car, so with one advised car an episode is ``RingEnv``'s (same seed, same
observations, rewards and SUMO calls). The reward is each car's own, as in the paper.

An episode ends for every agent together: a collision anywhere on the ring terminates it
(every info then names the vehicles in the collision, ``colliding_ids``); the horizon
truncates it. Nothing here imports the CLI.

As a PettingZoo env module, this one offers the ``parallel_env(**kwargs)`` factory::

    from perp_cli.sim import parallel_env as ring
    env = ring.parallel_env(advised=4)
"""

from __future__ import annotations

import contextlib
from typing import Any

import numpy as np
from pettingzoo import ParallelEnv

from perp_cli.errors import UserError
from perp_cli.sim.driver import drive
from perp_cli.sim.mdp import Observation, advice_for, base_advice, draw_episode, reward_for
from perp_cli.sim.options import EnvOptions
from perp_cli.sim.sumo_ring import SumoRing


class RingParallelEnv(ParallelEnv):
    """``scenario.advised`` advised cars on one SUMO ring (see the module).

    ``RingParallelEnv(**kwargs)`` or ``RingParallelEnv(options)`` takes ``RingEnv``'s
    arguments (``perp_cli.sim.options.EnvOptions``) and, as PettingZoo's envs take their
    settings, the scenario's keys as keywords too: ``RingParallelEnv(advised=4)`` is
    ``RingParallelEnv(scenario=ScenarioConfig(advised=4))`` (``parallel_env`` builds one).
    What RingEnv puts in its last info (``metrics``, ``trajectory``, ``states``) is in the
    ego's, ``states`` being the ego's and the speed std of ``metrics`` the mean of the
    advised cars'.
    """

    metadata = {"name": "perp_ring_parallel_v0", "render_modes": []}  # noqa: RUF012

    def __init__(self, options: EnvOptions | None = None, **kwargs: Any) -> None:
        if options is not None and kwargs:
            raise UserError("RingParallelEnv takes EnvOptions or keyword arguments, not both.")
        if options is None:
            options = EnvOptions.with_scenario_keys("RingParallelEnv", **kwargs)
        self.options = options
        self.scenario = options.scenario
        self.render_mode = None
        self._advice = advice_for(options)
        self._observation = Observation(options)
        self._reward = reward_for(options)
        self._ring = SumoRing(options)
        self.possible_agents = list(self._ring.advised_ids)
        self.agents: list[str] = []
        self._needs_window = options.return_window or "latent" in options.observe
        self._rng = np.random.default_rng()

    def observation_space(self, agent: str):
        return self._observation.space

    def action_space(self, agent: str):
        return self._advice.space

    # ----------------------------------------------------------------- PettingZoo API

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        if self._ring.sim.closed:
            raise UserError("this RingParallelEnv is closed: create a new one.")
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            entropy = seed
        else:
            entropy = int(self._rng.integers(0, 2**63))
        chosen = (options or {}).get("trait_mu", self.options.trait_mu)
        draw = draw_episode(self.options, entropy, chosen)
        self._drivers = draw.drivers
        self._ring.build(draw, advised=self._advice.applies, keep_window=self._needs_window)
        self._recorder, self._fuel_per_co2 = None, 0.0
        if self.options.record == "all":
            self._recorder, self._fuel_per_co2 = self._ring.recorder()
        self._states = [] if self.options.record_states else None
        self._t = 0
        self.agents = list(self.possible_agents)
        obs = self._decide()
        infos = {
            agent: {"sim_step": 0, "trait_mu": driver.trait_mu, **self._base_info(self._bases, j)}
            for j, (agent, driver) in enumerate(zip(self.agents, self._drivers, strict=True))
        }
        return self._per_agent(obs), infos

    def step(self, actions: dict[str, Any]):
        if not self.agents:
            raise UserError("the episode is over or never began: call reset() before step().")
        missing = [agent for agent in self.agents if agent not in actions]
        if missing:
            raise UserError(f"step() needs an action for every agent; missing {missing}.")
        bases = self._bases
        checked = [self._advice.check(actions[agent]) for agent in self.agents]
        advised = self._advice.speeds(np.concatenate(checked), bases)
        k = len(self.agents)
        n = min(self.options.hold_length, self.options.horizon - self._t)
        commands = drive(self._drivers, advised, np.full(k, n), self._decision_states, n)
        speeds, steps, collided = self._ring.hold(
            commands, self._t, self._reward.reads, self._states, self._recorder
        )
        colliding = self._ring.colliding_ids() if collided else []
        collision_step = self._t + steps - 1 if collided else -1
        self._t += steps
        if collided:
            rewards = np.full(k, float(self.scenario.collision_penalty))
        else:
            read = np.asarray(speeds) if self._reward.reads else None
            rewards = self._reward(read, commands[:, :steps], np.full(k, steps), bases)
        truncated = not collided and self._t >= self.options.horizon
        obs = self._decide()
        infos = {}
        for j, agent in enumerate(self.agents):
            infos[agent] = {
                "sim_step": self._t,
                "trait_mu": self._drivers[j].trait_mu,
                "advised_speed": float(advised[j]),
                "driver_speed": float(commands[j, steps - 1]),
                "collided": collided,
                "colliding_ids": colliding,
            }
            infos[agent] |= self._base_info(bases, j)
        if collided or truncated:
            ego = infos[self.agents[0]]
            ego |= self._ring.episode_metrics(
                self._recorder, self._fuel_per_co2, collided, collision_step
            )
            if self._states is not None:
                ego["states"] = self._observation.normalise_rows(self._states)
        agents = self.agents
        if collided or truncated:
            self.agents = []
        return (
            self._per_agent(obs, agents),
            {agent: float(rewards[j]) for j, agent in enumerate(agents)},
            {agent: collided for agent in agents},
            {agent: truncated for agent in agents},
            infos,
        )

    def render(self) -> None:
        return None

    def close(self) -> None:
        """Stop SUMO; idempotent."""
        self.agents = []
        ring = getattr(self, "_ring", None)
        if ring is not None:
            ring.sim.close()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()

    # ----------------------------------------------------------------- per decision

    def _decide(self) -> np.ndarray:
        """Every advised car's observation now, (k, obs); its base advice and state are
        kept for the hold that follows."""
        ring = self._ring
        if ring.windows is not None:
            states = np.array([window[-1] for window in ring.windows])
        else:
            states = ring.raw_states()
        self._decision_states = states
        self._bases = base_advice(self.options, self._observation, states)
        traits = np.array([driver.trait_mu for driver in self._drivers])
        observation = self._observation
        return observation(
            states, self._bases, traits, lambda j: observation.window(ring.windows[j])
        )

    def _per_agent(self, obs: np.ndarray, agents: list[str] | None = None) -> dict:
        return {agent: obs[j] for j, agent in enumerate(agents or self.agents)}

    def _base_info(self, bases: np.ndarray, j: int) -> dict[str, Any]:
        """Car j's base advice for its info, when there is a base policy (RingEnv's key)."""
        return {} if self.options.base_policy is None else {"base_speed": float(bases[j])}


def parallel_env(**kwargs: Any) -> RingParallelEnv:
    """PettingZoo's factory: ``parallel_env(advised=4, hold_length=20)`` is
    ``RingParallelEnv(**kwargs)``, the env's arguments and the scenario's keys alike."""
    return RingParallelEnv(**kwargs)
