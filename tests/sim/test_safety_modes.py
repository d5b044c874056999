"""The ego safety modes at 35 m/s advice, on the real SUMO: only 'sumo' never collides."""

from __future__ import annotations

import numpy as np
import pytest

from perp_cli.config import ScenarioConfig
from perp_cli.sim import RingEnv

pytestmark = pytest.mark.sumo

#: perp's earlier start: random gaps and one car stopping at step 100, whose sharper waves
#: make mode 31 rear-end its leader at 35 m/s advice.
PERTURBED = ScenarioConfig(initial_state="random", perturbation_step=100)


@pytest.mark.parametrize(
    ("safety", "scenario", "collides"),
    [
        ("sumo", PERTURBED, False),
        ("reference", PERTURBED, True),
        # Out of the authors' platoons the waves are milder: capped at its IDM safe speed,
        # the ego drives like a human and does not collide (design §10, measured).
        ("reference", ScenarioConfig(), False),
    ],
)
def test_reckless_advice_under_each_mode(safety, scenario, collides):
    env = RingEnv(
        hold_length=20,
        warmup_steps=600,
        horizon=2000,
        action="speed",
        driver="perfect",
        ego_safety=safety,
        scenario=scenario,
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
