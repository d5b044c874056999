"""The three ego safety modes at 35 m/s advice, on the real SUMO: only 'sumo' never collides."""

from __future__ import annotations

import numpy as np
import pytest

from perp_cli.sim import RingEnv

pytestmark = pytest.mark.sumo


@pytest.mark.parametrize(("safety", "collides"), [("sumo", False), ("reference", True)])
def test_reckless_advice_under_each_mode(safety, collides):
    env = RingEnv(
        hold_length=20,
        warmup_steps=600,
        horizon=2000,
        action="speed",
        driver="perfect",
        ego_safety=safety,
    )
    try:
        env.reset(seed=1)
        done = False
        while not done:
            _, _, terminated, truncated, info = env.step(np.array([35.0], dtype=np.float32))
            done = terminated or truncated
    finally:
        env.close()
    assert info["collided"] is collides and terminated is collides
