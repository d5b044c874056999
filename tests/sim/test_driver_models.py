"""The driver models as people drive (design §2.2): each does what it promises, on its own
(pure numpy) and in real SUMO, and the twin plays the same episode as SUMO."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest

from perp_cli.config import DRIVER_PARAMETERS, TRAITS, DriverConfig, ScenarioConfig
from perp_cli.names import DRIVER_MODELS
from perp_cli.sim.driver import DRIVERS, FOLLOW_IDM, driver_for

NEW_MODELS = ("reaction", "correlated", "distracted", "drifting")


def _commands(kind, holds=2000, advice=17.5, trait=0.0, seed=2, **params):
    driver = driver_for(kind, trait, np.random.default_rng(seed), params=DriverConfig(**params))
    return np.concatenate([driver.speeds(advice, 20, (5.0, 5.0, 10.0)) for _ in range(holds)])


def _lag_correlation(x, lag):
    return float(np.corrcoef(x[:-lag], x[lag:])[0, 1])


def test_every_model_is_registered_with_the_keys_it_reads():
    assert tuple(DRIVERS) == DRIVER_MODELS
    for name, model in DRIVERS.items():
        assert model.parameters == DRIVER_PARAMETERS[name]


def test_reaction_acts_on_an_advice_one_reaction_time_late():
    driver = driver_for(
        "reaction", 0.0, np.random.default_rng(0), params=DriverConfig(offset_std=0)
    )
    first = driver.speeds(5.0, 20, (3.0, 0.0, 0.0))
    second = driver.speeds(10.0, 20, (4.0, 0.0, 0.0))
    # 1 s = 10 sim steps: before any advice reached it, the speed it had; then each advice
    # 10 steps after it was given.
    np.testing.assert_array_equal(first, [3.0] * 10 + [5.0] * 10)
    np.testing.assert_array_equal(second, [5.0] * 10 + [10.0] * 10)


def test_a_reaction_time_of_zero_is_the_papers_driver_draw_for_draw():
    trait = _commands("trait", holds=50, trait=2.5, seed=4)
    instant = _commands("reaction", holds=50, trait=2.5, seed=4, reaction_time=0.0)
    np.testing.assert_array_equal(trait, instant)


def test_correlated_offset_decays_with_its_correlation_time():
    offsets = _commands("correlated") - 17.5
    # Ornstein–Uhlenbeck with τ = 2 s: corr at 1 s is exp(-1/2) = 0.61, the std stays 1.
    assert _lag_correlation(offsets, 10) == pytest.approx(np.exp(-0.5), abs=0.08)
    assert offsets.std() == pytest.approx(1.0, abs=0.1)
    white = _commands("trait") - 17.5
    assert abs(_lag_correlation(white, 10)) < 0.05
    # A correlation time of 0 is white noise again.
    assert abs(_lag_correlation(_commands("correlated", correlation_time=0.0) - 17.5, 10)) < 0.05


def test_distracted_driver_looks_away_at_its_rate_for_its_duration():
    commands = _commands("distracted", holds=3000, seed=3)
    away = commands == FOLLOW_IDM
    edges = np.diff(np.concatenate([[0], away.astype(int), [0]]))
    onsets, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    minutes = len(commands) * 0.1 / 60
    assert len(onsets) / minutes == pytest.approx(2.0, rel=0.2)  # 2 a minute
    # 3 s each; an onset is drawn only once the last distraction is over, so a spell is 3 s
    # or, when the next begins at once, a run of whole 3 s distractions.
    assert np.median(ends - onsets) == 30 and ((ends - onsets) % 30 == 0).all()
    assert (commands[~away] >= 0).all()


def test_drifting_trait_switches_once_to_another_trait():
    driver = driver_for("drifting", -5.0, np.random.default_rng(4))
    offsets = np.concatenate([driver.speeds(17.5, 20) for _ in range(2000)]) - 17.5
    switch = driver._switch_at
    assert 0 <= switch < 4000 and driver.trait_mu != -5.0 and driver.trait_mu in TRAITS
    assert offsets[:switch].mean() == pytest.approx(-5.0, abs=0.2)
    assert offsets[switch:].mean() == pytest.approx(driver.trait_mu, abs=0.2)


# --------------------------------------------------------------------------- real SUMO


def _sumo_commands(kind, ego_safety="reference", advice=12.0, horizon=1200, **params):
    """One SUMO episode (RingEnv) of ``kind`` under a constant advice: its commands and
    the ego's speeds per sim step."""
    from perp_cli.sim import RingEnv

    env = RingEnv(
        hold_length=20, warmup_steps=300, horizon=horizon, driver=kind, trait_mu=0.0,
        driver_params=DriverConfig(**params), action="speed", record_states=True,
        scenario=ScenarioConfig(ego_safety=ego_safety),
    )  # fmt: skip
    try:
        env.reset(seed=5)
        done = False
        while not done:
            _, _, terminated, truncated, info = env.step(np.array([advice], np.float32))
            done = terminated or truncated
    finally:
        env.close()
    return info["commands"], info["states"][:, 0].astype(float) * 35.0


