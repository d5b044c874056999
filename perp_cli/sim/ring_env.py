"""``RingEnv``: the PeRP ring road on SUMO (libsumo) as a gymnasium environment.

One ``reset`` builds an episode — 40 standing vehicles (by default the authors' two packed
platoons), then a warm-up of pure IDM out of which stop-and-go waves grow — and one ``step``
is one advice held for ``hold_length`` sim steps while the driver's noise is redrawn every
0.1 s (design §1–3). The observation returned is the one at the end of the hold.

Speed is the point of how this module is written: a training step reads only the ego
(set its speed, step, read its speed, check collisions); every vehicle is read only with
``record="all"``; warm-ups run inside SUMO with no Python per step. libsumo runs one
simulation per process, so a second live env in one process is refused: parallel envs are
processes (``perp_cli.sim.make_vec_env``). Nothing here imports the CLI.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import sys
import tempfile
import weakref
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any, Literal

import gymnasium
import numpy as np
from gymnasium import spaces

from perp_cli.config import TRAITS, ScenarioConfig
from perp_cli.errors import SimulationError, UserError
from perp_cli.names import PCP_LEVELS, pcp_speed
from perp_cli.sim import network
from perp_cli.sim.driver import DriverModel
from perp_cli.sim.metrics import FleetRecorder, rollout_metrics


def _import_libsumo():
    # libsumo prints a pyarrow-version warning on import; its libarrow is vendored under a
    # hashed soname, so it cannot clash with pyarrow's. Keep the CLI's stdout clean.
    with contextlib.redirect_stdout(io.StringIO()):
        import libsumo
    return libsumo


libsumo = _import_libsumo()

#: libsumo speed modes of the ego after warm-up. "sumo" is mode 31 without bit 2 ("regard
#: maximum deceleration"): in SUMO 1.28 that bit stops the ego from braking harder than its
#: decel (1.5 m/s²) even when the safe speed demands it, and mode 31 then rear-ends the
#: leader in 10 of 10 runs at 35 m/s advice and in 35 of 100 OSL rollouts (δ = 20, the five
#: traits); mode 27 in none of either. With 27, SUMO caps an unsafe speed and may brake as
#: hard as it must. "reference" is mode 31 as the reference code ran it: there the policy
#: itself must keep the ego from rear-ending (the paper: "the policy is required to learn to
#: avoid collisions"). "off" (32) applies the commanded speed exactly.
SPEED_MODES: dict[str, int] = {"sumo": 27, "reference": 31, "off": 32}
#: The residual action's default bound (m/s); ``residual_bound`` sets it per env.
RESIDUAL_BOUND = 6.0
#: Observation extras, in the order they are appended whatever order ``observe`` lists.
EXTRAS: tuple[str, ...] = ("base_speed", "trait", "latent")
#: The trait extra is trait_mu / TRAIT_SCALE (the largest trait of the paper).
TRAIT_SCALE = 5.0

_live_env: weakref.ref[RingEnv] | None = None


class RingEnv(gymnasium.Env):
    """The ring road with one advised, imperfect driver (design §1–4, §6).

    Start (``scenario.initial_state``): ``"platoons"`` by default, the authors' — every
    vehicle standing, half packed from the start of arc 0 with the ego at its rear, half from
    the start of the opposite arc, front bumpers ``length + minGap + 0.1`` m apart
    (``perp_cli.sim.network.initial_positions``). The first ``warmup_steps`` sim steps are
    pure IDM for everyone (the ego with the human vType, no sigma); the platoons spread into
    stop-and-go waves that differ per seed through SUMO's per-vehicle speed factors
    (``speedDev``). ``"random"`` / ``"uniform"`` gaps and one human braking to a stop at
    ``scenario.perturbation_step`` (off by default) are options.

    Observation ``s = (v_ego/v_max, v_leader/v_max, headway/circumference)`` with
    ``v_max = scenario.max_speed`` (35 m/s) and headway the bumper-to-bumper gap to the
    leader, each clipped to [0, 1] (the paper's normalisation; the reference code's further
    map to [-1, 1] is not applied), then the extras in the order ``base_speed``
    (``base_policy(s)/v_max`` in [0, 1]), ``trait`` (``trait_mu/5``), ``latent``
    (``trait_encoder(window)``, unbounded). All float32.

    Actions: ``"pcp"`` → ``Discrete(18)``, advice ``i · v_max / 17``; ``"speed"`` →
    ``Box(0, v_max, (1,))``, the advice itself; ``"residual"`` → ``Box(-b, b, (1,))``,
    ``b = residual_bound`` (6 m/s), advice ``clip(base_policy(s) + residual, 0, v_max)``
    with ``base_policy`` called once per decision on the 3-d state at the decision;
    ``"none"`` → ``Discrete(1)``, no advice at all: the ego keeps driving IDM with the
    human vType (its minGap and speed mode untouched) and the driver's trait does not apply
    (the ``human`` baseline).

    Reward of a decision: the mean over its sim steps of a per-step reward ÷ v_max —
    ``v_ego`` for ``"pcp"``/``"speed"`` and for ``"residual"`` with ``reward="speed"``;
    ``a_driver − |a_driver − a_base|`` for ``"residual"`` with ``reward="paper"``. A
    collision ends the episode (``terminated``) and that decision's reward is
    ``scenario.collision_penalty``. ``truncated`` when ``horizon`` sim steps after warm-up
    are done (the last hold is shortened if ``horizon`` is not a multiple of the hold).

    ``info`` at every step: ``ego_id``, ``sim_step`` (sim steps since warm-up ended),
    ``trait_mu``, ``advised_speed``, ``driver_speed`` (the speed the driver commanded on the
    hold's last sim step), ``collided``, and ``base_speed`` (the base advice of this
    decision) when a ``base_policy`` is set; ``window`` (the last ``window_length``
    sim-step states, (T, 3) float32) with ``return_window``; with ``record="all"`` at the
    episode's end ``metrics`` (see ``perp_cli.sim.metrics.rollout_metrics``) and, with
    ``trajectory``, ``trajectory`` = {"position": (H, N) float32 metres along the ring in
    [0, circumference), "speed": (H, N) float32, "ego_index": 0}; with ``record_states``
    at the episode's end ``states``, every sim step's state after warm-up, (H, 3) float32.

    Seeding: ``reset(seed=s)`` expands ``s`` with ``numpy.random.SeedSequence`` into SUMO's
    ``--seed`` (hence the vehicles' speed factors), the random initial gaps and the perturbed
    car (when those options are on), the driver's noise and the trait draw; ``reset()`` with
    no seed continues from the env's own generator. The episode's trait is
    ``options["trait_mu"]`` if given, else the ``trait_mu`` attribute if not None, else drawn
    uniformly from ``traits``; a perfect driver's is always 0.

    A collision is any collision on the ring in a sim step (SUMO reports it on the first
    step of contact only, so every sim step is checked). Fewer than ``num_vehicles`` cars
    on the ring is a ``SimulationError``, never a quiet end of the episode.
    """

    metadata = {"render_modes": []}  # noqa: RUF012 (gymnasium's class attribute)

    def __init__(
        self,
        hold_length: int = 1,
        warmup_steps: int = 600,
        horizon: int = 4000,
        driver: Literal["trait", "perfect"] = "trait",
        trait_mu: float | None = None,
        traits: Sequence[float] = TRAITS,
        ego_safety: Literal["sumo", "reference", "off"] | None = None,
        action: Literal["pcp", "speed", "residual", "none"] = "pcp",
        base_policy: Callable[[np.ndarray], float] | None = None,
        observe: Sequence[str] = (),
        trait_encoder: Callable[[np.ndarray], np.ndarray] | None = None,
        latent_dim: int = 2,
        window_length: int = 20,
        reward: Literal["speed", "paper"] = "paper",
        residual_bound: float = RESIDUAL_BOUND,
        record: Literal["ego", "all"] = "ego",
        return_window: bool = False,
        trajectory: bool = False,
        scenario: ScenarioConfig | None = None,
        record_states: bool = False,
    ) -> None:
        super().__init__()
        check_env_kwargs(
            hold_length=hold_length,
            warmup_steps=warmup_steps,
            horizon=horizon,
            driver=driver,
            trait_mu=trait_mu,
            traits=traits,
            ego_safety=ego_safety,
            action=action,
            base_policy=base_policy,
            observe=observe,
            trait_encoder=trait_encoder,
            latent_dim=latent_dim,
            window_length=window_length,
            reward=reward,
            residual_bound=residual_bound,
            record=record,
            return_window=return_window,
            trajectory=trajectory,
            scenario=scenario,
            record_states=record_states,
        )
        self.scenario = scenario if scenario is not None else ScenarioConfig()
        self.hold_length = int(hold_length)
        self.warmup_steps = int(warmup_steps)
        self.horizon = int(horizon)
        self.driver = driver
        self.trait_mu = None if trait_mu is None else float(trait_mu)
        self.traits = tuple(float(t) for t in traits)
        self.ego_safety = ego_safety or self.scenario.ego_safety
        self.action = action
        self.base_policy = base_policy
        self.observe = tuple(name for name in EXTRAS if name in _names(observe))
        self.trait_encoder = trait_encoder
        self.latent_dim = int(latent_dim)
        self.window_length = int(window_length)
        self.reward = reward
        self.residual_bound = float(residual_bound)
        self.record = record
        self.return_window = bool(return_window)
        self.trajectory = bool(trajectory)
        self.record_states = bool(record_states)

        self.v_max = float(self.scenario.max_speed)
        self.action_space = _action_space(action, self.v_max, self.residual_bound)
        self.observation_space = self._observation_space()
        self.files = network.build_ring(self.scenario)
        self.vehicle_ids = network.vehicle_ids(self.scenario.num_vehicles)
        self.ego_id = network.EGO_ID
        self._leader_id = self.vehicle_ids[1]
        self._needs_window = self.return_window or "latent" in self.observe

        self._closed = False
        self._sumo_started = False
        self._running = False
        self._claim_process()

    # ----------------------------------------------------------------- gymnasium API

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if self._closed:
            raise UserError("this RingEnv is closed: create a new one to simulate again.")
        super().reset(seed=seed)
        entropy = seed if seed is not None else int(self.np_random.integers(0, 2**63))
        sumo_seq, gaps_seq, driver_seq, trait_seq = np.random.SeedSequence(entropy).spawn(4)
        trait_mu = self._episode_trait(options or {}, np.random.default_rng(trait_seq))
        self._driver = DriverModel(
            self.driver, trait_mu, np.random.default_rng(driver_seq), self.v_max
        )
        gaps_rng = np.random.default_rng(gaps_seq)
        positions = network.initial_positions(self.scenario, gaps_rng)
        perturbed = self.vehicle_ids[int(gaps_rng.integers(1, len(self.vehicle_ids)))]
        sumo_seed = int(sumo_seq.generate_state(1)[0] >> 1)

        self._running = False
        self._start = positions
        # Odometers give each front bumper's place on the ring without a lane lookup; on one
        # lane nobody overtakes, so the ego's leader is the same car all episode.
        self._headway_offset = float(positions[1] - positions[0] - self.scenario.vehicle_length)
        self._start_sumo(sumo_seed)
        laps = network.route_laps(self.scenario, max(self.warmup_steps, 1) + self.horizon)
        try:
            network.populate(libsumo, self.files, self.scenario, positions, laps)
            self._warm_up(perturbed)
            self._configure_ego()
            count = libsumo.vehicle.getIDCount()
        except libsumo.TraCIException as exc:
            raise SimulationError(f"SUMO failed while building the episode: {exc}.") from None
        if count != self.scenario.num_vehicles:
            raise SimulationError(
                f"only {count} of {self.scenario.num_vehicles} vehicles are left on the ring "
                "when warm-up ends: a vehicle left the simulation."
            )
        self._t = 0
        self._states: list[tuple[float, float, float]] | None = [] if self.record_states else None
        self._recorder = None
        if self.record == "all":
            get_distance = libsumo.vehicle.getDistance if self.trajectory else None
            self._recorder = FleetRecorder(
                self.vehicle_ids,
                libsumo.vehicle.getSpeed,
                libsumo.vehicle.getCO2Emission,
                get_distance,
            )
            self._fuel_per_co2 = self._calibrate_fuel()
        self._running = True

        state = self._state()
        self._base = self._base_speed(state)
        obs = self._observation(state)
        info = {
            "ego_id": self.ego_id,
            "sim_step": 0,
            "trait_mu": self._driver.trait_mu,
        }
        if self.base_policy is not None:
            info["base_speed"] = self._base
        if self.return_window:
            info["window"] = self._window_array()
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self._running:
            raise UserError("the episode is over or never began: call reset() before step().")
        base = self._base
        advised = self._advised_speed(action, base)
        n = min(self.hold_length, self.horizon - self._t)
        driver_speeds = self._driver.speeds(advised, n)

        set_speed = libsumo.vehicle.setSpeed if self.action != "none" else _no_advice
        get_speed = libsumo.vehicle.getSpeed
        advance = libsumo.simulationStep
        colliding = libsumo.simulation.getCollidingVehiclesNumber
        ego = self.ego_id
        track_speed = self.action != "residual" or self.reward == "speed"
        ego_speeds: list[float] = []
        window = self._window
        states = self._states
        per_step_state = window is not None or states is not None
        recorder = self._recorder
        collided = False
        steps = 0
        try:
            if not per_step_state and recorder is None:
                # Training's path: nothing but the ego is read.
                for speed in driver_speeds.tolist():
                    set_speed(ego, speed)
                    advance()
                    steps += 1
                    if track_speed:
                        ego_speeds.append(get_speed(ego))
                    if colliding():
                        collided = True
                        break
            else:
                for speed in driver_speeds.tolist():
                    set_speed(ego, speed)
                    advance()
                    steps += 1
                    if recorder is not None:
                        recorder.record()
                        if track_speed:
                            ego_speeds.append(recorder.speeds[-1][0])
                    elif track_speed:
                        ego_speeds.append(get_speed(ego))
                    if per_step_state:
                        state = self._raw_state()
                        if window is not None:
                            window.append(state)
                        if states is not None:
                            states.append(state)
                    if colliding():
                        collided = True
                        break
            count = libsumo.vehicle.getIDCount()
        except libsumo.TraCIException as exc:
            self._running = False
            raise SimulationError(
                f"SUMO failed at sim step {self._t + steps} after warm-up: {exc}."
            ) from None
        collision_step = self._t + steps - 1 if collided else -1
        self._t += steps
        if count != self.scenario.num_vehicles:
            self._running = False
            raise SimulationError(
                f"only {count} of {self.scenario.num_vehicles} vehicles are left on the ring "
                f"at sim step {self._t} after warm-up: a vehicle left the simulation."
            )

        if collided:
            reward = float(self.scenario.collision_penalty)
        elif track_speed:
            reward = float(np.mean(ego_speeds)) / self.v_max
        else:
            applied = driver_speeds[:steps]
            reward = float(np.mean(applied - np.abs(applied - base))) / self.v_max

        state = self._state()
        terminated = collided
        truncated = not collided and self._t >= self.horizon
        self._base = self._base_speed(state)
        obs = self._observation(state)
        info: dict[str, Any] = {
            "ego_id": ego,
            "sim_step": self._t,
            "trait_mu": self._driver.trait_mu,
            "advised_speed": advised,
            "driver_speed": float(driver_speeds[steps - 1]),
            "collided": collided,
        }
        if self.base_policy is not None:
            info["base_speed"] = base
        if self.return_window:
            info["window"] = self._window_array()
        if terminated or truncated:
            self._running = False
            if states is not None:
                info["states"] = self._normalised_rows(states)
            if recorder is not None:
                self._finish(info, collided, collision_step)
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        """Stop SUMO and free this process's simulation slot; safe to call again."""
        global _live_env
        if getattr(self, "_closed", True):
            return
        self._closed = True
        self._running = False
        if self._sumo_started:
            self._sumo_started = False
            with contextlib.suppress(libsumo.TraCIException):
                libsumo.close()
        if _live_env is not None and _live_env() is self:
            _live_env = None

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()

    # ----------------------------------------------------------------- public helpers

    def fleet_speeds(self) -> np.ndarray:
        """Every vehicle's speed now (m/s), in ring order from the ego."""
        get_speed = libsumo.vehicle.getSpeed
        return np.fromiter(map(get_speed, self.vehicle_ids), float, len(self.vehicle_ids))

    def ring_positions(self) -> np.ndarray:
        """Every front bumper's place along the ring now (m, in [0, L)), ego first."""
        get_distance = libsumo.vehicle.getDistance
        odometer = np.fromiter(map(get_distance, self.vehicle_ids), float)
        return np.mod(self._start + odometer, self.scenario.circumference)

    # ----------------------------------------------------------------- episode building

    def _claim_process(self) -> None:
        global _live_env
        other = _live_env() if _live_env is not None else None
        if other is not None and not other._closed:
            self._closed = True
            raise UserError(
                "another RingEnv is still open in this process and libsumo runs one "
                "simulation per process: close() it first, or use "
                "perp_cli.sim.make_vec_env for parallel environments."
            )
        _live_env = weakref.ref(self)

    def _episode_trait(self, options: dict[str, Any], rng: np.random.Generator) -> float:
        drawn = self.traits[int(rng.integers(len(self.traits)))]
        if self.driver == "perfect":
            return 0.0
        if options.get("trait_mu") is not None:
            return float(options["trait_mu"])
        if self.trait_mu is not None:
            return float(self.trait_mu)
        return drawn

    def _start_sumo(self, sumo_seed: int) -> None:
        command = network.sumo_command(self.files, self.scenario, sumo_seed)
        with _captured_stderr() as captured:
            try:
                if self._sumo_started:
                    libsumo.load(command[1:])
                else:
                    libsumo.start(command)
                    self._sumo_started = True
                failed = False
            except libsumo.TraCIException:
                failed = True
        if not failed:
            if captured.text:
                sys.stderr.write(captured.text)
            return
        if self._sumo_started:
            self._sumo_started = False
            with contextlib.suppress(libsumo.TraCIException):
                libsumo.close()
        lines = (line.strip().removeprefix("Error: ") for line in captured.text.splitlines())
        detail = "; ".join(line.rstrip(".") for line in lines if line) or "SUMO gave no reason"
        raise SimulationError(
            f"SUMO could not start on the ring ({detail}): its cached files are in "
            f"{self.files.net_file.parent}; delete them to rebuild."
        )

    def _warm_up(self, perturbed: str) -> None:
        dt = self.scenario.step_length
        total = max(self.warmup_steps, 1)

        def run_until(step: int) -> None:
            if step > done[0]:
                libsumo.simulationStep(round(step * dt, 6))
                done[0] = step

        done = [0]
        run_until(1)  # the vehicles enter on the first step
        if libsumo.vehicle.getIDCount() != self.scenario.num_vehicles:
            raise SimulationError(
                f"only {libsumo.vehicle.getIDCount()} of {self.scenario.num_vehicles} "
                "vehicles could enter the ring at t = 0: check scenario.initial_state and its gaps."
            )
        p = self.scenario.perturbation_step
        if p is not None and p < total:
            run_until(p)
            # An option, off by default: with random gaps, some seeds stay nearly uniform at
            # step 600, and one car braking to a stop early starts a wave on every seed.
            libsumo.vehicle.slowDown(perturbed, 0.0, self.scenario.perturbation_duration)
        self._window = None
        if not self._needs_window:
            run_until(total)
            return
        self._window = deque(maxlen=self.window_length)
        run_until(max(total - self.window_length, done[0]))
        for _ in range(total - done[0]):
            libsumo.simulationStep()
            self._window.append(self._raw_state())
        done[0] = total
        if not self._window:
            self._window.append(self._raw_state())

    def _configure_ego(self) -> None:
        if self.action == "none":
            return  # no advice: the ego stays the IDM human it was in warm-up
        libsumo.vehicle.setSpeedMode(self.ego_id, SPEED_MODES[self.ego_safety])
        libsumo.vehicle.setMinGap(self.ego_id, self.scenario.ego_min_gap)

    def _calibrate_fuel(self) -> float:
        co2 = sum(map(libsumo.vehicle.getCO2Emission, self.vehicle_ids))
        fuel = sum(map(libsumo.vehicle.getFuelConsumption, self.vehicle_ids))
        return fuel / co2 if co2 > 0 else float("nan")

    # ----------------------------------------------------------------- per decision

    def _raw_state(self) -> tuple[float, float, float]:
        get_speed = libsumo.vehicle.getSpeed
        get_distance = libsumo.vehicle.getDistance
        leader = self._leader_id
        headway = (
            get_distance(leader) - get_distance(self.ego_id) + self._headway_offset
        ) % self.scenario.circumference
        return get_speed(self.ego_id), get_speed(leader), headway

    def _state(self) -> tuple[float, float, float]:
        if self._window is not None:
            return self._window[-1]
        if self._states:
            return self._states[-1]
        return self._raw_state()

    def _normalised(self, state: tuple[float, float, float]) -> np.ndarray:
        v_ego, v_leader, headway = state
        s = np.array(
            [v_ego / self.v_max, v_leader / self.v_max, headway / self.scenario.circumference],
            dtype=np.float32,
        )
        return np.clip(s, 0.0, 1.0, out=s)

    def _window_array(self) -> np.ndarray:
        raw = np.asarray(self._window, dtype=np.float64)
        if len(raw) < self.window_length:
            # A warm-up shorter than the window: repeat its first state in front.
            pad = np.repeat(raw[:1], self.window_length - len(raw), axis=0)
            raw = np.concatenate([pad, raw])
        return self._normalised_rows(raw)

    def _normalised_rows(self, raw: Any) -> np.ndarray:
        scale = np.array([self.v_max, self.v_max, self.scenario.circumference])
        rows = np.asarray(raw, dtype=np.float64).reshape(-1, 3)
        return np.clip(rows / scale, 0.0, 1.0).astype(np.float32)

    def _base_speed(self, state: tuple[float, float, float]) -> float | None:
        if self.base_policy is None:
            return None
        value = _scalar(self.base_policy(self._normalised(state)), "base_policy(s)")
        return min(max(value, 0.0), self.v_max)

    def _observation(self, state: tuple[float, float, float]) -> np.ndarray:
        s = self._normalised(state)
        if not self.observe:
            return s
        parts = [s]
        if "base_speed" in self.observe:
            parts.append(np.array([self._base / self.v_max], dtype=np.float32))
        if "trait" in self.observe:
            trait = min(
                max(self._driver.trait_mu / TRAIT_SCALE, -self._trait_bound), self._trait_bound
            )
            parts.append(np.array([trait], dtype=np.float32))
        if "latent" in self.observe:
            z = np.asarray(self.trait_encoder(self._window_array()), dtype=np.float32)
            if z.size != self.latent_dim:
                raise ValueError(
                    f"trait_encoder returned {z.size} values, expected latent_dim={self.latent_dim}"
                )
            parts.append(z.reshape(self.latent_dim))
        return np.concatenate(parts)

    def _advised_speed(self, action: Any, base: float | None) -> float:
        if self.action == "none":
            return math.nan
        if self.action == "pcp":
            index = int(np.asarray(action).reshape(()))
            if not 0 <= index < PCP_LEVELS:
                raise ValueError(f"pcp action must be in 0..{PCP_LEVELS - 1}, got {index}")
            return pcp_speed(index, self.v_max)
        value = _scalar(action, f"a {self.action} action")
        if self.action == "speed":
            return min(max(value, 0.0), self.v_max)
        return min(max(base + value, 0.0), self.v_max)

    def _finish(self, info: dict[str, Any], collided: bool, collision_step: int) -> None:
        recorder = self._recorder
        speeds = np.asarray(recorder.speeds, dtype=np.float64).reshape(len(recorder), -1)
        info["metrics"] = rollout_metrics(
            speeds,
            np.asarray(recorder.co2),
            step_length=self.scenario.step_length,
            fuel_per_co2=self._fuel_per_co2,
            ego_index=0,
            collided=collided,
            collision_step=collision_step,
        )
        if self.trajectory:
            odometer = np.asarray(recorder.distances, dtype=np.float64)
            position = np.mod(self._start + odometer, self.scenario.circumference)
            info["trajectory"] = {
                "position": position.astype(np.float32),
                "speed": speeds.astype(np.float32),
                "ego_index": 0,
            }

    def _observation_space(self) -> spaces.Box:
        low, high = [0.0, 0.0, 0.0], [1.0, 1.0, 1.0]
        if "base_speed" in self.observe:
            low.append(0.0)
            high.append(1.0)
        if "trait" in self.observe:
            known = [abs(t) for t in self.traits] + [abs(self.trait_mu or 0.0)]
            self._trait_bound = max(1.0, max(known) / TRAIT_SCALE)
            low.append(-self._trait_bound)
            high.append(self._trait_bound)
        if "latent" in self.observe:
            low += [-np.inf] * self.latent_dim
            high += [np.inf] * self.latent_dim
        return spaces.Box(np.array(low, np.float32), np.array(high, np.float32), dtype=np.float32)


class _Captured:
    text = ""


@contextlib.contextmanager
def _captured_stderr():
    """SUMO writes its errors to the C-level stderr; catch them to name a start failure."""
    captured = _Captured()
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with tempfile.TemporaryFile() as sink:
            os.dup2(sink.fileno(), 2)
            try:
                yield captured
            finally:
                os.dup2(saved, 2)
                sink.seek(0)
                captured.text = sink.read().decode("utf-8", errors="replace")
    finally:
        os.close(saved)


def _no_advice(vehicle: str, speed: float) -> None:
    """The ``"none"`` action's stand-in for ``setSpeed``: the ego is left to IDM."""


def _action_space(action: str, v_max: float, residual_bound: float) -> spaces.Space:
    if action == "pcp":
        return spaces.Discrete(PCP_LEVELS)
    if action == "none":
        return spaces.Discrete(1)
    if action == "speed":
        return spaces.Box(0.0, v_max, (1,), dtype=np.float32)
    return spaces.Box(-residual_bound, residual_bound, (1,), dtype=np.float32)


def _names(observe: Sequence[str] | str) -> tuple[str, ...]:
    return (observe,) if isinstance(observe, str) else tuple(observe)


def _scalar(value: Any, what: str) -> float:
    array = np.asarray(value, dtype=np.float64)
    if array.size != 1:
        raise ValueError(f"{what} must be one number, got shape {array.shape}")
    number = float(array.reshape(()))
    if not math.isfinite(number):
        raise ValueError(f"{what} must be finite, got {number}")
    return number


def check_env_kwargs(**kwargs: Any) -> None:
    """Raise ``UserError`` for RingEnv keyword arguments that cannot work, before any SUMO.

    ``make_vec_env`` calls it in the parent so that a mistake is one sentence here rather
    than a crashed worker process.
    """
    import inspect

    known = set(inspect.signature(RingEnv.__init__).parameters) - {"self"}
    unknown = sorted(set(kwargs) - known)
    if unknown:
        raise UserError(
            f"RingEnv got unknown keyword(s) {', '.join(unknown)}: known are "
            f"{', '.join(sorted(known))}."
        )
    defaults = {
        name: p.default
        for name, p in inspect.signature(RingEnv.__init__).parameters.items()
        if name != "self"
    }
    k = {**defaults, **kwargs}

    def need(condition: bool, message: str) -> None:
        if not condition:
            raise UserError(f"RingEnv: {message}.")

    def is_int(value: Any) -> bool:
        return isinstance(value, int | np.integer) and not isinstance(value, bool)

    need(is_int(k["hold_length"]) and k["hold_length"] >= 1, "hold_length must be an int ≥ 1")
    need(is_int(k["warmup_steps"]) and k["warmup_steps"] >= 0, "warmup_steps must be an int ≥ 0")
    need(is_int(k["horizon"]) and k["horizon"] >= 1, "horizon must be an int ≥ 1")
    need(k["driver"] in ("trait", "perfect"), "driver must be 'trait' or 'perfect'")
    need(
        k["driver"] == "trait" or k["trait_mu"] is None,
        "trait_mu is for driver='trait' (a perfect driver has no offset)",
    )
    need(k["trait_mu"] is None or math.isfinite(float(k["trait_mu"])), "trait_mu must be finite")
    need(len(tuple(k["traits"])) > 0, "traits must list at least one trait_mu")
    need(
        k["ego_safety"] in (None, *SPEED_MODES),
        "ego_safety must be 'sumo', 'reference', 'off' or None",
    )
    need(
        k["action"] in ("pcp", "speed", "residual", "none"),
        "action must be 'pcp', 'speed', 'residual' or 'none'",
    )
    observe = _names(k["observe"])
    bad = [name for name in observe if name not in EXTRAS]
    need(not bad, f"observe may hold {', '.join(EXTRAS)}, not {', '.join(map(str, bad))}")
    need(len(set(observe)) == len(observe), "observe lists an extra twice")
    need(
        k["base_policy"] is not None or (k["action"] != "residual" and "base_speed" not in observe),
        "action='residual' and observe 'base_speed' need a base_policy",
    )
    need(k["base_policy"] is None or callable(k["base_policy"]), "base_policy must be callable")
    need(
        "latent" not in observe or callable(k["trait_encoder"]),
        "observe 'latent' needs a trait_encoder(window) -> z",
    )
    need(is_int(k["latent_dim"]) and k["latent_dim"] >= 1, "latent_dim must be an int ≥ 1")
    need(is_int(k["window_length"]) and k["window_length"] >= 1, "window_length must be an int ≥ 1")
    need(k["reward"] in ("speed", "paper"), "reward must be 'speed' or 'paper'")
    need(
        isinstance(k["residual_bound"], int | float) and k["residual_bound"] > 0,
        "residual_bound must be a number > 0",
    )
    need(k["record"] in ("ego", "all"), "record must be 'ego' or 'all'")
    need(not k["trajectory"] or k["record"] == "all", "trajectory=True needs record='all'")
    need(
        k["scenario"] is None or isinstance(k["scenario"], ScenarioConfig),
        "scenario must be a perp_cli.config.ScenarioConfig",
    )
    if k["scenario"] is not None:
        # A start that does not fit the ring is one sentence here, not a failed reset in a
        # worker process (the geometry raises UserError; the rng is only used by "random").
        network.initial_positions(k["scenario"], np.random.default_rng(0))
