"""The advised human driver of design §2: ``a_driver = clip(a_advised + k, 0, v_max)``.

The paper's driver (``trait``): ``k ~ N(trait_mu, σ)`` drawn anew for every 0.1 s sim step
from the episode's seeded generator, σ = ``driver.offset_std`` (the paper's 1 m/s);
``trait_mu`` stays fixed for the episode. A perfect driver (``k = 0``) is the PC assumption.
The others are the paper's future work (1), drivers as people drive (design §2.2): one who
reacts late (``reaction``), whose offset wanders slowly instead of flickering
(``correlated``), who now and then stops listening (``distracted``), or whose style changes
within the episode (``drifting``). Pure numpy (and scipy's filter): this module never
touches SUMO.

A driver model is one class here, registered in ``DRIVERS`` under the name that the env's
``driver`` option (and the configs' ``driver`` keys) take. It is asked once per decision
for the speeds it commands over the hold, given the advice and the state at the decision,
so a model may depend on the state (how fast the car goes, how close its leader is) and on
what it did before (one instance drives one car for one episode), not only add noise.
``RingEnv`` asks its one driver; the twin asks one per ring (``drive``): a new model needs
no edit in either. A command of ``FOLLOW_IDM`` hands the car back to its car-following
model for that sim step, as SUMO's ``setSpeed(-1)`` does; the twin copies it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.signal import lfilter

from perp_cli.config import DRIVER_PARAMETERS, TRAITS, DriverConfig
from perp_cli.names import DRIVER_MODELS

#: The paper's offset standard deviation (m/s) around the trait's mean (§III-A); the
#: ``driver.offset_std`` key's default.
OFFSET_STD = DriverConfig().offset_std
#: A command meaning "drive as IDM would": SUMO's own value for ``setSpeed`` to give the car
#: back to its car-following model (with its own vType, the ego's minGap included).
FOLLOW_IDM = -1.0


class DriverModel:
    """One episode's driver: the speeds it commands under a held advice.

    ``trait_mu`` is the driver's trait now (the mean offset from the advice, m/s); a model
    with ``uses_trait = False`` has none and reports 0. ``rng`` is the episode's driver
    stream (``perp_cli.sim.mdp.draw_episode``): a model draws its noise from it alone.
    ``params`` are the ``[driver]`` keys (the model reads those in ``parameters``),
    ``step_length`` the sim step (s), ``traits`` the traits the episode draws from.
    """

    #: Whether the trait applies: False makes the env refuse a ``trait_mu`` and report 0.
    uses_trait = True
    #: The ``[driver]`` keys this model reads (``config.DRIVER_PARAMETERS`` of its name).
    parameters: tuple[str, ...] = ()

    def __init__(
        self,
        trait_mu: float,
        rng: np.random.Generator,
        max_speed: float,
        params: DriverConfig | None = None,
        step_length: float = 0.1,
        traits: Sequence[float] = TRAITS,
    ) -> None:
        self.trait_mu = float(trait_mu) if self.uses_trait else 0.0
        self.max_speed = float(max_speed)
        self.params = params or DriverConfig()
        self.dt = float(step_length)
        self.traits = tuple(traits)
        self._rng = rng

    def speeds(
        self, advised_speed: float, n: int, state: tuple[float, float, float] | None = None
    ) -> np.ndarray:
        """The speeds (m/s) commanded over the next ``n`` sim steps of one held advice
        (``FOLLOW_IDM`` where IDM drives); ``state`` is (v_ego, v_leader, headway) at the
        decision (m/s, m)."""
        raise NotImplementedError

    def steps(self, seconds: float) -> int:
        """``seconds`` in sim steps (at least 1)."""
        return max(1, round(seconds / self.dt))


class TraitDriver(DriverModel):
    """The paper's driver: the advice plus ``N(trait_mu, offset_std)`` redrawn every sim step."""

    parameters = ("offset_std",)

    def offsets(self, n: int) -> np.ndarray:
        """``k`` for each of the next ``n`` sim steps."""
        return self._rng.normal(self.trait_mu, self.params.offset_std, n)

    def speeds(self, advised_speed, n, state=None):
        return np.clip(advised_speed + self.offsets(n), 0.0, self.max_speed)


class PerfectDriver(TraitDriver):
    """The PC assumption: the advice exactly (``k = 0``)."""

    uses_trait = False
    parameters = ()

    def offsets(self, n: int) -> np.ndarray:
        return np.zeros(n)


class ReactionDriver(TraitDriver):
    """Acts on an advice only ``reaction_time`` seconds after it is given: until then it
    drives the advice before (with its offset), and before the first advice reaches it the
    speed it had when advice began. A reaction time of 0 is the paper's driver, draw for draw."""

    parameters = ("offset_std", "reaction_time")

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._delay = round(self.params.reaction_time / self.dt)
        #: The advice each of the next ``_delay`` sim steps acts on (NaN: none yet).
        self._pending: np.ndarray | None = None
        self._first_speed = 0.0

    def speeds(self, advised_speed, n, state=None):
        if self._pending is None:
            self._pending = np.full(self._delay, math.nan)
            self._first_speed = float(state[0]) if state is not None else float(advised_speed)
        acted = np.concatenate([self._pending, np.full(n, float(advised_speed))])
        self._pending = acted[n:]
        acted = acted[:n]
        commands = np.clip(acted + self.offsets(n), 0.0, self.max_speed)
        return np.where(np.isnan(acted), self._first_speed, commands)