def test_reaction_in_sumo_follows_a_change_of_advice_a_second_late():
    from perp_cli.sim import RingEnv

    env = RingEnv(
        hold_length=20, warmup_steps=300, horizon=80, driver="reaction", trait_mu=0.0,
        driver_params=DriverConfig(offset_std=0.0), action="speed", record_states=True,
        scenario=ScenarioConfig(ego_safety="off"),
    )  # fmt: skip
    try:
        env.reset(seed=5)
        for advice in (4.0, 4.5, 3.5, 4.0):
            _, _, _, _, info = env.step(np.array([advice], np.float32))
    finally:
        env.close()
    commands, speeds = info["commands"], info["states"][:, 0].astype(float) * 35.0
    np.testing.assert_allclose(commands[30:40], 4.5)  # hold 2's advice from step 30 on
    np.testing.assert_allclose(commands[40:50], 4.5)
    np.testing.assert_allclose(commands[50:60], 3.5)
    # Speed mode 32: SUMO drives the commands exactly.
    np.testing.assert_allclose(speeds[10:], commands[10:], atol=1e-4)


def test_correlated_driver_in_sumo_commands_slowly_wandering_speeds():
    commands, _ = _sumo_commands("correlated", horizon=2000)
    assert _lag_correlation(commands - 12.0, 10) > 0.4
    white, _ = _sumo_commands("trait", horizon=2000)
    assert abs(_lag_correlation(white - 12.0, 10)) < 0.15


def test_distracted_driver_in_sumo_is_driven_by_idm_while_away():
    commands, speeds = _sumo_commands(
        "distracted", ego_safety="off", advice=0.5, distraction_rate=6.0
    )
    away = commands == FOLLOW_IDM
    assert 0.1 < away.mean() < 0.6
    # Under speed mode 32 an advised step drives its command exactly; IDM drives the steps
    # away (the car gathers speed though the advice is 0.5 m/s).
    np.testing.assert_allclose(speeds[~away][1:], commands[~away][1:], atol=1e-4)
    assert speeds[away].max() > 2.0


def test_drifting_driver_in_sumo_switches_trait():
    commands, _ = _sumo_commands("drifting", advice=15.0, horizon=2000, drift_within=100.0)
    offsets = commands - 15.0
    early, late = offsets[:50].mean(), offsets[-200:].mean()
    assert abs(early) < 0.6  # the episode's trait was 0
    assert abs(late) > 1.5  # every other trait is at least 2.5 away


@pytest.mark.parametrize("kind", NEW_MODELS)
def test_the_twin_plays_the_same_episode_as_sumo(kind):
    from perp_cli.sim import RingEnv
    from perp_cli.twin import TwinVecEnv

    kwargs = dict(
        hold_length=10, warmup_steps=300, horizon=300, action="speed", driver=kind,
        driver_params=DriverConfig(distraction_rate=12.0, drift_within=15.0),
        scenario=ScenarioConfig(speed_dev=0.0),
    )  # fmt: skip
    twin = TwinVecEnv(1, **kwargs)
    twin.seed(11)
    twin_obs = twin.reset()
    with contextlib.closing(RingEnv(**kwargs)) as env:
        obs, _ = env.reset(seed=11)
        np.testing.assert_array_equal(twin_obs[0], obs)
        for advice in np.random.default_rng(0).uniform(3.0, 12.0, 30):
            action = np.array([advice], np.float32)
            twin_obs, rewards, dones, infos = twin.step(action[None])
            obs, reward, _, _, info = env.step(action)
            mine = infos[0]["terminal_observation"] if dones[0] else twin_obs[0]
            np.testing.assert_allclose(mine, obs, atol=1e-6)
            assert infos[0]["driver_speed"] == info["driver_speed"]
            assert infos[0]["trait_mu"] == info["trait_mu"]
            assert rewards[0] == pytest.approx(reward, abs=1e-6)
