"""``TwinVecEnv``: ``RingEnv``'s decision problem on B twin rings, as one SB3 ``VecEnv``.

The decision problem is RingEnv's own objects (``perp_cli.sim.mdp``: the advice, the
observation, the reward, the episode's draw; ``perp_cli.sim.driver``), built from the same
``EnvOptions`` and called on a batch of one row per ring; only the simulation under them is
the twin (``perp_cli.twin.ring``). Episodes are drawn by ``mdp.draw_episode`` as RingEnv
draws them (the start, the driver's noise and the trait; the speed factors come from the
stream RingEnv gives SUMO's ``--seed``), so env i of a ``TwinVecEnv`` and of a
``DummyVecEnv`` of RingEnvs, seeded alike, play the same episode sequence up to the speed
factors, which SUMO draws from its own generator.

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
from perp_cli.sim.driver import DriverModel, drive
from perp_cli.sim.mdp import Observation, advice_for, base_advice, draw_episode, reward_for
from perp_cli.sim.options import SPEED_MODES, EnvOptions
from perp_cli.twin.ring import TwinRing, speed_factors


class _Episode:
    """One env's episode: its driver and its state window (its clock, base advice and state
    at the decision are rows of the env's arrays)."""

    def __init__(self, driver: DriverModel, window: deque | None) -> None:
        self.driver = driver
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
        if options.scenario.advised != 1:
            raise UserError(
                "the twin steps one advised car per ring so far: train with scenario.advised "
                "= 1, or on SUMO."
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
        #: Each env's sim steps since warm-up; its base advice (NaN without) and its state
        #: (v_ego, v_leader, headway) at the decision being held.
        self._clock = np.zeros(n, dtype=np.int64)
        self._bases = np.full(n, np.nan)
        self._states = np.zeros((n, 3))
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
        bases = self._bases.copy()
        advised = self._advice.speeds(self._actions, bases)
        clock = self._clock
        lengths = np.minimum(hold, horizon - clock)
        drivers = [e.driver for e in episodes]
        commands = drive(drivers, advised, lengths, self._states, hold)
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
                states = self._raw_states(self._rows)
                for i in np.flatnonzero(live):
                    episodes[i].window.append(tuple(states[i]))

        rewards = self._reward(ego_speeds, commands, steps, bases).astype(np.float32)
        rewards[collided] = self.scenario.collision_penalty
        clock += steps
        obs = self._decide(self._rows)
        dones = collided | (clock >= horizon)
        sim_steps, collided_list = clock.tolist(), collided.tolist()
        advised_list = advised.tolist()
        has_base = self.options.base_policy is not None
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
            if has_base:
                info["base_speed"] = float(bases[i])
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

    def _raw_states(self, rings: np.ndarray) -> np.ndarray:
        """(v_ego, v_leader, headway) of the rings now, (k, 3) in m/s and m."""
        x, v = self.ring.x[rings], self.ring.v[rings]
        headway = (x[:, 1] - x[:, 0]) % self.scenario.circumference - self.scenario.vehicle_length
        return np.stack([v[:, 0], v[:, 1], headway], axis=1)

    def _decide(self, rings: np.ndarray) -> np.ndarray:
        """The rings' observations now, (k, obs); their base advice and state at the decision
        are kept for the step that holds it."""
        states = self._raw_states(rings)
        self._states[rings] = states
        self._bases[rings] = base_advice(self.options, self._observation, states)
        episodes = [self._episodes[i] for i in rings]
        traits = np.array([e.driver.trait_mu for e in episodes])
        observation = self._observation
        return observation(
            states,
            self._bases[rings],
            traits,
            lambda j: observation.window(episodes[j].window),
        )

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
        for i, window in zip(rings, windows, strict=True):
            if window is not None and not window:
                window.append(self._raw_state(i))
            self._warm_x[i] = self.ring.x[i]
        # The window's last state, when there is one, is the state now.
        return self._decide(rings)

    def _start(self, i: int, seed: int | None) -> None:
        """Env i's next episode drawn as RingEnv.reset draws it, its ring at the start."""
        if seed is not None:
            self._np_random[i] = seeding.np_random(seed)[0]
            entropy = seed
        else:
            entropy = int(self._np_random[i].integers(0, 2**63))
        draw = draw_episode(self.options, entropy, self.trait_mu[i])
        factors = speed_factors(
            self.scenario.speed_dev,
            (self.scenario.num_vehicles,),
            np.random.default_rng(draw.speed_factor_seed),
        )
        window = deque(maxlen=self.options.window_length) if self._needs_window else None
        self._episodes[i] = _Episode(draw.driver, window)
        self._clock[i] = 0
        self.ring.start(np.array([i]), draw.positions[None], factors[None])

    def _raw_state(self, i: int) -> tuple[float, float, float]:
        x, v = self.ring.x[i], self.ring.v[i]
        headway = (x[1] - x[0]) % self.scenario.circumference - self.scenario.vehicle_length
        return float(v[0]), float(v[1]), float(headway)
