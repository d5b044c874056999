"""The numpy twin (``perp_cli.twin``) against the real SUMO, and training on it.

SUMO runs through libsumo on short horizons; the twin must give every vehicle SUMO's speed
to 1e-6 m/s (it gives ~1e-12), and its VecEnv the same observations and rewards as RingEnv.
"""

from __future__ import annotations

import contextlib

import numpy as np
import pytest

from perp_cli.config import ScenarioConfig
from perp_cli.errors import UserError
from perp_cli.twin.fidelity import sumo_trace, twin_trace
from perp_cli.twin.ring import speed_factors

pytestmark = pytest.mark.sumo


def test_warm_up_matches_sumo_vehicle_by_vehicle():
    # The authors' start with SUMO's own speed factors: the platoons' fronts, the second
    # leader on the next arc and the braking bounds all show in the first 600 steps.
    scenario = ScenarioConfig()
    sumo, factors, positions, _ = sumo_trace(scenario, 600, sumo_seed=3)
    assert len(set(factors.round(4))) > 10  # speedDev 0.1: real per-vehicle factors
    twin, _ = twin_trace(scenario, positions, factors, 600)
    assert sumo[1:].max() > 5.0  # the platoons did get going
    assert np.abs(twin - sumo).max() < 1e-6


@pytest.mark.parametrize("mode", [31, 27])
def test_advised_ego_matches_sumo_under_its_speed_mode(mode):
    scenario = ScenarioConfig(speed_dev=0.0)
    rng = np.random.default_rng(4)
    advice = np.repeat(rng.uniform(0.0, 20.0, 40), 20)
    commands = np.concatenate([np.zeros(301), np.clip(advice + rng.normal(0, 1, 800), 0, 35)])
    steps = 900
    sumo, factors, positions, _ = sumo_trace(scenario, steps, 1, commands, 301, mode)
    assert np.all(factors == 1.0)
    twin, _ = twin_trace(scenario, positions, factors, steps, commands, 301, mode)
    # The advice did steer the ego: it differs from what IDM alone would have driven.
    idm_only, _ = twin_trace(scenario, positions, factors, steps)
    assert np.abs(idm_only[:, 0] - sumo[:, 0]).max() > 0.5
    assert np.abs(twin - sumo).max() < 1e-6


def test_first_collision_at_the_step_sumo_reports_it():
    scenario = ScenarioConfig()
    commands = np.full(501, 15.0)  # mode 32: the exact speed, into the car ahead
    sumo, factors, positions, sumo_hits = sumo_trace(scenario, 500, 5, commands, 301, 32)
    twin, twin_hits = twin_trace(scenario, positions, factors, 500, commands, 301, 32)
    assert sumo_hits and twin_hits and twin_hits[0] == sumo_hits[0]
    first = sumo_hits[0]
    assert np.abs(twin[:first] - sumo[:first]).max() < 1e-6


def test_speed_factors_are_drawn_like_sumo_draws_them():
    factors = speed_factors(0.1, (20000,), np.random.default_rng(0))
    assert abs(factors.mean() - 1.0) < 0.005 and abs(factors.std() - 0.1) < 0.005
    assert np.array_equal(factors, factors.round(4))  # SUMO's 4 decimals
    wide = speed_factors(1.0, (20000,), np.random.default_rng(0))
    assert wide.min() >= 0.2 and wide.max() <= 2.0  # normc's cut-offs
    assert np.all(speed_factors(0.0, (3,), np.random.default_rng(0)) == 1.0)


@contextlib.contextmanager
def _both(n, seed, kwargs):
    """A ``TwinVecEnv`` of ``n`` envs and a ``RingEnv`` of the same kwargs, both reset with
    ``seed`` (env 0 of the twin is the RingEnv's episode): (twin, its obs, env, its obs)."""
    from perp_cli.sim import RingEnv
    from perp_cli.twin import TwinVecEnv

    twin = TwinVecEnv(n, **kwargs)
    twin.seed(seed)
    twin_obs = twin.reset()
    env = RingEnv(**kwargs)
    try:
        obs, _ = env.reset(seed=seed)
        yield twin, twin_obs, env, obs
    finally:
        env.close()


