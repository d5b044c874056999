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
    """One ring's episode: its advised cars' drivers and state windows (its clock is a row
    of the env's arrays, and each car's base advice and state at the decision too)."""

    def __init__(self, drivers: list[DriverModel], windows: list[deque] | None) -> None:
        self.drivers = drivers
        self.windows = windows


class TwinVecEnv(VecEnv):
    """``options`` on one ``TwinRing`` of ``n`` rings (see the module): ``n · k`` envs for
    ``k = scenario.advised`` advised cars a ring, env ``r`` being car ``r % k`` of ring
    ``r // k`` (parameter sharing: every car's decisions are samples of one policy)."""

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
        self.rings = n
        #: Advised cars a ring, their places in ring order, and their leaders'.
        self.cars = k = len(self.ring.advised)
        self._advised = self.ring.advised
        self._leaders = (self._advised + 1) % self.scenario.num_vehicles
        self._mode = SPEED_MODES[options.safety]
        self._needs_window = options.return_window or "latent" in options.observe
        self._np_random = [seeding.np_random()[0] for _ in range(n)]
        self._episodes: list[_Episode | None] = [None] * n
        self._actions: np.ndarray | None = None
        self._warm_x = np.zeros((n, self.scenario.num_vehicles))
        #: Each ring's sim steps since warm-up; each car's base advice (NaN without) and its
        #: state (v, v_leader, headway) at the decision being held.
        self._clock = np.zeros(n, dtype=np.int64)
        self._bases = np.full(n * k, np.nan)
        self._states = np.zeros((n * k, 3))
        self._all_rings = np.arange(n)
        self._rows = np.arange(n * k)
        #: Mutable like RingEnv's, per env: the trait of every later episode (None draws).
        self.trait_mu = [options.trait_mu] * (n * k)
        self.render_mode = None
        super().__init__(n * k, self._observation.space, self._advice.space)

    # ----------------------------------------------------------------- VecEnv API

    def reset(self) -> np.ndarray:
        # A ring's episode is seeded by its first car's env seed (SB3 seeds env i with s + i).
        obs = self._reset(self._all_rings, self._seeds[:: self.cars])
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        """One decision of every car of every ring: δ sim steps of the whole batch (the
        function is long only by the per-env infos SB3 expects)."""
        n, k, ring = self.rings, self.cars, self.ring
        hold, horizon = self.options.hold_length, self.options.horizon
        episodes = self._episodes
        bases = self._bases.copy()
        advised = self._advice.speeds(self._actions, bases)
        clock = self._clock
        ring_lengths = np.minimum(hold, horizon - clock)
        drivers = [driver for e in episodes for driver in e.drivers]
        commands = drive(drivers, advised, np.repeat(ring_lengths, k), self._states, hold)
        by_ring = commands.reshape(n, k, hold)
        speeds = np.zeros((n * k, hold))
        speeds_by_ring = speeds.reshape(n, k, hold)
        # The fleet reward reads every vehicle's mean speed, the same for a ring's cars.
        fleet = self._reward.reads == "fleet"
        fleet_speeds = np.zeros((n, hold)) if fleet else None
        steps = np.zeros(n, dtype=np.int64)
        collided = np.zeros(n, dtype=bool)
        for t in range(int(ring_lengths.max())):
            live = (t < ring_lengths) & ~collided
            if live.all():
                hit = ring.step(by_ring[:, :, t])
                steps += 1
                speeds_by_ring[:, :, t] = ring.v[:, self._advised]
                if fleet:
                    fleet_speeds[:, t] = ring.v.mean(axis=1)
                collided |= hit
            else:
                hit = ring.step(by_ring[live, :, t], np.flatnonzero(live))
                steps[live] += 1
                speeds_by_ring[live, :, t] = ring.v[live][:, self._advised]
                if fleet:
                    fleet_speeds[live, t] = ring.v[live].mean(axis=1)
                collided[live] |= hit
            if self._needs_window:
                self._keep_windows(np.flatnonzero(live))
        if fleet:
            speeds = np.repeat(fleet_speeds, k, axis=0)

        row_steps, row_collided = np.repeat(steps, k), np.repeat(collided, k)
        rewards = self._reward(speeds, commands, row_steps, bases).astype(np.float32)
        rewards[row_collided] = self.scenario.collision_penalty
        clock += steps
        obs = self._decide(self._all_rings)
        ring_dones = collided | (clock >= horizon)
        sim_steps, collided_list = clock.tolist(), collided.tolist()
        advised_list = advised.tolist()
        has_base = self.options.base_policy is not None
        driver_list = commands[self._rows, row_steps - 1].tolist()
        infos = []
        for r, driver in enumerate(drivers):
            info: dict[str, Any] = {
                "sim_step": sim_steps[r // k],
                "trait_mu": driver.trait_mu,
                "advised_speed": advised_list[r],
                "driver_speed": driver_list[r],
                "collided": collided_list[r // k],
            }
            if has_base:
                info["base_speed"] = float(bases[r])
            infos.append(info)
        ended = np.flatnonzero(ring_dones)
        for b in ended.tolist():
            # Every vehicle's mean speed since warm-up: the paper's average speed.
            travelled = ring.x[b] - self._warm_x[b]
            fleet = float(travelled.mean()) / (sim_steps[b] * self.scenario.step_length)
            for r in range(b * k, b * k + k):
                infos[r]["fleet_mean_speed"] = fleet
                infos[r]["terminal_observation"] = obs[r].copy()
                infos[r]["TimeLimit.truncated"] = not collided_list[b]
        if len(ended):
            obs[self._rows_of(ended)] = self._reset(ended, [None] * len(ended))
        return obs, rewards, np.repeat(ring_dones, k), infos

    def _rows_of(self, rings: np.ndarray) -> np.ndarray:
        """The envs (rows) of ``rings``, ring by ring."""
        return (np.asarray(rings)[:, None] * self.cars + np.arange(self.cars)).ravel()

    def _raw_states(self, rings: np.ndarray) -> np.ndarray:
        """(v, v_leader, headway) of every advised car of ``rings`` now, (len · k, 3) in m/s
        and m, ring by ring."""
        x, v = self.ring.x[rings], self.ring.v[rings]
        cars, leaders = self._advised, self._leaders
        headway = (x[:, leaders] - x[:, cars]) % self.scenario.circumference
        headway -= self.scenario.vehicle_length
        return np.stack([v[:, cars], v[:, leaders], headway], axis=2).reshape(-1, 3)

    def _keep_windows(self, rings: np.ndarray) -> None:
        """Each advised car of ``rings`` appends its state now to its window."""
        states = self._raw_states(rings)
        k = self.cars
        for j, b in enumerate(rings.tolist()):
            for car, window in enumerate(self._episodes[b].windows):
                window.append(tuple(states[j * k + car]))

    def _decide(self, rings: np.ndarray) -> np.ndarray:
        """The observations of the envs of ``rings`` now, (len · k, obs); each car's base
        advice and state at the decision are kept for the step that holds it."""
        rows = self._rows_of(rings)
        states = self._raw_states(rings)
        self._states[rows] = states
        self._bases[rows] = base_advice(self.options, self._observation, states)
        k = self.cars
        episodes = [self._episodes[b] for b in rings]
        traits = np.array([driver.trait_mu for e in episodes for driver in e.drivers])
        observation = self._observation
        return observation(
            states,
            self._bases[rows],
            traits,
            lambda j: observation.window(episodes[j // k].windows[j % k]),
        )

    def close(self) -> None:
        self._episodes = [None] * self.rings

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

    def _reset(self, rings, seeds) -> np.ndarray:
        """RingEnv.reset for ``rings`` (each with its seed or None): the same seed
        expansion, start and warm-up; their envs' observations, (len · k, obs). The rings
        are independent, so they warm up together in one kernel call."""
        rings = np.asarray(rings, dtype=np.int64)
        for b, seed in zip(rings.tolist(), seeds, strict=True):
            self._start(b, seed)
        total = max(self.options.warmup_steps, 1)
        # Steps 2 … total (step 1 was the insertion); the windows hold the last of them.
        recorded = min(self.options.window_length, total - 1) if self._needs_window else 0
        self.ring.warm_up(rings, total - 1 - recorded)
        for _ in range(recorded):
            self.ring.step(None, rings)
            self._keep_windows(rings)
        if self._advice.applies:
            self.ring.advise(rings, self._mode)
        if self._needs_window and recorded == 0:
            self._keep_windows(rings)
        self._warm_x[rings] = self.ring.x[rings]
        # The windows' last state, when there are windows, is the state now.
        return self._decide(rings)

    def _start(self, b: int, seed: int | None) -> None:
        """Ring b's next episode drawn as RingEnv.reset draws it, the ring at the start."""
        if seed is not None:
            self._np_random[b] = seeding.np_random(seed)[0]
            entropy = seed
        else:
            entropy = int(self._np_random[b].integers(0, 2**63))
        k = self.cars
        draw = draw_episode(self.options, entropy, self.trait_mu[b * k : b * k + k])
        factors = speed_factors(
            self.scenario.speed_dev,
            (self.scenario.num_vehicles,),
            np.random.default_rng(draw.speed_factor_seed),
        )
        window_length = self.options.window_length
        windows = [deque(maxlen=window_length) for _ in range(k)] if self._needs_window else None
        self._episodes[b] = _Episode(draw.drivers, windows)
        self._clock[b] = 0
        self.ring.start(np.array([b]), draw.positions[None], factors[None])
