"""RingEnv on the real SUMO, short horizons: what the env must guarantee (design §1–3).

libsumo runs one simulation per process and the whole suite is one process, so every test
closes its env (the ``ring`` fixture does it for you).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import gymnasium
import numpy as np
import pytest

from perp_cli.config import TRAITS, ScenarioConfig
from perp_cli.errors import SimulationError, UserError
from perp_cli.policies.osl import OSLPolicy, equilibrium_speed
from perp_cli.sim import ENV_ID, RingEnv, make_vec_env
from perp_cli.sim.emissions import fleet_co2_rate
from perp_cli.sim.metrics import METRIC_KEYS
from perp_cli.sim.ring_env import check_env_kwargs, libsumo

pytestmark = pytest.mark.sumo
V_MAX = 35.0
L = 640.0


@pytest.fixture(scope="module", autouse=True)
def _private_cache(private_sumo_cache):
    yield


def _rollout(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    observations, rewards = [obs], []
    for action in actions:
        obs, reward, terminated, truncated, _ = env.step(action)
        observations.append(obs)
        rewards.append(reward)
        if terminated or truncated:
            break
    return np.array(observations), np.array(rewards)


# --------------------------------------------------------------------------- waves


def test_stop_and_go_waves_are_present_when_warm_up_ends(ring):
    # Out of the authors' platoon start, with no perturbation: the fleet's speed spread at
    # step 600 was 3.22–3.40 m/s on 30 seeds (a uniform flow would have none).
    env = ring(warmup_steps=600, horizon=10)
    v_eq = equilibrium_speed()
    for seed in range(5):
        env.reset(seed=seed)
        speeds = env.fleet_speeds()
        assert speeds.std() > 2.0, f"seed {seed}: nearly uniform flow at the end of warm-up"
        assert speeds.mean() < v_eq


@pytest.mark.parametrize("initial_state", ["platoons", "random"])
def test_the_vehicles_start_where_initial_positions_puts_them(ring, initial_state):
    from perp_cli.sim import network

    scenario = ScenarioConfig(initial_state=initial_state)
    env = ring(warmup_steps=0, horizon=10, scenario=scenario)
    env.reset(seed=0)
    # One sim step from standing (0.1 m/s² · 0.1 s · 0.1 s) moves every car ~1 cm.
    moved = np.mod(env.ring_positions() - env._start + L / 2, L) - L / 2
    assert np.all((moved >= 0) & (moved < 0.02))
    if initial_state == "platoons":
        expected = network.initial_positions(scenario, np.random.default_rng(0))
        np.testing.assert_array_equal(env._start, expected)
    else:
        # perp's start before the platoons became the default, for reset(seed=0).
        np.testing.assert_allclose(
            env._start[:4],
            [347.84379718331036, 360.69403053342523, 370.47673118562426, 380.1295800381639],
            rtol=0,
            atol=1e-9,
        )


def test_speed_factors_come_from_the_seed(ring):
    env = ring(warmup_steps=600, horizon=10)

    def fleet(seed):
        env.reset(seed=seed)
        factors = [libsumo.vehicle.getSpeedFactor(v) for v in env.vehicle_ids]
        return np.array(factors), env.fleet_speeds(), env.ring_positions()

    first, again, other = fleet(21), fleet(21), fleet(22)
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a, b)
    factors, speeds, positions = first
    # speedDev 0.1 around 1: forty distinct factors, and another seed draws others.
    assert len(set(factors.tolist())) == 40 and 0.05 < factors.std() < 0.2
    assert not np.allclose(factors, other[0])
    assert not np.allclose(speeds, other[1]) and not np.allclose(positions, other[2])


# --------------------------------------------------------------------------- seeding


def test_same_seed_same_sequence_other_seed_not(ring):
    env = ring(hold_length=10, warmup_steps=200, horizon=300)
    actions = [4, 9, 2, 17, 0, 6] * 5
    obs_a, rew_a = _rollout(env, 11, actions)
    obs_b, rew_b = _rollout(env, 11, actions)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(rew_a, rew_b)
    obs_c, rew_c = _rollout(env, 12, actions)
    assert not np.array_equal(obs_a[: len(obs_c)], obs_c[: len(obs_a)])
    assert not np.array_equal(rew_a[: len(rew_c)], rew_c[: len(rew_a)])


def test_unseeded_resets_continue_from_the_first_seed(ring):
    # 400 steps: until about step 250 the ego stands at the rear of its platoon whatever the
    # seed, the start being deterministic; seeds show once the platoon has spread.
    env = ring(hold_length=20, warmup_steps=400, horizon=40)
    first = [env.reset(seed=3)[0], env.reset()[0], env.reset()[0]]
    again = [env.reset(seed=3)[0], env.reset()[0], env.reset()[0]]
    np.testing.assert_array_equal(np.array(first), np.array(again))
    assert not np.array_equal(first[1], first[2])


def test_trait_is_drawn_fixed_set_or_overridden(ring):
    env = ring(hold_length=20, warmup_steps=50, horizon=40)
    drawn = {env.reset(seed=s)[1]["trait_mu"] for s in range(25)}
    assert drawn <= set(TRAITS) and len(drawn) >= 4
    env.trait_mu = -2.5
    assert env.reset(seed=0)[1]["trait_mu"] == -2.5
    assert env.reset(seed=0, options={"trait_mu": 5.0})[1]["trait_mu"] == 5.0


# --------------------------------------------------------------------------- checkers


# Box(-6, 6) is the paper's residual action (design §4.3), not the checkers' advised [-1, 1].
@pytest.mark.filterwarnings("ignore:.*symmetric and normalized.*:UserWarning")
@pytest.mark.parametrize("action", ["pcp", "residual"])
def test_gymnasium_and_sb3_check_env_pass_with_no_skips(display, action):
    """Gymnasium's checker in full: it makes an env per render mode from the spec while the
    first is open (rgb_array on TraCI, human in sumo-gui on the ``display``), resets and
    renders each, and makes and closes one more: every second env in this process."""
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    kwargs = {"hold_length": 5, "warmup_steps": 60, "horizon": 50, "action": action}
    if action == "residual":
        kwargs |= {"base_policy": lambda s: 8.0, "observe": ("base_speed", "trait")}
    env = gymnasium.make(ENV_ID, render_mode="rgb_array", **kwargs)
    try:
        assert env.unwrapped.metadata["render_modes"] == ["human", "rgb_array"]
        gym_check(env.unwrapped)
        assert env.unwrapped.backend == "libsumo"
        sb3_check(env.unwrapped, warn=True)
    finally:
        env.close()


def test_registered_id_makes_the_env(ring):
    env = gymnasium.make(ENV_ID, hold_length=20, warmup_steps=50, horizon=40)
    try:
        assert isinstance(env.unwrapped, RingEnv)
        obs, _ = env.reset(seed=0)
        assert env.observation_space.contains(obs)
    finally:
        env.close()


def _readme_env_snippet() -> str:
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text(encoding="utf-8")
    section = readme.split("### The gymnasium env (`perp/Ring-v0`)", 1)[1]
    return section.split("```python\n", 1)[1].split("```", 1)[0]


def test_the_readmes_env_snippet_runs_as_pasted_without_a_display(tmp_path):
    """Once, `gymnasium.make("perp/Ring-v0")` needed `perp_cli.sim` imported first, and the
    README's `check_env` opened sumo-gui on a machine without a display."""
    snippet = _readme_env_snippet()
    assert "import perp_cli\n" in snippet.replace("  # registers perp/Ring-v0", "")
    assert "perp_cli.sim" not in snippet and "skip_render_check=True" in snippet
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).resolve().parents[2]),
                                          env.get("PYTHONPATH", "")])  # fmt: skip
    ran = subprocess.run(
        [sys.executable, "-c", snippet], cwd=tmp_path, env=env, capture_output=True, text=True
    )
    assert ran.returncode == 0, ran.stderr[-2000:]