def test_vec_env_plays_ringenv_episodes_exactly_without_speed_factors():
    kwargs = dict(
        hold_length=10, warmup_steps=300, horizon=300, action="pcp",
        scenario=ScenarioConfig(speed_dev=0.0),
    )  # fmt: skip
    with _both(2, 11, kwargs) as (twin, twin_obs, env, obs):
        assert np.array_equal(twin_obs[0], obs)
        actions = np.random.default_rng(0).integers(0, 18, 30)
        other_driver = []
        for k, action in enumerate(actions):
            twin_obs, rewards, dones, infos = twin.step(np.array([action, action]))
            obs, reward, _, truncated, info = env.step(action)
            mine = twin_obs[0]
            if dones[0]:
                assert truncated and k == len(actions) - 1
                mine = infos[0]["terminal_observation"]
            np.testing.assert_allclose(mine, obs, atol=1e-6)
            assert rewards[0] == pytest.approx(reward, abs=1e-6)
            assert infos[0]["driver_speed"] == info["driver_speed"]
            other_driver.append(infos[1]["driver_speed"] != infos[0]["driver_speed"])
        # Env 1 had another seed (SB3's seed + i): its driver drew other offsets.
        assert all(other_driver)


class _WindowMeanEncoder:
    """A stand-in trait encoder (pure logic): the window's column means, as a 3-d "latent"."""

    latent_dim = 3

    def __call__(self, window):
        return np.asarray(window, dtype=np.float64).mean(axis=0)


def test_vec_env_residual_with_base_trait_and_latent_matches_ringenv():
    from perp_cli.policies.osl import osl_advice

    kwargs = dict(
        hold_length=5, warmup_steps=200, horizon=100, action="residual", reward="paper",
        base_policy=osl_advice(), observe=("base_speed", "trait", "latent"),
        trait_encoder=_WindowMeanEncoder(), latent_dim=3, window_length=10,
        scenario=ScenarioConfig(speed_dev=0.0),
    )  # fmt: skip
    with _both(1, 5, kwargs) as (twin, twin_obs, env, obs):
        np.testing.assert_allclose(twin_obs[0], obs, atol=1e-6)
        assert obs.shape == (3 + 1 + 1 + 3,)
        residuals = np.random.default_rng(1).uniform(-6, 6, 20)
        for residual in residuals:
            twin_obs, rewards, dones, infos = twin.step(np.array([[residual]]))
            obs, reward, _, _, info = env.step(np.array([residual]))
            mine = infos[0]["terminal_observation"] if dones[0] else twin_obs[0]
            np.testing.assert_allclose(mine, obs, atol=1e-6)
            assert rewards[0] == pytest.approx(reward, abs=1e-6)
            assert infos[0]["base_speed"] == pytest.approx(info["base_speed"])
        assert dones[0]  # 20 holds of 5 steps: the horizon


class _SluggishDriver:
    """A test-only driver model (design §11, "where to add a driver model"): it closes half
    the gap between its own speed at the decision and the advice, then holds that: it
    depends on the state, not only on the advice (no noise, so the test can check it)."""

    @staticmethod
    def model():
        from perp_cli.sim.driver import PerfectDriver

        class Sluggish(PerfectDriver):
            def speeds(self, advised_speed, n, state=None):
                target = state[0] + 0.5 * (advised_speed - state[0])
                return np.clip(target + self.offsets(n), 0.0, self.max_speed)

        return Sluggish


def test_a_new_driver_model_is_one_class_and_both_simulations_take_it(monkeypatch):
    # Adding a model is its class in perp_cli/sim/driver.py plus its name in DRIVERS (the
    # driver options read it); neither RingEnv nor the twin is edited for it.
    from perp_cli.sim import driver as drivers

    monkeypatch.setitem(drivers.DRIVERS, "sluggish", _SluggishDriver.model())
    kwargs = dict(
        hold_length=10, warmup_steps=300, horizon=200, action="speed", driver="sluggish",
        scenario=ScenarioConfig(speed_dev=0.0),
    )  # fmt: skip
    with _both(1, 8, kwargs) as (twin, twin_obs, env, obs):
        for advice in (12.0, 3.0, 20.0, 8.0):
            v_ego = obs[0] * env.v_max  # the state this decision is made in
            twin_obs, rewards, _, infos = twin.step(np.array([[advice]]))
            obs, reward, _, _, info = env.step(np.array([advice]))
            # The commanded speed is the model's: half-way from the ego's own speed.
            halfway = v_ego + 0.5 * (advice - v_ego)
            assert info["driver_speed"] == pytest.approx(halfway, abs=1e-5)
            assert abs(info["driver_speed"] - advice) > 0.1  # not the trait model's
            assert infos[0]["driver_speed"] == pytest.approx(info["driver_speed"], abs=1e-6)
            np.testing.assert_allclose(twin_obs[0], obs, atol=1e-6)
            assert rewards[0] == pytest.approx(reward, abs=1e-6)


