"""The advised human driver of design §2: ``a_driver = clip(a_advised + k, 0, v_max)``.

``k ~ N(trait_mu, 1)`` is drawn anew for every 0.1 s sim step from the episode's seeded
generator; ``trait_mu`` stays fixed for the episode. A perfect driver (``k = 0``) is the
PC assumption. Pure numpy: this module never touches SUMO.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

#: The offset's standard deviation (m/s) around the trait's mean (paper §III-A).
OFFSET_STD = 1.0


class DriverModel:
    """One episode's driver: the offsets and the speeds it drives under a held advice."""

    def __init__(
        self,
        kind: Literal["trait", "perfect"],
        trait_mu: float,
        rng: np.random.Generator,
        max_speed: float = 35.0,
    ) -> None:
        if kind not in ("trait", "perfect"):
            raise ValueError(f"driver must be 'trait' or 'perfect', not {kind!r}")
        self.kind = kind
        self.trait_mu = 0.0 if kind == "perfect" else float(trait_mu)
        self.max_speed = float(max_speed)
        self._rng = rng

    def offsets(self, n: int) -> np.ndarray:
        """``k`` for each of the next ``n`` sim steps (zeros for a perfect driver)."""
        if self.kind == "perfect":
            return np.zeros(n)
        return self._rng.normal(self.trait_mu, OFFSET_STD, n)

    def speeds(self, advised_speed: float, n: int) -> np.ndarray:
        """The speeds (m/s) the driver applies over ``n`` sim steps of one held advice."""
        return np.clip(advised_speed + self.offsets(n), 0.0, self.max_speed)


def episode_trait(
    kind: str, traits: tuple[float, ...], rng: np.random.Generator, chosen: float | None
) -> float:
    """An episode's trait: ``chosen`` if given, else one of ``traits`` drawn from ``rng``
    (drawn in every case, so the stream does not depend on the choice); 0 for a perfect
    driver."""
    drawn = traits[int(rng.integers(len(traits)))]
    if kind == "perfect":
        return 0.0
    return float(chosen) if chosen is not None else drawn
