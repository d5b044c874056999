"""``RingEnv``: the PeRP ring road on SUMO as a gymnasium environment (``perp/Ring-v0``).

One ``reset`` builds an episode — 40 standing vehicles (by default the authors' two packed
platoons), then a warm-up of pure IDM out of which stop-and-go waves grow — and one ``step``
is one advice held for ``hold_length`` sim steps while the driver's noise is redrawn every
0.1 s (design §1–3). The observation returned is the one at the end of the hold.

The env is split by concern: ``options`` (the validated arguments), ``mdp`` (the decision
problem, written once for a batch: what an action means, what is observed and rewarded,
how a seed becomes an episode; this env is its batch of one), ``driver``, ``sumo_ring``
(the episode in SUMO: build, warm up, hold an advice, read the ring), ``sumo`` (libsumo's
one simulation per process, TraCI's for any env beyond it), ``network`` (the ring's files
and start) and ``metrics``; the drawing of ``render`` is ``perp_cli.viz.ring``; this module
is the gymnasium reset/step loop. Nothing here imports the CLI.
"""

from __future__ import annotations

import contextlib
import math
from typing import Any

import gymnasium
import numpy as np
from gymnasium.error import ClosedEnvironmentError, ResetNeeded

from perp_cli.errors import SimulationError, UserError
from perp_cli.sim.mdp import (
    Observation,
    State,
    advice_for,
    base_advice,
    draw_episode,
    reward_for,
)
from perp_cli.sim.options import (
    EXTRAS,
    RESIDUAL_BOUND,
    SPEED_MODES,
    EnvOptions,
    check_env_kwargs,
)
from perp_cli.sim.sumo import check_display, libsumo, sumo_binary
from perp_cli.sim.sumo_ring import SumoRing

__all__ = [
    "EXTRAS",
    "RENDER_MODES",
    "RESIDUAL_BOUND",
    "SPEED_MODES",
    "EnvClosed",
    "EpisodeNotRunning",
    "RingEnv",
    "check_env_kwargs",
    "libsumo",
]


#: ``render_mode`` values: sumo-gui's window, or frames drawn headless (``perp_cli.viz.ring``).
RENDER_MODES: tuple[str, ...] = ("human", "rgb_array")


class EpisodeNotRunning(UserError, ResetNeeded):
    """``step()`` with no episode running: call ``reset()`` first."""


class EnvClosed(UserError, ClosedEnvironmentError):
    """``reset()`` or ``step()`` after ``close()``."""