def test_an_unknown_driver_model_is_one_sentence():
    from perp_cli.sim import RingEnv

    with pytest.raises(UserError, match="driver must be one of 'trait', 'perfect'"):
        RingEnv(driver="sloppy")


def test_vec_env_refuses_what_only_sumo_does():
    from perp_cli.twin import TwinVecEnv

    with pytest.raises(UserError, match="records the ego only"):
        TwinVecEnv(2, record="all")
    with pytest.raises(UserError, match="perturbation"):
        TwinVecEnv(2, scenario=ScenarioConfig(perturbation_step=100))


@pytest.mark.slow
def test_train_pcp_on_the_twin_is_its_own_artifact(make_run):
    from perp_cli.stages import train_pcp

    sumo_run = make_run()
    twin_run = make_run("pcp.backend=twin", "pcp.twin_rings=4", "pcp.iterations=3")
    # backend 'sumo' is the default and leaves the id as it was before the setting existed.
    assert "backend" not in train_pcp.pcp_config(sumo_run, 20)["pcp"]
    assert "twin_rings" not in train_pcp.pcp_config(make_run("pcp.twin_rings=8"), 20)["pcp"]
    config = train_pcp.pcp_config(twin_run, 20)
    assert config["pcp"]["backend"] == "twin" and config["twin_code"] >= 1
    assert train_pcp.pcp_id(twin_run, 20) != train_pcp.pcp_id(sumo_run, 20)
    artifact = train_pcp.train_pcp(twin_run, 20)
    metrics = artifact.manifest.metrics
    assert metrics["backend"] == "twin" and metrics["iterations"] == 3
    # An iteration is one episode's decisions (200 steps / δ 20 = 10) over 4 rings: 3 each.
    assert metrics["decisions_per_iteration"] == 12
    assert 1.0 < metrics["final_mean_ego_speed"] < 20.0
    again = train_pcp.train_pcp(
        make_run("pcp.backend=twin", "pcp.twin_rings=4", "pcp.iterations=3"), 20
    )
    assert again.id == artifact.id
    assert again.file("model.zip").read_bytes() == artifact.file("model.zip").read_bytes()


@pytest.mark.parametrize("ego", ["authors-code", "human-gap", "no-safety-net"])
def test_each_named_ego_is_copied_by_the_twin(ego):
    # The claims study trains every ego on the twin: its speed mode and ego minGap must give
    # SUMO's speeds after the advice starts (noise-free), and a crash at SUMO's step (under
    # mode 32 this advice rear-ends the platoon within 40 steps).
    from perp_cli.config import resolve_config
    from perp_cli.pipeline.runtime import EXPERIMENTS_DIR
    from perp_cli.sim.options import SPEED_MODES

    scenario = resolve_config([EXPERIMENTS_DIR / "egos" / f"{ego}.toml"]).scenario
    scenario = scenario.model_copy(update={"speed_dev": 0.0})
    mode = SPEED_MODES[scenario.ego_safety]
    rng = np.random.default_rng(8)
    commands = np.concatenate([np.zeros(301), np.repeat(rng.uniform(2.0, 9.0, 20), 20)])
    sumo, factors, positions, sumo_hits = sumo_trace(scenario, 700, 2, commands, 301, mode)
    twin, twin_hits = twin_trace(scenario, positions, factors, 700, commands, 301, mode)
    end = min([700, *sumo_hits, *twin_hits])
    assert sumo_hits[:1] == twin_hits[:1]
    assert end > 330  # advised steps were compared
    assert np.abs(twin[:end] - sumo[:end]).max() < 1e-6
