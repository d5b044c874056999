"""One person's drive on the ring, step by step and in real time (design §12.1).

``DriveSession`` holds the episode: a ``RingEnv`` whose advised car the person drives (a
``perfect`` driver with hold length 1, so that the env applies the person's command with
``setSpeed`` every sim step, under the ego's speed mode of ``scenario.ego_safety``), built
and warmed up as every eval episode is (``eval.warmup_steps`` of IDM: the waves are there
when the person takes the wheel). The keys the page holds change the commanded speed by
``command_rate`` m/s per second of sim time (Space: 0 at once); the advisor
(``advice.DriveAdvisor``) gives its advice before each step. Every step's row is kept for
the recording, and the ring's positions and speeds every ``ring_stride`` steps.

``drive`` paces the steps at ``step_length / speed`` seconds of wall time each against one
clock started at the first step (a late step is caught up, so no drift accumulates) and
hands each step's state to the page; ``step`` alone runs one (tests and the counterpart).
It never reads the store: ``recording`` writes what it hands over.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from perp_cli.drive.advice import DriveAdvisor
from perp_cli.drive.recording import RING_TYPES, STEP_TYPES

#: What each key the page sends does (``press``).
KEYS: tuple[str, ...] = ("up", "down", "brake")


@dataclass(frozen=True)
class DriveSettings:
    """How a drive runs: its episode, its pace and its keys."""

    episode_seed: int
    warmup_steps: int
    #: The longest drive, in seconds of sim time (the page's #finish ends it sooner).
    duration_s: float = 300.0
    #: Sim time per wall time: 1 is real time.
    speed: float = 1.0
    #: m/s per second of sim time an arrow key held changes the commanded speed by.
    command_rate: float = 2.0
    #: Every how many sim steps the ring's positions and speeds are recorded.
    ring_stride: int = 10


@dataclass
class _Columns:
    steps: dict[str, list] = field(default_factory=lambda: {n: [] for n in STEP_TYPES})
    ring: dict[str, list] = field(default_factory=lambda: {n: [] for n in RING_TYPES})

    def take(self) -> tuple[dict[str, list], dict[str, list]]:
        steps, ring = self.steps, self.ring
        self.steps = {n: [] for n in STEP_TYPES}
        self.ring = {n: [] for n in RING_TYPES}
        return steps, ring


class DriveSession:
    """See the module docstring. ``end`` is None while the drive goes on, then why it
    ended (a key of ``recording.ENDS``)."""

    def __init__(self, scenario, advisor: DriveAdvisor, settings: DriveSettings) -> None:
        from perp_cli.sim import RingEnv

        self.scenario = scenario
        self.advisor = advisor
        self.settings = settings
        self.dt = float(scenario.step_length)
        self.horizon = max(1, round(settings.duration_s / self.dt))
        window = advisor.window_length
        self.env = RingEnv(
            action="speed",
            driver="perfect",
            hold_length=1,
            warmup_steps=settings.warmup_steps,
            horizon=self.horizon,
            return_window=window is not None,
            window_length=window or 20,
            scenario=scenario,
        )
        self.end: str | None = None
        self.t = 0
        self.held: set[str] = set()
        self._columns = _Columns()
        self._offsets: deque[float] = deque(maxlen=window or 20)
        self._clock: float | None = None

    # ----------------------------------------------------------------- the episode

    def start(self) -> None:
        """Build the episode and warm it up: the state when the person takes the wheel."""
        obs, info = self.env.reset(seed=self.settings.episode_seed)
        self._observe(obs, info)
        self.commanded = float(self.speeds[0])  # the car keeps its speed until a key says
        self.advisor.advise(0, self.obs, self.window)

    def _observe(self, obs: np.ndarray, info: dict) -> None:
        self.obs, self.window = obs, info.get("window")
        self.positions = self.env.ring_positions()
        self.speeds = self.env.fleet_speeds()
        length, circumference = self.scenario.vehicle_length, self.scenario.circumference
        self.gap = float((self.positions[1] - self.positions[0] - length) % circumference)

    def press(self, key: str, pressed: bool) -> None:
        """A key of ``KEYS`` held (or let go) on the page."""
        if key in KEYS:
            (self.held.add if pressed else self.held.discard)(key)

    def stop(self, end: str) -> None:
        """End the drive (the first reason given stays)."""
        if self.end is None:
            self.end = end

    def step(self, wall_s: float = math.nan) -> None:
        """One sim step: the command from the keys, the advice, SUMO, the row."""
        rate = self.settings.command_rate * self.dt
        if "brake" in self.held:
            self.commanded = 0.0
        elif "up" in self.held and "down" not in self.held:
            self.commanded += rate
        elif "down" in self.held and "up" not in self.held:
            self.commanded -= rate
        self.commanded = min(max(self.commanded, 0.0), float(self.scenario.max_speed))
        advice = self.advisor.advise(self.t, self.obs, self.window)
        obs, _, terminated, truncated, info = self.env.step(np.array([self.commanded], np.float32))
        self.t += 1
        self._observe(obs, info)
        if advice is not None:
            self._offsets.append(self.commanded - advice)
        self._record(advice, wall_s)
        if terminated:
            self.stop("collision")
        elif truncated:
            self.stop("duration")

    def _record(self, advice: float | None, wall_s: float) -> None:
        steps = self._columns.steps
        row = {
            "step": self.t,
            "time_s": round(self.t * self.dt, 6),
            "wall_s": wall_s,
            "advice": math.nan if advice is None else float(advice),
            "commanded": self.commanded,
            "ego_speed": float(self.speeds[0]),
            "gap": self.gap,
            "leader_speed": float(self.speeds[1]),
            "ring_speed": float(np.mean(self.speeds)),
            "brake": "brake" in self.held,
        }
        for name, value in row.items():
            steps[name].append(value)
        if self.t % self.settings.ring_stride == 0:
            ring = self._columns.ring
            n = len(self.speeds)
            ring["step"] += [self.t] * n
            ring["vehicle"] += list(range(n))
            ring["position"] += self.positions.tolist()
            ring["speed"] += self.speeds.tolist()

    def take_rows(self) -> tuple[dict[str, list], dict[str, list]]:
        """The rows since the last call (steps, ring samples), for the recording."""
        return self._columns.take()

    def close(self) -> None:
        self.env.close()

    # ----------------------------------------------------------------- the page's view

    def style(self) -> str | None:
        """The person's style so far: their mean offset from the advice over the last
        steps, and PeRP's DTI latent of the same window."""
        if not self._offsets:
            return None
        offset, steps = float(np.mean(self._offsets)), len(self._offsets)
        text = f"{offset:+.1f} m/s against the advice (last {steps} steps)"
        if self.advisor.latent is not None:
            z = ", ".join(f"{v:+.2f}" for v in self.advisor.latent)
            text += f"; the DTI reads z = ({z})"
        return text

    def state(self) -> dict:
        """What the page draws of the step just done (``sent_ms``: when, for the latency)."""
        advice = self.advisor.advice
        return {
            "type": "state",
            "step": self.t,
            "time_s": round(self.t * self.dt, 3),
            "positions": [round(p, 2) for p in self.positions.tolist()],
            "speeds": [round(v, 2) for v in self.speeds.tolist()],
            "advice": None if advice is None else round(advice, 2),
            "commanded": round(self.commanded, 2),
            "ego_speed": round(float(self.speeds[0]), 2),
            "gap": round(self.gap, 1),
            "leader_speed": round(float(self.speeds[1]), 2),
            "braking": "brake" in self.held,
            "style": self.style(),
            "end": self.end,
            "sent_ms": time.time() * 1000.0,
        }

    # ----------------------------------------------------------------- in real time

    async def drive(self, on_state: Callable[[dict], None], on_second: Callable[[], None]) -> None:
        """Step in real time × ``speed`` until ``end`` is set; ``on_state`` gets every
        step's state, ``on_second`` is called once per second of wall time (the recording's
        flush)."""
        loop = asyncio.get_running_loop()
        period = self.dt / self.settings.speed
        start = loop.time()
        flushed = start
        while self.end is None:
            delay = start + (self.t + 1) * period - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            elif self.t % 10 == 0:
                await asyncio.sleep(0)  # behind: catch up, but let keys and the page in
            if self.end is not None:
                break
            self.step(wall_s=loop.time() - start)
            on_state(self.state())
            if loop.time() - flushed >= 1.0:
                flushed += 1.0
                on_second()