class RingEnv(gymnasium.Env):
    """The ring road with one advised, imperfect driver (design §1–4, §6).

    ## Description
    A single-lane ring (``scenario.circumference`` 640 m, ``scenario.num_vehicles`` 40).
    Every car but the ego follows SUMO's IDM. The ego's driver is told a speed (the
    advice) and drives advice + a Gaussian offset ``N(trait_mu, 1)`` redrawn every sim step
    (``driver="trait"``), or the advice exactly (``"perfect"``). Start
    (``scenario.initial_state``): ``"platoons"`` by default, the authors' — every vehicle
    standing, half packed from the start of arc 0 with the ego at its rear, half from the
    start of the opposite arc, front bumpers ``length + minGap + 0.1`` m apart
    (``network.initial_positions``). The first ``warmup_steps`` sim steps are pure IDM for
    everyone (the ego with the human vType); the platoons spread into stop-and-go waves that
    differ per seed through SUMO's per-vehicle speed factors (``speedDev``). ``"random"`` /
    ``"uniform"`` gaps and one human braking to a stop at ``scenario.perturbation_step``
    (off by default) are options.

    ## Action Space
    ``action="pcp"``: ``Discrete(18)``, advice ``i · v_max / 17``. ``"speed"``:
    ``Box(0, v_max, (1,))``, the advice itself. ``"residual"``: ``Box(-b, b, (1,))``,
    ``b = residual_bound`` (6 m/s), advice ``clip(base_policy(s) + residual, 0, v_max)``
    with ``base_policy`` called once per decision on the 3-d state at the decision.
    ``"none"``: ``Discrete(1)``, no advice at all — the ego keeps driving IDM with the
    human vType (its minGap and speed mode untouched) and the trait does not apply (the
    ``human`` baseline). After warm-up an advised ego has ``scenario.ego_min_gap`` and the
    speed mode ``SPEED_MODES[ego_safety]``. An action outside the space raises
    ``gymnasium.error.InvalidAction``.

    ## Observation Space
    ``Box`` float32: ``s = (v_ego/v_max, v_leader/v_max, headway/circumference)`` with
    ``v_max = scenario.max_speed`` (35 m/s) and headway the bumper-to-bumper gap to the
    leader, each clipped to [0, 1] (the paper's normalisation; the reference code's further
    map to [-1, 1] is not applied), then the ``observe`` extras in the order ``base_speed``
    (``base_policy(s)/v_max`` in [0, 1]), ``trait`` (``trait_mu/5``), ``latent``
    (``trait_encoder(window)``, unbounded).

    ## Rewards
    The mean over the decision's sim steps of a per-step reward ÷ v_max: ``v_ego`` for
    ``"pcp"``/``"speed"`` and for ``"residual"`` with ``reward="speed"``;
    ``a_driver − |a_driver − a_base|`` for ``"residual"`` with ``reward="paper"``. A
    collision's decision earns ``scenario.collision_penalty``.

    ## Episode End
    ``terminated`` on a collision anywhere on the ring (SUMO reports it on the first step
    of contact only, so every sim step is checked). ``truncated`` when ``horizon`` sim steps
    after warm-up are done (the last hold is shortened if ``horizon`` is not a multiple of
    the hold). Fewer than ``num_vehicles`` cars on the ring is a ``SimulationError``, never
    a quiet end.

    ## Info
    Every step: ``ego_id``, ``sim_step`` (sim steps since warm-up ended), ``trait_mu``,
    ``advised_speed``, ``driver_speed`` (the speed the driver commanded on the hold's last
    sim step), ``collided``, and ``base_speed`` (this decision's base advice) when a
    ``base_policy`` is set; ``window`` (the last ``window_length`` sim-step states, (T, 3)
    float32) with ``return_window``. At the episode's end, with ``record="all"``,
    ``metrics`` (``perp_cli.sim.metrics.rollout_metrics``) and, with ``trajectory``,
    ``trajectory`` = {"position": (H, N) float32 metres along the ring in
    [0, circumference), "speed": (H, N) float32, "ego_index": 0}; with ``record_states``,
    ``states``, every sim step's state after warm-up, (H, 3) float32, and ``commands``,
    the speed the driver commanded at each of those steps, (H,) (``FOLLOW_IDM``, −1, where
    a distracted driver left the car to IDM).

    ## Seeding
    ``reset(seed=s)`` expands ``s`` with ``numpy.random.SeedSequence`` into SUMO's
    ``--seed`` (hence the vehicles' speed factors), the random initial gaps and the
    perturbed car (when those options are on), the driver's noise and the trait draw;
    ``reset()`` with no seed continues from the env's own generator. The episode's trait
    is ``options["trait_mu"]`` if given, else the ``trait_mu`` attribute if not None, else
    drawn uniformly from ``traits``; a perfect driver's is always 0.

    ## Arguments
    ``RingEnv(**kwargs)`` or ``RingEnv(options)``: the fields of
    ``perp_cli.sim.options.EnvOptions`` — ``hold_length`` (δ), ``warmup_steps``,
    ``horizon``, ``driver``, ``trait_mu``, ``traits``, ``ego_safety``, ``action``,
    ``base_policy``, ``observe``, ``trait_encoder``, ``latent_dim``, ``window_length``,
    ``reward``, ``residual_bound``, ``record``, ``return_window``, ``trajectory``,
    ``scenario``, ``record_states``; and ``render_mode`` (below). A value that cannot work
    is a ``UserError`` before any SUMO starts.

    ## Simulations in one process
    SUMO starts at the first ``reset()``, not in the constructor. libsumo runs one
    simulation per process, inside it: the first env to reset while libsumo is free gets
    it (``backend == "libsumo"``, every call in-process: what training and evals run on,
    one env per worker process). An env that resets while another holds libsumo, or one
    with ``render_mode="human"``, starts a ``sumo`` (``sumo-gui``) process of its own and
    talks to it over TraCI under a label of its own (``backend == "traci"``): same SUMO,
    same numbers, any number of envs side by side, each an independent simulation — at the
    cost of a socket round trip per SUMO call: on the 2-core machine about 4× slower per
    sim step with ``record="ego"`` (4 calls a step) and 15× with ``record="all"`` (45),
    plus a fraction of a second to start the process (``python bench/traci_vs_libsumo.py``
    prints both backends side by side). For fast parallel envs use
    processes (``perp_cli.sim.make_vec_env``). ``close()`` frees libsumo for the next env.
    ``reset()`` or ``step()`` after ``close()`` raises ``EnvClosed``
    (``gymnasium.error.ClosedEnvironmentError``); ``step()`` with no episode running,
    ``EpisodeNotRunning`` (``gymnasium.error.ResetNeeded``).

    ## Rendering
    ``render_mode="rgb_array"``: ``render()`` returns the ring drawn headless as an
    (H, W, 3) uint8 array of fixed shape — every car at its place, coloured by its speed,
    the advised car ringed, its last advice and its driver's command written beside it
    (``perp_cli.viz.ring``; for gymnasium's ``RecordVideo``). ``"human"``: the simulation
    runs in sumo-gui (the advised car red) and ``render()`` returns None; without sumo-gui
    or without a display the constructor says so in one sentence (``UserError``).
    ``perp replay`` draws the same frames from an eval's stored trajectories.

    ## Version History
    * v0 (``perp/Ring-v0``): the ring of design §1; results change only with a bump of
      the ``env`` code version (``perp_cli/store/code_versions.json``), which is in every
      artifact id made with the env. The fleet's CO2 and fuel (``record="all"``) follow
      the ``emissions`` code version instead, which only evals hold: since emissions v1
      the CO2 rate is SUMO's per-arc sum (design §6.2).
    """

    # gymnasium's class attribute; render_fps: a recording's frame rate (RecordVideo records
    # one frame per decision, so 10 plays a δ = 20 episode 20× faster than it ran).
    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 10}  # noqa: RUF012

    def __init__(
        self, options: EnvOptions | None = None, render_mode: str | None = None, **kwargs: Any
    ) -> None:
        super().__init__()
        if options is not None and kwargs:
            raise UserError("RingEnv takes EnvOptions or keyword arguments, not both.")
        if options is None:
            options = EnvOptions.of(**kwargs)
        if options.scenario.advised != 1:
            raise UserError(
                f"RingEnv advises one car; scenario.advised = {options.scenario.advised} is "
                "the multi-agent RingParallelEnv's (perp_cli.sim.RingParallelEnv)."
            )
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise UserError(
                f"RingEnv: render_mode {render_mode!r} is not one of {', '.join(RENDER_MODES)}."
            )
        if render_mode == "human":
            sumo_binary(gui=True)  # a sentence now, not a dead sumo-gui at the first reset
            check_display()
        self.render_mode = render_mode
        self.options = options
        self.scenario = options.scenario
        # Mutable: the trait of every later episode (train-pcp cycles it per worker).
        self.trait_mu = options.trait_mu
        self.v_max = options.v_max

        self._advice = advice_for(options)
        self._observation = Observation(options)
        self._reward = reward_for(options)
        self.action_space = self._advice.space
        self.observation_space = self._observation.space
        self._needs_window = options.return_window or "latent" in options.observe
        self._running = False
        self._started = False  # an episode was built: render() has a ring to draw
        self._last_advice: tuple[float, float] | None = None  # (advised, commanded) m/s
        # SUMO starts at the first reset, on libsumo if this process's is free, else TraCI.
        self._ring = SumoRing(options, gui=render_mode == "human")
        self.files = self._ring.files
        self.vehicle_ids = self._ring.vehicle_ids
        self.ego_id = self._ring.ego_id

    # ----------------------------------------------------------------- gymnasium API

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if self._ring.sim.closed:
            raise EnvClosed("this RingEnv is closed: create a new one to simulate again.")
        super().reset(seed=seed)
        entropy = seed if seed is not None else int(self.np_random.integers(0, 2**63))
        chosen = (options or {}).get("trait_mu")
        draw = draw_episode(self.options, entropy, chosen if chosen is not None else self.trait_mu)
        self._driver = draw.driver
        self._running = False
        ring = self._ring
        ring.build(draw, advised=self._advice.applies, keep_window=self._needs_window)
        self._start = draw.positions
        self._t = 0
        self._states: list[State] | None = [] if self.options.record_states else None
        # The driver's every command beside the states (FOLLOW_IDM where IDM drove).
        self._commands: list[np.ndarray] = []
        self._recorder, self._fuel_per_co2 = None, 0.0
        if self.options.record == "all":
            self._recorder, self._fuel_per_co2 = ring.recorder()
        self._running = True
        self._started = True
        self._last_advice = None
        if self.render_mode == "human":
            # sumo-gui draws every car yellow: the advised one in red.
            ring.api.vehicle.setColor(self.ego_id, (255, 0, 0, 255))

        obs = self._decide(self._state())
        info = {
            "ego_id": self.ego_id,
            "sim_step": 0,
            "trait_mu": self._driver.trait_mu,
        }
        if self.options.base_policy is not None:
            info["base_speed"] = self._base
        if self.options.return_window:
            info["window"] = self._window_array()
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self._running:
            if self._ring.sim.closed:
                raise EnvClosed("this RingEnv is closed: create a new one to simulate again.")
            raise EpisodeNotRunning(
                "the episode is over or never began: call reset() before step()."
            )
        base = self._base
        advised = self._advice.speed(action, base)
        n = min(self.options.hold_length, self.options.horizon - self._t)
        driver_speeds = self._driver.speeds(advised, n, self._decision_state)
        try:
            speeds, steps, collided = self._ring.hold(
                driver_speeds[None],
                self._t,
                self._reward.reads,
                self._states,
                self._recorder,
            )
        except SimulationError:
            self._running = False
            raise
        if self._states is not None:
            self._commands.append(driver_speeds[:steps])
        collision_step = self._t + steps - 1 if collided else -1
        self._t += steps

        if collided:
            reward = float(self.scenario.collision_penalty)
        else:
            read = np.asarray(speeds) if self._reward.reads else None
            bases = np.array([math.nan if base is None else base])
            drove = driver_speeds[None, :steps]
            reward = float(self._reward(read, drove, np.array([steps]), bases)[0])

        terminated = collided
        truncated = not collided and self._t >= self.options.horizon
        obs = self._decide(self._state())
        info: dict[str, Any] = {
            "ego_id": self.ego_id,
            "sim_step": self._t,
            "trait_mu": self._driver.trait_mu,
            "advised_speed": advised,
            "driver_speed": float(driver_speeds[steps - 1]),
            "collided": collided,
        }
        self._last_advice = (float(advised), info["driver_speed"])
        if self.options.base_policy is not None:
            info["base_speed"] = base
        if self.options.return_window:
            info["window"] = self._window_array()
        if terminated or truncated:
            self._running = False
            if self._states is not None:
                info["states"] = self._observation.normalise_rows(self._states)
                info["commands"] = np.concatenate(self._commands)
            info |= self._ring.episode_metrics(
                self._recorder, self._fuel_per_co2, collided, collision_step
            )
        return obs, reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """The ring now: with ``render_mode="rgb_array"`` an (H, W, 3) uint8 frame of fixed
        shape (``perp_cli.viz.ring.FRAME_SHAPE``); with ``"human"`` None (sumo-gui draws
        every step itself); with no render mode, None and gymnasium's warning."""
        if self.render_mode is None:
            gymnasium.logger.warn(
                "RingEnv.render() without a render_mode: make the env with "
                'render_mode="rgb_array" (frames) or "human" (sumo-gui).'
            )
            return None
        if self.render_mode == "human":
            return None
        if self._ring.sim.closed:
            raise EnvClosed("this RingEnv is closed: create a new one to simulate again.")
        if not self._started:
            raise EpisodeNotRunning("nothing to draw yet: call reset() before render().")
        from perp_cli.viz.ring import RingFrame, draw_ring

        advised, commanded = self._last_advice or (None, None)
        return draw_ring(
            RingFrame(
                positions=self.ring_positions(),
                speeds=self.fleet_speeds(),
                ego_index=0,
                circumference=self.scenario.circumference,
                # the lane's limit: on this ring free flow is about half of it (yellow-green)
                speed_scale=self.scenario.lane_speed_limit,
                scale_label="(the lane's limit)",
                time_s=self._t * self.scenario.step_length,
                advised_speed=advised,
                driver_speed=commanded,
                title=f"perp/Ring-v0, δ = {self.options.hold_length}, driver trait "
                f"{self._driver.trait_mu:+g} m/s",
            )
        )

    def close(self) -> None:
        """Stop SUMO and free what it held (libsumo's slot, a TraCI process); idempotent."""
        self._running = False
        ring = getattr(self, "_ring", None)  # None when __init__ failed before it
        if ring is not None:
            ring.sim.close()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()

    # ----------------------------------------------------------------- public helpers

    @property
    def backend(self) -> str | None:
        """``"libsumo"`` or ``"traci"``: how this env talks to SUMO (None before a reset)."""
        return self._ring.sim.backend

    def fleet_speeds(self) -> np.ndarray:
        """Every vehicle's speed now (m/s), in ring order from the ego."""
        return self._ring.fleet_speeds()

    def ring_positions(self) -> np.ndarray:
        """Every front bumper's place along the ring now (m, in [0, L)), ego first."""
        return self._ring.ring_positions()

    # ----------------------------------------------------------------- per decision

    def _state(self) -> State:
        if self._ring.windows is not None:
            return self._ring.windows[0][-1]
        if self._states:
            return self._states[-1]
        return self._ring.raw_state()

    def _window_array(self) -> np.ndarray:
        return self._observation.window(self._ring.windows[0])

    def _decide(self, state: State) -> np.ndarray:
        """The observation of ``state``, the decision's base advice and driver state."""
        states = np.array([state])
        base = base_advice(self.options, self._observation, states)
        self._base = None if self.options.base_policy is None else float(base[0])
        self._decision_state = state
        traits = np.array([self._driver.trait_mu])
        return self._observation(states, base, traits, lambda _: self._window_array())[0]