@pytest.mark.parametrize("gymnasium_first", [True, False])
def test_import_perp_cli_registers_the_env_without_loading_gymnasium(gymnasium_first):
    order = ["import gymnasium", "import perp_cli"]
    code = "; ".join(
        [
            *(order if gymnasium_first else order[::-1][:1]),
            "import sys",
            "loaded = 'gymnasium' in sys.modules",
            *([] if gymnasium_first else ["import gymnasium"]),
            "print(loaded, 'perp/Ring-v0' in gymnasium.registry, 'libsumo' in sys.modules)",
        ]
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == [str(gymnasium_first), "True", "False"]


# --------------------------------------------------------------------------- the driver


def test_perfect_driver_drives_the_advice_exactly_with_safety_off(ring):
    env = ring(action="speed", driver="perfect", ego_safety="off", warmup_steps=300, horizon=30)
    env.reset(seed=2)
    for advice in (7.3, 7.9, 6.1):
        obs, _, terminated, _, info = env.step(np.array([advice], np.float32))
        assert not terminated
        assert libsumo.vehicle.getSpeed(env.ego_id) == pytest.approx(float(np.float32(advice)))
        assert obs[0] * V_MAX == pytest.approx(advice, abs=1e-5)
        assert info["driver_speed"] == info["advised_speed"]


def test_perfect_driver_is_only_capped_below_the_advice_under_sumo_safety(ring):
    env = ring(action="speed", driver="perfect", ego_safety="sumo", warmup_steps=300, horizon=200)
    env.reset(seed=2)
    for _ in range(200):
        _, _, terminated, truncated, info = env.step(np.array([20.0], np.float32))
        assert libsumo.vehicle.getSpeed(env.ego_id) <= 20.0 + 1e-9
        assert info["driver_speed"] == 20.0
        if terminated or truncated:
            break
    assert truncated and not info["collided"]


def test_trait_driver_offsets_the_advice_every_sim_step(ring):
    # "sumo" safety: the commanded speed is the driver's whatever SUMO then applies, and no
    # collision cuts the 400 draws short (out of the platoon start, "off" rear-ends early).
    env = ring(action="speed", trait_mu=2.5, ego_safety="sumo", warmup_steps=300, horizon=400)
    env.reset(seed=4)
    offsets = []
    for _ in range(400):
        _, _, terminated, truncated, info = env.step(np.array([6.0], np.float32))
        offsets.append(info["driver_speed"] - info["advised_speed"])
        if terminated or truncated:
            break
    assert info["trait_mu"] == 2.5 and len(offsets) == 400 and truncated
    assert np.mean(offsets) == pytest.approx(2.5, abs=0.25) and 0.7 < np.std(offsets) < 1.3


# --------------------------------------------------------------------------- collisions


def test_reckless_advice_collides_with_safety_off_and_ends_the_episode(ring):
    scenario = ScenarioConfig(collision_penalty=-3.0)
    env = ring(action="speed", driver="perfect", ego_safety="off", warmup_steps=600,
               horizon=2000, hold_length=20, record="all", scenario=scenario)  # fmt: skip
    env.reset(seed=0)
    for _ in range(100):
        _, reward, terminated, truncated, info = env.step(np.array([35.0], np.float32))
        if terminated or truncated:
            break
    assert terminated and not truncated and info["collided"]
    assert reward == -3.0
    assert info["metrics"]["collided"] is True
    assert 0 <= info["metrics"]["collision_step"] == info["sim_step"] - 1
    with pytest.raises(UserError, match="reset"):
        env.step(np.array([35.0], np.float32))


def test_the_same_advice_never_collides_under_sumo_safety(ring):
    env = ring(action="speed", driver="perfect", ego_safety="sumo", warmup_steps=600,
               horizon=2000, hold_length=20)  # fmt: skip
    for seed in (0, 1):
        env.reset(seed=seed)
        done = False
        while not done:
            _, _, terminated, truncated, info = env.step(np.array([35.0], np.float32))
            done = terminated or truncated
        assert truncated and not info["collided"]


# --------------------------------------------------------------------------- actions, rewards


def test_pcp_actions_are_eighteen_speeds_and_reward_is_ego_speed(ring):
    env = ring(hold_length=1, warmup_steps=200, horizon=20, driver="perfect")
    assert env.action_space == gymnasium.spaces.Discrete(18)
    env.reset(seed=1)
    for index in (0, 5, 17):
        obs, reward, *_, info = env.step(index)
        assert info["advised_speed"] == pytest.approx(index * 35 / 17)
        assert reward == pytest.approx(obs[0], abs=1e-6)  # δ = 1: v_ego / 35 after the step


@pytest.mark.parametrize("reward_kind", ["paper", "speed"])
def test_residual_advice_and_rewards(ring, reward_kind):
    # "sumo" safety: at step 200 the ego still stands in its platoon; the rewards are of the
    # commanded speeds whatever SUMO applies.
    env = ring(action="residual", base_policy=lambda s: 9.0, observe=("base_speed",),
               reward=reward_kind, driver="trait", trait_mu=-2.5, hold_length=10,
               warmup_steps=200, horizon=100, ego_safety="sumo")  # fmt: skip
    obs, info = env.reset(seed=6)
    assert info["base_speed"] == 9.0 and obs[3] == pytest.approx(9.0 / 35)
    obs, reward, *_, info = env.step(np.array([4.0], np.float32))
    assert info["advised_speed"] == 13.0 and info["base_speed"] == 9.0
    if reward_kind == "paper":
        # a_driver − |a_driver − a_base| ≤ a_base, with equality only when a_driver ≥ a_base.
        assert reward <= 9.0 / 35 + 1e-12
    _, _, *_, info = env.step(np.array([40.0], np.float32))
    assert info["advised_speed"] == 35.0


def test_paper_reward_is_the_formula_for_a_perfect_driver(ring):
    # "sumo" safety: the reward is of the commanded speeds, and at step 150 the ego still
    # stands 2.1 m behind its platoon, so "off" would rear-end it at 12 m/s.
    env = ring(action="residual", base_policy=lambda s: 10.0, driver="perfect",
               hold_length=5, warmup_steps=150, horizon=20, ego_safety="sumo")  # fmt: skip
    env.reset(seed=0)
    _, reward, *_ = env.step(np.array([2.0], np.float32))
    assert reward == pytest.approx((12.0 - 2.0) / 35)
    _, reward, *_ = env.step(np.array([-3.0], np.float32))
    assert reward == pytest.approx((7.0 - 3.0) / 35)


def test_horizon_truncates_and_shortens_the_last_hold(ring):
    env = ring(hold_length=20, warmup_steps=50, horizon=50)
    env.reset(seed=0)
    steps = []
    for _ in range(3):
        _, _, terminated, truncated, info = env.step(4)
        steps.append((info["sim_step"], terminated, truncated))
    assert steps == [(20, False, False), (40, False, False), (50, False, True)]
    assert libsumo.simulation.getTime() == pytest.approx((50 + 50) * 0.1)


# --------------------------------------------------------------------------- observations


def test_state_is_normalised_speeds_and_bumper_to_bumper_headway(ring):
    env = ring(hold_length=10, warmup_steps=300, horizon=100)
    obs, _ = env.reset(seed=8)
    for _ in range(3):
        leader, gap = libsumo.vehicle.getLeader(env.ego_id, L)
        headway = gap + libsumo.vehicle.getMinGap(env.ego_id)
        assert leader == env.vehicle_ids[1]
        assert obs[0] == pytest.approx(libsumo.vehicle.getSpeed(env.ego_id) / V_MAX, abs=1e-6)
        assert obs[1] == pytest.approx(libsumo.vehicle.getSpeed(leader) / V_MAX, abs=1e-6)
        assert obs[2] == pytest.approx(headway / L, abs=1e-6)
        assert obs.dtype == np.float32 and env.observation_space.contains(obs)
        obs, *_ = env.step(5)


def test_extras_follow_the_fixed_order_and_the_latent_sees_the_window(ring):
    def encoder(window):
        assert window.shape == (20, 3) and window.dtype == np.float32
        return np.array([window[:, 0].mean(), window[:, 2].max(), window[-1, 1]])

    env = ring(observe=("latent", "trait", "base_speed"), base_policy=lambda s: 7.0,
               trait_encoder=encoder, latent_dim=3, trait_mu=-5.0, hold_length=7,
               warmup_steps=100, horizon=70, return_window=True)  # fmt: skip
    assert env.observation_space.shape == (3 + 1 + 1 + 3,)
    obs, info = env.reset(seed=1)
    for _ in range(4):
        window = info["window"]
        np.testing.assert_allclose(obs[:3], window[-1], atol=1e-7)
        assert obs[3] == pytest.approx(7.0 / 35) and obs[4] == pytest.approx(-1.0)
        np.testing.assert_allclose(obs[5:], encoder(window), atol=1e-7)
        assert env.observation_space.contains(obs)
        obs, _, _, _, info = env.step(3)


def test_window_holds_the_last_sim_steps_states(ring):
    env = ring(hold_length=5, warmup_steps=100, horizon=50, window_length=8, return_window=True)
    _, info = env.reset(seed=0)
    before = info["window"]
    _, _, _, _, info = env.step(3)
    after = info["window"]
    assert after.shape == (8, 3)
    np.testing.assert_array_equal(after[:3], before[5:])  # shifted by the hold of 5


def test_recorded_states_are_every_sim_steps_state_after_warm_up(ring):
    env = ring(hold_length=20, warmup_steps=200, horizon=60, record_states=True,
               return_window=True, window_length=20)  # fmt: skip
    env.reset(seed=2)
    windows = []
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(6)
        windows.append(info["window"])
        done = terminated or truncated
    states = info["states"]
    assert states.shape == (60, 3) and states.dtype == np.float32
    np.testing.assert_array_equal(states, np.concatenate(windows))  # δ = T: windows tile
    np.testing.assert_array_equal(states[-1], obs[:3])


# --------------------------------------------------------------------------- metrics


def test_all_vehicle_metrics_and_trajectory_at_the_episodes_end(ring):
    env = ring(hold_length=20, warmup_steps=600, horizon=400, record="all", trajectory=True)
    env.reset(seed=3)
    infos = []
    done = False
    while not done:
        _, _, terminated, truncated, info = env.step(4)
        infos.append(info)
        done = terminated or truncated
    assert all("metrics" not in i for i in infos[:-1])
    metrics, trajectory = info["metrics"], info["trajectory"]
    assert tuple(metrics) == METRIC_KEYS
    assert metrics["collided"] is False and metrics["collision_step"] == -1
    speed, position = trajectory["speed"], trajectory["position"]
    assert speed.shape == position.shape == (400, 40) and trajectory["ego_index"] == 0
    assert speed.dtype == position.dtype == np.float32
    assert position.min() >= 0 and position.max() < L
    assert metrics["avg_speed"] == pytest.approx(speed.mean(), rel=1e-5)
    assert metrics["speed_std"] == pytest.approx(speed[:, 0].std(), rel=1e-4)
    assert metrics["fleet_speed_std"] == pytest.approx(speed.std(axis=1).mean(), rel=1e-4)
    assert metrics["co2_paper"] == pytest.approx(metrics["co2_g"] * 1000 / 0.1)
    assert 0 < metrics["fuel"] < metrics["co2_g"]
    # The last row is where SUMO has the cars now, lane by lane.
    arc = {edge: i * L / 4 for i, edge in enumerate(env.files.edges)}
    on_lanes = np.array([arc[libsumo.vehicle.getRoadID(v)] + libsumo.vehicle.getLanePosition(v)
                         for v in env.vehicle_ids])  # fmt: skip
    drift = np.abs((position[-1] - on_lanes + L / 2) % L - L / 2)
    assert drift.max() < 1e-3
    np.testing.assert_allclose(speed[-1], env.fleet_speeds(), rtol=1e-6)


def test_the_fleets_co2_read_per_arc_is_the_sum_of_every_vehicles(ring):
    # emissions.fleet_co2_rate reads SUMO's per-arc sums: the same per-vehicle HBEFA values
    # added in another order, so equal to rounding, through waves, and never missing a car.
    env = ring(hold_length=20, warmup_steps=300, horizon=100, record="all")
    env.reset(seed=5)
    read = fleet_co2_rate(env.files.edges)
    ids = env.vehicle_ids
    worst = 0.0
    for _ in range(1500):
        libsumo.simulationStep()
        per_vehicle = sum(map(libsumo.vehicle.getCO2Emission, ids))
        assert per_vehicle > 0
        worst = max(worst, abs(read() - per_vehicle) / per_vehicle)
    assert worst < 1e-13


def test_fuel_from_the_calibrated_carbon_factor_matches_sumos_fuel(ring):
    env = ring(hold_length=20, warmup_steps=600, horizon=100, record="all")
    env.reset(seed=9)
    ids = env.vehicle_ids
    co2 = fuel = 0.0
    for _ in range(500):
        libsumo.simulationStep()
        co2 += sum(map(libsumo.vehicle.getCO2Emission, ids))
        fuel += sum(map(libsumo.vehicle.getFuelConsumption, ids))
    assert env._fuel_per_co2 * co2 == pytest.approx(fuel, rel=1e-3)


# --------------------------------------------------------------------------- errors, lifecycle


def test_a_vehicle_leaving_the_ring_is_a_simulation_error(ring):
    env = ring(hold_length=10, warmup_steps=100, horizon=100)
    env.reset(seed=0)
    libsumo.vehicle.remove(env.vehicle_ids[7])
    with pytest.raises(SimulationError, match="only 39 of 40 vehicles"):
        env.step(4)


def test_close_is_idempotent_and_a_closed_env_refuses_to_reset(ring):
    first = ring(warmup_steps=10, horizon=10)
    first.reset(seed=0)
    first.close()
    first.close()  # idempotent
    with pytest.raises(UserError, match="closed"):
        first.reset(seed=0)
    second = ring(warmup_steps=10, horizon=10)
    second.reset(seed=0)
    assert second.backend == "libsumo"  # the first's close freed it
    assert libsumo.vehicle.getIDCount() == 40


def test_step_before_reset_is_a_user_error(ring):
    env = ring(warmup_steps=10, horizon=10)
    with pytest.raises(UserError, match="reset"):
        env.step(0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"action": "residual"}, "base_policy"),
        ({"observe": ("base_speed",)}, "base_policy"),
        ({"observe": ("latent",)}, "trait_encoder"),
        ({"observe": ("speed",)}, "observe"),
        ({"trajectory": True}, "record='all'"),
        ({"driver": "perfect", "trait_mu": 2.5}, "trait_mu"),
        ({"hold_length": 0}, "hold_length"),
        ({"ego_safety": "maybe"}, "ego_safety"),
        ({"holdlength": 20}, "unknown keyword"),
    ],
)
def test_bad_keywords_are_one_sentence_before_any_sumo(kwargs, match):
    with pytest.raises(UserError, match=match):
        check_env_kwargs(**kwargs)


# --------------------------------------------------------------------------- processes


@pytest.mark.slow
def test_vec_env_runs_one_sumo_per_process_with_picklable_policies(ring):
    kwargs = {"hold_length": 20, "warmup_steps": 400, "horizon": 60, "action": "residual",
              "base_policy": OSLPolicy(), "observe": ("base_speed",)}  # fmt: skip
    venv = make_vec_env(2, seed=10, **kwargs)
    try:
        obs = venv.reset()
        assert obs.shape == (2, 4)
        np.testing.assert_allclose(obs[:, 3] * 35, equilibrium_speed(), rtol=1e-6)
        assert not np.array_equal(obs[0], obs[1])
        for _ in range(3):
            _, rewards, dones, infos = venv.step(np.zeros((2, 1), np.float32))
        assert dones.all() and all(info["TimeLimit.truncated"] for info in infos)
        assert all(info["terminal_observation"].shape == (4,) for info in infos)
        assert rewards.shape == (2,)
    finally:
        venv.close()
    # Worker 0 reset with seed 10: the same first observation as an env in this process.
    local, _ = ring(**kwargs).reset(seed=10)
    np.testing.assert_array_equal(local, obs[0])
