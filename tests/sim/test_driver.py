"""The driver model (design §2): pure numpy, no SUMO."""

from __future__ import annotations

import numpy as np
import pytest

from perp_cli.config import TRAITS
from perp_cli.sim.driver import driver_for


@pytest.mark.parametrize("trait_mu", TRAITS)
def test_offsets_have_the_traits_mean_and_unit_std(trait_mu):
    driver = driver_for("trait", trait_mu, np.random.default_rng(7))
    # Advice 17.5 keeps every draw inside [0, 35], so the clip does not bias the offsets.
    offsets = driver.speeds(17.5, 10_000) - 17.5
    assert abs(offsets.mean() - trait_mu) <= 0.05
    assert abs(offsets.std() - 1.0) <= 0.05


def test_noise_is_redrawn_every_sim_step():
    speeds = driver_for("trait", 0.0, np.random.default_rng(1)).speeds(10.0, 20)
    assert len(np.unique(speeds)) == 20


def test_speeds_are_clipped_to_zero_and_max_speed():
    slow = driver_for("trait", -5.0, np.random.default_rng(0)).speeds(1.0, 1000)
    fast = driver_for("trait", 5.0, np.random.default_rng(0)).speeds(34.0, 1000)
    assert slow.min() == 0.0 and (slow == 0.0).mean() > 0.9
    assert fast.max() == 35.0 and (fast == 35.0).mean() > 0.9


def test_perfect_driver_drives_the_advice_exactly():
    driver = driver_for("perfect", 0.0, np.random.default_rng(0))
    assert driver.trait_mu == 0.0
    np.testing.assert_array_equal(driver.speeds(8.65, 50), np.full(50, 8.65))
    np.testing.assert_array_equal(driver.offsets(5), np.zeros(5))


def test_same_generator_seed_same_speeds_other_seed_not():
    def draw(seed):
        return driver_for("trait", 2.5, np.random.default_rng(seed)).speeds(9.0, 100)

    np.testing.assert_array_equal(draw(3), draw(3))
    assert not np.array_equal(draw(3), draw(4))


def test_unknown_driver_kind_is_refused():
    with pytest.raises(ValueError, match="trait"):
        driver_for("sloppy", 0.0, np.random.default_rng(0))
