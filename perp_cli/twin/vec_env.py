"""``TwinVecEnv``: ``RingEnv``'s decision problem on B twin rings, as one SB3 ``VecEnv``.

The decision problem is RingEnv's own objects (``perp_cli.sim.mdp``: the advice, the
observation, the reward; ``perp_cli.sim.driver``), built from the same ``EnvOptions``; only
the simulation under them is the twin (``perp_cli.twin.ring``). Episodes are seeded as
RingEnv seeds them (``reset(seed)`` expanded by ``SeedSequence`` into the start, the
driver's noise and the trait; the speed factors come from the stream RingEnv gives SUMO's
``--seed``), so env i of a ``TwinVecEnv`` and of a ``DummyVecEnv`` of RingEnvs, seeded
alike, play the same episode sequence up to the speed factors, which SUMO draws from its
own generator.

All rings hold their advice together: one ``step`` is one decision of every env, ``δ`` sim
steps of the whole batch (a ring that collides stops there, as RingEnv does). An env whose
episode ends is reset at once, warm-up included, as SB3's ``DummyVecEnv`` does, with the
last observation in ``info["terminal_observation"]``. Only what training reads is built:
``record="ego"``, no trajectories. ``perp eval`` never runs on the twin: SUMO is the judge.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from perp_cli.errors import UserError
from perp_cli.names import PCP_LEVELS
from perp_cli.sim import network
from perp_cli.sim.driver import DriverModel, episode_trait
from perp_cli.sim.mdp import (
    TRAIT_SCALE,
    BadAction,
    Observation,
    PaperReward,
    PCPLevelAdvice,
    SpeedReward,
    advice_for,
    base_advice,
    reward_for,
)
from perp_cli.sim.options import SPEED_MODES, EnvOptions
from perp_cli.twin.ring import TwinRing, speed_factors


class _Episode:
    """One env's episode: its driver, its base advice and its state window (its clock and
    its driver's offsets are rows of the env's arrays)."""

    def __init__(self, driver: DriverModel, window: deque | None) -> None:
        self.driver = driver
        self.base: float | None = None
        self.window = window


class TwinVecEnv(VecEnv):
    """``n`` envs of ``options`` on one ``TwinRing`` of ``n`` rings (see the module)."""

    def __init__(self, n: int, options: EnvOptions | None = None, **kwargs: Any) -> None:
        if options is None:
            options = EnvOptions.of(**kwargs)
        if options.record != "ego" or options.trajectory or options.record_states:
            raise UserError(
                "the twin is for training: it records the ego only (record='ego', no "
                "trajectory or states); evaluate on SUMO."
            )
        self.options = options
        self.scenario = options.scenario
        self.v_max = options.v_max
        self._advice = advice_for(options)
        self._observation = Observation(options)
        self._reward = reward_for(options)
        self.ring = TwinRing(self.scenario, n)
        self._mode = SPEED_MODES[options.safety]
        self._needs_window = options.return_window or "latent" in options.observe
        self._np_random = [seeding.np_random()[0] for _ in range(n)]
        self._episodes: list[_Episode | None] = [None] * n
        self._actions: np.ndarray | None = None
        self._warm_x = np.zeros((n, self.scenario.num_vehicles))
        #: Each env's sim steps since warm-up, and its episode's driver offsets, (n, H).
        self._clock = np.zeros(n, dtype=np.int64)
        self._offsets = np.zeros((n, options.horizon))
        self._rows = np.arange(n)
        #: Mutable like RingEnv's: the trait of every later episode (None draws one).
        self.trait_mu = [options.trait_mu] * n
        self.render_mode = None
        super().__init__(n, self._observation.space, self._advice.space)

    # ----------------------------------------------------------------- VecEnv API

    def reset(self) -> np.ndarray:
        obs = self._reset(range(self.num_envs), self._seeds)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        n_envs, ring = self.num_envs, self.ring
        hold, horizon = self.options.hold_length, self.options.horizon
        episodes = self._episodes
        bases = [e.base for e in episodes]
        advised = self._advised(self._actions, bases)
        clock = self._clock
        lengths = np.minimum(hold, horizon - clock)
        # The driver's offsets, each env's episode drawn from its own stream at reset
        # (RingEnv's draws: numpy's normals do not depend on how many are drawn per call).
        within = np.arange(hold) < lengths[:, None]
        taken = self._offsets[
            self._rows[:, None], np.minimum(clock[:, None] + np.arange(hold), horizon - 1)
        ]
        commands = np.where(within, advised[:, None] + taken, 0.0)
        np.clip(commands, 0.0, self.v_max, out=commands)
        ego_speeds = np.zeros((n_envs, hold))
        steps = np.zeros(n_envs, dtype=np.int64)
        collided = np.zeros(n_envs, dtype=bool)
        windows = self._needs_window
        for k in range(int(lengths.max())):
            live = (k < lengths) & ~collided
            if live.all():
                hit = ring.step(commands[:, k])
                steps += 1
                ego_speeds[:, k] = ring.v[:, 0]
                collided |= hit
            else:
                hit = ring.step(commands[live, k], np.flatnonzero(live))
                steps[live] += 1
                ego_speeds[live, k] = ring.v[live, 0]
                collided[live] |= hit
            if windows:
                states = self._raw_states()
                for i in np.flatnonzero(live):
                    episodes[i].window.append(tuple(states[i]))

        rewards = self._rewards(ego_speeds, commands, steps, bases).astype(np.float32)
        rewards[collided] = self.scenario.collision_penalty
        clock += steps
        states = self._raw_states()
        if self.options.base_policy is not None:
            for i, e in enumerate(episodes):
                e.base = base_advice(self.options, self._observation, tuple(states[i]))
        obs = self._observe_all(states)
        dones = collided | (clock >= horizon)
        sim_steps, collided_list = clock.tolist(), collided.tolist()
        advised_list = advised.tolist()
        driver_list = commands[self._rows, steps - 1].tolist()
        infos = []
        for i, e in enumerate(episodes):
            info: dict[str, Any] = {
                "sim_step": sim_steps[i],
                "trait_mu": e.driver.trait_mu,
                "advised_speed": advised_list[i],
                "driver_speed": driver_list[i],
                "collided": collided_list[i],
            }
            if bases[i] is not None:
                info["base_speed"] = bases[i]
            infos.append(info)
        ended = np.flatnonzero(dones).tolist()
        for i in ended:
            info = infos[i]
            # Every vehicle's mean speed since warm-up: the paper's average speed.
            travelled = ring.x[i] - self._warm_x[i]
            info["fleet_mean_speed"] = float(travelled.mean()) / (
                sim_steps[i] * self.scenario.step_length
            )
            info["terminal_observation"] = obs[i].copy()
            info["TimeLimit.truncated"] = not collided_list[i]
        if ended:
            obs[ended] = self._reset(ended, [None] * len(ended))
        return obs, rewards, dones, infos

    # ----------------------------------------------------------------- all envs at once
    # The per-decision arithmetic of sim/mdp.py's objects over every env in one numpy call
    # (the objects themselves work on one env); each must give what they give.

    def _advised(self, actions: np.ndarray, bases: list[float | None]) -> np.ndarray:
        advice = self._advice
        if isinstance(advice, PCPLevelAdvice):
            levels = np.asarray(actions).reshape(self.num_envs).astype(np.int64)
            if levels.min() < 0 or levels.max() >= PCP_LEVELS:
                raise BadAction(f"pcp action must be in 0..{PCP_LEVELS - 1}, got {levels}")
            return levels * self.v_max / (PCP_LEVELS - 1)
        return np.array([advice.speed(actions[i], bases[i]) for i in range(self.num_envs)])

    def _rewards(self, ego_speeds, commands, steps, bases) -> np.ndarray:
        taken = np.arange(commands.shape[1]) < steps[:, None]
        if isinstance(self._reward, SpeedReward):
            per_step = ego_speeds
        elif isinstance(self._reward, PaperReward):
            base = np.array(bases, dtype=np.float64)[:, None]
            per_step = commands - np.abs(commands - base)
        else:  # pragma: no cover - a reward added to mdp.py without a batched form here
            raise TypeError(f"no batched form of {type(self._reward).__name__}")
        return np.where(taken, per_step, 0.0).sum(axis=1) / steps / self.v_max

    def _raw_states(self) -> np.ndarray:
        """(v_ego, v_leader, headway) of every ring now, (n, 3) in m/s and m."""
        x, v = self.ring.x, self.ring.v
        headway = (x[:, 1] - x[:, 0]) % self.scenario.circumference - self.scenario.vehicle_length
        return np.stack([v[:, 0], v[:, 1], headway], axis=1)

    def _observe_all(self, states: np.ndarray) -> np.ndarray:
        observation = self._observation
        scale = np.array([self.v_max, self.v_max, observation.circumference])
        parts = [np.clip((states / scale).astype(np.float32), 0.0, 1.0)]
        episodes = self._episodes
        if "base_speed" in observation.extras:
            bases = np.array([e.base for e in episodes], dtype=np.float64)
            parts.append((bases / self.v_max).astype(np.float32)[:, None])
        if "trait" in observation.extras:
            traits = np.array([e.driver.trait_mu / TRAIT_SCALE for e in episodes])
            bound = observation.trait_bound
            parts.append(np.clip(traits, -bound, bound).astype(np.float32)[:, None])
        if "latent" in observation.extras:
            latents = [
                np.asarray(observation.trait_encoder(observation.window(e.window)), np.float32)
                for e in episodes
            ]
            parts.append(np.stack([z.reshape(observation.latent_dim) for z in latents]))
        return np.concatenate(parts, axis=1)

    def close(self) -> None:
        self._episodes = [None] * self.num_envs

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        if attr_name == "trait_mu":
            return [self.trait_mu[i] for i in self._get_indices(indices)]
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        if attr_name != "trait_mu":
            raise AttributeError(f"TwinVecEnv sets only trait_mu, not {attr_name}")
        for i in self._get_indices(indices):
            self.trait_mu[i] = value

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        raise AttributeError(f"TwinVecEnv has no per-env method {method_name}")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    # ----------------------------------------------------------------- one env

    def _reset(self, indices, seeds) -> np.ndarray:
        """RingEnv.reset for the envs ``indices`` (each with its seed or None): the same
        seed expansion, start and warm-up; their observations, (k, obs). The rings are
        independent, so they warm up together in one kernel call."""
        rings = np.asarray(list(indices), dtype=np.int64)
        for i, seed in zip(rings, seeds, strict=True):
            self._start(int(i), seed)
        total = max(self.options.warmup_steps, 1)
        windows = [self._episodes[i].window for i in rings]
        # Steps 2 … total (step 1 was the insertion); the window holds the last of them.
        recorded = min(self.options.window_length, total - 1) if self._needs_window else 0
        self.ring.warm_up(rings, total - 1 - recorded)
        for _ in range(recorded):
            self.ring.step(None, rings)
            for i, window in zip(rings, windows, strict=True):
                window.append(self._raw_state(i))
        if self._advice.applies:
            self.ring.advise(rings, self._mode)
        obs = []
        for i, window in zip(rings, windows, strict=True):
            if window is not None and not window:
                window.append(self._raw_state(i))
            self._warm_x[i] = self.ring.x[i]
            # The window's last state, when there is one, is this one.
            state = self._raw_state(i)
            episode = self._episodes[i]
            episode.base = base_advice(self.options, self._observation, state)
            obs.append(self._observe(i, state))
        return np.stack(obs)

    def _start(self, i: int, seed: int | None) -> None:
        """Env i's next episode drawn as RingEnv.reset draws it, its ring at the start."""
        if seed is not None:
            self._np_random[i] = seeding.np_random(seed)[0]
            entropy = seed
        else:
            entropy = int(self._np_random[i].integers(0, 2**63))
        sumo_seq, gaps_seq, driver_seq, trait_seq = np.random.SeedSequence(entropy).spawn(4)
        trait_mu = episode_trait(
            self.options.driver, self.options.traits, np.random.default_rng(trait_seq),
            self.trait_mu[i],
        )  # fmt: skip
        driver = DriverModel(
            self.options.driver, trait_mu, np.random.default_rng(driver_seq), self.v_max
        )
        positions = network.initial_positions(self.scenario, np.random.default_rng(gaps_seq))
        factors = speed_factors(
            self.scenario.speed_dev, (self.scenario.num_vehicles,), np.random.default_rng(sumo_seq)
        )
        window = deque(maxlen=self.options.window_length) if self._needs_window else None
        self._episodes[i] = _Episode(driver, window)
        self._clock[i] = 0
        self._offsets[i] = driver.offsets(self.options.horizon)
        self.ring.start(np.array([i]), positions[None], factors[None])

    def _raw_state(self, i: int) -> tuple[float, float, float]:
        x, v = self.ring.x[i], self.ring.v[i]
        headway = (x[1] - x[0]) % self.scenario.circumference - self.scenario.vehicle_length
        return float(v[0]), float(v[1]), float(headway)

    def _observe(self, i: int, state) -> np.ndarray:
        episode = self._episodes[i]
        return self._observation(
            state,
            episode.base,
            episode.driver.trait_mu,
            lambda: self._observation.window(episode.window),
        )