class CorrelatedDriver(TraitDriver):
    """The trait's offset with Ornstein–Uhlenbeck noise: the offset around ``trait_mu``
    decays with ``correlation_time`` and has the stationary std ``offset_std``, so a driver
    who is 1 m/s fast now is still fast a second later (the paper's white noise is the limit
    of a correlation time of 0)."""

    parameters = ("offset_std", "correlation_time")

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        tau = self.params.correlation_time
        self._decay = math.exp(-self.dt / tau) if tau > 0 else 0.0
        self._deviation: float | None = None

    def offsets(self, n: int) -> np.ndarray:
        std = self.params.offset_std
        if self._deviation is None:  # the first step's past, drawn from the stationary law
            self._deviation = std * float(self._rng.standard_normal())
        a = self._decay
        shocks = std * math.sqrt(1.0 - a * a) * self._rng.standard_normal(n)
        # x_t = a·x_{t−1} + shock_t, carried over from the last hold by the filter's state.
        deviation, _ = lfilter([1.0], [1.0, -a], shocks, zi=[a * self._deviation])
        self._deviation = float(deviation[-1])
        return self.trait_mu + deviation


class DistractedDriver(TraitDriver):
    """The paper's driver who, ``distraction_rate`` times a minute on average (Poisson
    onsets), ignores advice for ``distraction_duration`` seconds and drives as IDM would
    (``FOLLOW_IDM``); its offset is drawn every step all the same, so its stream does not
    depend on when it looks away."""

    parameters = ("offset_std", "distraction_rate", "distraction_duration")

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._onset = self.params.distraction_rate / 60.0 * self.dt
        self._length = self.steps(self.params.distraction_duration)
        self._left = 0  # sim steps of the current distraction still to come

    def speeds(self, advised_speed, n, state=None):
        commands = super().speeds(advised_speed, n, state)
        draws = self._rng.random(n)
        for t in range(n):
            if self._left == 0 and draws[t] < self._onset:
                self._left = self._length
            if self._left > 0:
                commands[t] = FOLLOW_IDM
                self._left -= 1
        return commands


class DriftingDriver(TraitDriver):
    """The paper's driver whose trait switches once, to another of the episode's traits, at
    a sim step drawn uniformly from the first ``drift_within`` seconds of advice: the case
    where inferring the trait online should matter most. ``trait_mu`` is the trait now (a
    trait-aware policy sees the switch at its next decision)."""

    parameters = ("offset_std", "drift_within")

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._switch_at = int(self._rng.integers(0, self.steps(self.params.drift_within)))
        others = [t for t in self.traits if t != self.trait_mu] or [self.trait_mu]
        self._later = float(others[int(self._rng.integers(len(others)))])
        self._t = 0  # sim steps of advice so far

    def offsets(self, n: int) -> np.ndarray:
        steps = self._t + np.arange(n)
        means = np.where(steps < self._switch_at, self.trait_mu, self._later)
        self._t += n
        if self._t > self._switch_at:
            self.trait_mu = self._later
        return means + self._rng.normal(0.0, self.params.offset_std, n)


#: Every driver model, by the name the ``driver`` options take (``names.DRIVER_MODELS``).
DRIVERS: dict[str, type[DriverModel]] = {
    "trait": TraitDriver,
    "perfect": PerfectDriver,
    "reaction": ReactionDriver,
    "correlated": CorrelatedDriver,
    "distracted": DistractedDriver,
    "drifting": DriftingDriver,
}
assert tuple(DRIVERS) == DRIVER_MODELS, "names.DRIVER_MODELS must list DRIVERS"
assert all(DRIVERS[n].parameters == DRIVER_PARAMETERS[n] for n in DRIVERS), "keys disagree"


def driver_for(
    kind: str,
    trait_mu: float,
    rng: np.random.Generator,
    max_speed: float = 35.0,
    params: DriverConfig | None = None,
    step_length: float = 0.1,
    traits: Sequence[float] = TRAITS,
) -> DriverModel:
    """The ``DRIVERS[kind]`` driver of one episode."""
    if kind not in DRIVERS:
        raise ValueError(f"driver must be one of {', '.join(map(repr, DRIVERS))}, not {kind!r}")
    return DRIVERS[kind](trait_mu, rng, max_speed, params, step_length, traits)


def drive(
    drivers: Sequence[DriverModel],
    advised: np.ndarray,
    lengths: np.ndarray,
    states: np.ndarray,
    hold: int,
) -> np.ndarray:
    """Each row's driver's commands over its hold, (B, hold): row i's first ``lengths[i]``
    sim steps, zeros after (a hold cut short by the horizon)."""
    commands = np.zeros((len(drivers), hold))
    for i, driver in enumerate(drivers):
        n = int(lengths[i])
        commands[i, :n] = driver.speeds(float(advised[i]), n, tuple(states[i]))
    return commands


def episode_trait(
    kind: str, traits: tuple[float, ...], rng: np.random.Generator, chosen: float | None
) -> float:
    """An episode's trait: ``chosen`` if given, else one of ``traits`` drawn from ``rng``
    (drawn in every case, so the stream does not depend on the choice); 0 for a driver
    without one."""
    drawn = traits[int(rng.integers(len(traits)))]
    if not DRIVERS[kind].uses_trait:
        return 0.0
    return float(chosen) if chosen is not None else drawn