def simulate(
    scenario, advisor: DriveAdvisor, settings: DriveSettings, driver: str, driver_params, steps: int
) -> dict[str, list]:
    """The drive's episode (the same seed and warm-up) for ``steps`` sim steps with a
    simulated driver in the person's seat: the model ``driver`` (trait 0 where it has one)
    turning the same advisor's advice into commands, or, with no advice, IDM (the
    ``human`` baseline). Its rows: step, time, advice, command, ego and ring speed."""
    from perp_cli.sim import RingEnv
    from perp_cli.sim.driver import DRIVERS

    advisor.reset()
    window = advisor.window_length
    advised = advisor.policy != "none"
    env = RingEnv(
        action="speed" if advised else "none",
        driver=driver,
        driver_params=driver_params,
        trait_mu=0.0 if DRIVERS[driver].uses_trait else None,
        hold_length=1,
        warmup_steps=settings.warmup_steps,
        horizon=max(1, steps),
        return_window=window is not None,
        window_length=window or 20,
        scenario=scenario,
    )
    rows: dict[str, list] = {n: [] for n in ("step", "time_s", "advice", "commanded")}
    rows |= {"ego_speed": [], "ring_speed": []}
    try:
        obs, info = env.reset(seed=settings.episode_seed)
        for t in range(steps):
            advice = advisor.advise(t, obs, info.get("window"))
            action = np.array([advice], np.float32) if advised else 0
            obs, _, terminated, _, info = env.step(action)
            speeds = env.fleet_speeds()
            rows["step"].append(t + 1)
            rows["time_s"].append(round((t + 1) * float(scenario.step_length), 6))
            rows["advice"].append(math.nan if advice is None else float(advice))
            rows["commanded"].append(float(info["driver_speed"]) if advised else math.nan)
            rows["ego_speed"].append(float(speeds[0]))
            rows["ring_speed"].append(float(np.mean(speeds)))
            if terminated:
                break
    finally:
        env.close()
    return rows
