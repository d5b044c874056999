"""The advised human driver of design §2: ``a_driver = clip(a_advised + k, 0, v_max)``.

``k ~ N(trait_mu, 1)`` is drawn anew for every 0.1 s sim step from the episode's seeded
generator; ``trait_mu`` stays fixed for the episode. A perfect driver (``k = 0``) is the
PC assumption. Pure numpy: this module never touches SUMO.

A driver model is one class here, registered in ``DRIVERS`` under the name that the env's
``driver`` option (and the configs' ``driver`` fields) take. It is asked once per decision
for the speeds it commands over the hold, given the advice and the state at the decision,
so a model may depend on the state (how fast the car goes, how close its leader is), not
only add noise. ``RingEnv`` asks its one driver; the twin asks one per ring (``drive``): a
new model needs no edit in either.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

#: The offset's standard deviation (m/s) around the trait's mean (paper §III-A).
OFFSET_STD = 1.0


class DriverModel:
    """One episode's driver: the speeds it commands under a held advice.

    ``trait_mu`` is the episode's trait (the mean offset from the advice, m/s); a model
    with ``uses_trait = False`` has none and reports 0. ``rng`` is the episode's driver
    stream (``perp_cli.sim.mdp.draw_episode``): a model draws its noise from it alone.
    """

    #: Whether the trait applies: False makes the env refuse a ``trait_mu`` and report 0.
    uses_trait = True

    def __init__(self, trait_mu: float, rng: np.random.Generator, max_speed: float) -> None:
        self.trait_mu = float(trait_mu) if self.uses_trait else 0.0
        self.max_speed = float(max_speed)
        self._rng = rng

    def speeds(
        self, advised_speed: float, n: int, state: tuple[float, float, float] | None = None
    ) -> np.ndarray:
        """The speeds (m/s) commanded over the next ``n`` sim steps of one held advice;
        ``state`` is (v_ego, v_leader, headway) at the decision (m/s, m)."""
        raise NotImplementedError


class TraitDriver(DriverModel):
    """The paper's driver: the advice plus ``N(trait_mu, 1)`` redrawn every sim step."""

    def offsets(self, n: int) -> np.ndarray:
        """``k`` for each of the next ``n`` sim steps."""
        return self._rng.normal(self.trait_mu, OFFSET_STD, n)

    def speeds(self, advised_speed, n, state=None):
        return np.clip(advised_speed + self.offsets(n), 0.0, self.max_speed)


class PerfectDriver(TraitDriver):
    """The PC assumption: the advice exactly (``k = 0``)."""

    uses_trait = False

    def offsets(self, n: int) -> np.ndarray:
        return np.zeros(n)


#: Every driver model, by the name the ``driver`` options take.
DRIVERS: dict[str, type[DriverModel]] = {"trait": TraitDriver, "perfect": PerfectDriver}


def driver_for(
    kind: str, trait_mu: float, rng: np.random.Generator, max_speed: float = 35.0
) -> DriverModel:
    """The ``DRIVERS[kind]`` driver of one episode."""
    if kind not in DRIVERS:
        raise ValueError(f"driver must be one of {', '.join(map(repr, DRIVERS))}, not {kind!r}")
    return DRIVERS[kind](trait_mu, rng, max_speed)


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
