"""Several advised cars on one ring (``RingParallelEnv``, PettingZoo's ParallelEnv): real
SUMO through libsumo on short horizons."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from perp_cli.config import ScenarioConfig
from perp_cli.errors import UserError

pytestmark = pytest.mark.sumo

SHORT = dict(hold_length=10, warmup_steps=200, horizon=100)


def _env(advised, **kwargs):
    from perp_cli.sim import RingParallelEnv

    scenario = kwargs.pop("scenario", ScenarioConfig(advised=advised))
    return RingParallelEnv(**(SHORT | {"action": "speed", "scenario": scenario} | kwargs))


def test_pettingzoos_parallel_api_test_passes():
    from pettingzoo.test import parallel_api_test

    env = _env(4)
    try:
        parallel_api_test(env, num_cycles=30)
    finally:
        env.close()


def test_each_advised_car_drives_its_own_advice_plus_its_own_offset():
    env = _env(4)
    try:
        obs, infos = env.reset(seed=3)
        assert env.agents == ["ego", "advised_10", "advised_20", "advised_30"]
        traits = [infos[a]["trait_mu"] for a in env.agents]
        # Each car's trait is its own draw: four cars of five traits, seed 3, not all alike.
        assert len(set(traits)) > 1
        advice = {a: np.array([6.0 + 2 * j]) for j, a in enumerate(env.agents)}
        offsets = {a: [] for a in env.agents}
        for _ in range(8):
            obs, _rewards, _terms, _truncs, infos = env.step(advice)
            for a in infos:
                assert infos[a]["advised_speed"] == pytest.approx(float(advice[a][0]))
                offsets[a].append(infos[a]["driver_speed"] - infos[a]["advised_speed"])
            if not env.agents:
                break
        for a, trait in zip(offsets, traits, strict=True):
            # advice + N(trait, 1), every car drawn from its own stream: the sample mean
            # of 8 draws is within 4 standard errors of the car's trait, and no two cars'
            # offsets are the same numbers.
            assert abs(np.mean(offsets[a]) - trait) < 4 / np.sqrt(len(offsets[a]))
        assert len({tuple(np.round(v, 9)) for v in offsets.values()}) == 4
        # Each car observes itself: four different own speeds after holding different advice.
        assert len({round(float(o[0]), 6) for o in obs.values()}) == 4
    finally:
        env.close()


def test_one_advised_car_is_ringenvs_episode():
    from perp_cli.sim import RingEnv

    kwargs = SHORT | {"action": "pcp"}
    many = _env(1, **kwargs)
    try:
        obs, _ = many.reset(seed=11)
        ours = []
        for level in (3, 7, 12, 5):
            obs, rewards, *_, infos = many.step({"ego": level})
            ours.append((obs["ego"], rewards["ego"], infos["ego"]["driver_speed"]))
    finally:
        many.close()
    env = RingEnv(**kwargs)
    try:
        env.reset(seed=11)
        for (o, r, d), level in zip(ours, (3, 7, 12, 5), strict=True):
            obs, reward, _, _, info = env.step(level)
            np.testing.assert_array_equal(obs, o)
            assert reward == r and info["driver_speed"] == d
    finally:
        env.close()


def test_a_collision_of_an_advised_car_ends_the_episode_and_names_it():
    # Speed mode "off" (32) applies the command exactly: 30 m/s into a platoon collides.
    env = _env(2, ego_safety="off", horizon=400)
    try:
        env.reset(seed=0)
        for _ in range(40):
            agents = list(env.agents)
            _obs, _rewards, terms, truncs, infos = env.step({a: np.array([30.0]) for a in agents})
            if any(terms.values()):
                break
        assert all(terms.values()) and not any(truncs.values())
        assert env.agents == []
        colliding = infos["ego"]["colliding_ids"]
        assert colliding and set(colliding) & {"ego", "advised_20"}
        assert all(info["collided"] for info in infos.values())
    finally:
        env.close()


def test_an_evals_rollout_with_several_advised_cars_names_the_cars_in_its_crash():
    # The eval's row of a rollout that crashed: one row, its collision flag and the cars.
    from perp_cli.pipeline.rollouts import PolicySpec, RolloutTask, run_rollout

    scenario = ScenarioConfig(advised=2, ego_safety="off")
    spec = PolicySpec("osl", "constant", env_kwargs={"scenario": scenario}, advice=30.0)
    task = RolloutTask(spec, 10, 0, seed=0, trait_mu=0.0, warmup_steps=200, horizon=400,
                       trajectory=False)  # fmt: skip
    row, _ = run_rollout(task)
    assert row["collided"] and row["collision_step"] >= 0
    cars = row["collided_vehicles"].split()
    assert cars == sorted(set(cars)) and set(cars) & {"ego", "advised_20"}
    # A rollout that ends without one says so with an empty name, not a missing value.
    no_advice = PolicySpec("human", "none", env_kwargs={"scenario": ScenarioConfig(advised=2)})
    row, _ = run_rollout(dataclasses.replace(task, policy=no_advice, horizon=50))
    assert not row["collided"] and row["collided_vehicles"] == ""


@pytest.mark.parametrize("advised", [1, 2])
def test_the_fleet_reward_is_every_vehicles_mean_speed_for_every_car(advised):
    # Holds of 10 steps over a horizon of 100: the mean reward × v_max is the mean over
    # every step and vehicle, which is the rollout's avg_speed (read vehicle by vehicle).
    from perp_cli.sim import RingEnv

    kwargs = SHORT | {"action": "speed", "reward": "fleet", "record": "all"}
    if advised == 1:
        env = RingEnv(**kwargs)
        env.reset(seed=3)
        rewards, done = [], False
        while not done:
            _, reward, terminated, truncated, info = env.step(np.array([9.0]))
            rewards.append([reward])
            done = terminated or truncated
    else:
        env = _env(advised, **kwargs)
        env.reset(seed=3)
        rewards = []
        while env.agents:
            _, reward, _, _, infos = env.step({a: np.array([9.0]) for a in env.agents})
            rewards.append(list(reward.values()))
        info = infos["ego"]
    env.close()
    rewards = np.array(rewards)
    assert rewards.shape == (10, advised)
    # One objective: every car of the ring gets the same reward.
    assert (rewards == rewards[:, :1]).all()
    v_max = ScenarioConfig().max_speed
    assert rewards.mean() * v_max == pytest.approx(info["metrics"]["avg_speed"], abs=1e-9)


def test_ringenv_says_where_several_cars_go():
    from perp_cli.sim import RingEnv

    with pytest.raises(UserError, match="RingParallelEnv"):
        RingEnv(scenario=ScenarioConfig(advised=2))
    with pytest.raises(Exception, match=r"cannot exceed scenario\.num_vehicles"):
        ScenarioConfig(advised=41)


@pytest.mark.parametrize(("advised", "reward"), [(2, "paper"), (4, "paper"), (2, "fleet")])
def test_the_twin_plays_the_parallel_envs_episode_car_by_car(advised, reward):
    # Without speed factors (SUMO draws its own) the twin is SUMO's physics: k cars a ring
    # are k envs of the twin's VecEnv, each car's observation, reward and command equal
    # (the car's own speed for a PCP level; with "fleet", every vehicle's mean speed).
    from perp_cli.twin import TwinVecEnv

    scenario = ScenarioConfig(advised=advised, speed_dev=0.0)
    kwargs = SHORT | {"action": "pcp", "scenario": scenario, "reward": reward}
    twin = TwinVecEnv(2, **kwargs)
    assert twin.num_envs == 2 * advised
    twin.seed(21)
    twin_obs = twin.reset()
    env = _env(advised, **kwargs)
    try:
        obs, _ = env.reset(seed=21)
        levels = np.random.default_rng(2).integers(0, 18, (9, advised))
        for step, row in enumerate(levels):
            np.testing.assert_allclose(twin_obs[:advised], np.stack(list(obs.values())), atol=1e-6)
            actions = np.concatenate([row, row])  # ring 1 (another seed) holds the same
            twin_obs, rewards, dones, infos = twin.step(actions)
            advice = dict(zip(env.possible_agents, row, strict=True))
            obs, reward, _, truncs, info = env.step(advice)
            for car, agent in enumerate(env.possible_agents):
                assert rewards[car] == pytest.approx(reward[agent], abs=1e-6)
                assert infos[car]["driver_speed"] == pytest.approx(info[agent]["driver_speed"])
                assert infos[car]["trait_mu"] == info[agent]["trait_mu"]
            if all(truncs.values()):
                assert dones[:advised].all() and step == len(levels) - 1
                twin_obs = np.stack([infos[car]["terminal_observation"] for car in range(advised)])
                np.testing.assert_allclose(twin_obs, np.stack(list(obs.values())), atol=1e-6)
    finally:
        env.close()


def test_quick_eval_with_four_advised_cars(tmp_path, quick_eval):
    # The whole pipeline with k = 4 (PCP, residuals and DTI trained with a row per car,
    # the dataset from the ego among four, the evals with each car running the policy).
    import pyarrow.parquet as pq
    from typer.testing import CliRunner

    from perp_cli.cli import app

    root = tmp_path / "store"
    argv = ["eval", "--quick", "--no-progress", "--no-shipped", "--artifacts", str(root)]
    # Every advised car runs the wave dampers (fs, pi) too, each with its own memory.
    sets = ["--set", "scenario.advised=4", "--baselines", "osl,human,fs,pi"]
    result = CliRunner().invoke(app, [*argv, *sets])
    assert result.exit_code == 0, result.output
    assert "Table I" in result.output and "Collisions" in result.output
    (rollouts,) = root.glob("eval/*/rollouts.parquet")
    table = pq.read_table(rollouts).to_pandas()
    # One row a rollout and policy: a crash is counted once, whichever car had it.
    assert table.groupby("policy").size().eq(5).all()
    assert table["collided"].dtype == bool
    # Each row names the cars in its crash ("" without one).
    assert (table["collided_vehicles"] == "").eq(~table["collided"]).all()
    # Figures of a k > 1 eval are named by their k, so a penetration report keeps each k's.
    (report,) = root.glob("report/*")
    assert {"time_space_d20_k4.png", "training_curves_d20_k4.png"} <= {
        p.name for p in report.glob("*.png")
    }
    # Another ring than the one-car quick eval: other ids, other numbers.
    (one_car,) = quick_eval[0].glob("eval/*/rollouts.parquet")
    assert rollouts.parent.name != one_car.parent.name
    one = pq.read_table(one_car).to_pandas()
    for policy in ("osl", "fs"):
        four, single = (t.query(f"policy == '{policy}'")["avg_speed"] for t in (table, one))
        assert not np.allclose(four, single)


def test_an_eval_with_several_advised_cars_prints_the_cars_in_each_crash(tmp_path):
    # No safety check and no gap: eight cars told a constant speed crash into their leaders.
    from typer.testing import CliRunner

    from perp_cli.cli import app

    argv = ["eval", "--quick", "--no-progress", "--no-shipped", "--artifacts", str(tmp_path)]
    sets = ["scenario.advised=8", "scenario.ego_safety=off", "scenario.ego_min_gap=0"]
    argv += ["--policy", "osl", "--baselines", "human", *(f"--set={s}" for s in sets)]
    result = CliRunner().invoke(app, argv)
    assert result.exit_code == 0, result.output
    assert "Collisions: the cars in each" in result.output
    # Every OSL rollout crashed here, and each row names an advised car and the IDM car it
    # hit; no advice (every car on IDM) never does.
    rows = [line for line in result.output.splitlines() if line.startswith("│ OSL ")]
    crashes = [row for row in rows if "human_" in row]
    assert len(crashes) == 5
    assert all("advised_" in row or "ego" in row for row in crashes)
    assert not any(line.startswith("│ No advice ") and "human_" in line
                   for line in result.output.splitlines())  # fmt: skip


def test_a_report_over_several_advised_counts_is_the_penetration_table(tmp_path):
    # Two evals at δ = 20, k = 2 and k = 4, of the baselines that need no training.
    from typer.testing import CliRunner

    from perp_cli.cli import app

    root = tmp_path / "store"
    common = ["--quick", "--no-progress", "--no-shipped", "--artifacts", str(root)]
    for k in (2, 4):
        argv = ["eval", *common, "--policy", "osl", "--baselines", "human,fs"]
        result = CliRunner().invoke(app, [*argv, "--set", f"scenario.advised={k}"])
        assert result.exit_code == 0, result.output
    ids = sorted(path.name for path in root.glob("eval/*"))
    result = CliRunner().invoke(app, ["report", *ids, *common, "--format", "markdown"])
    assert result.exit_code == 0, result.output
    assert "Penetration: several advised cars" in result.output
    rows = [line for line in result.output.splitlines() if line.startswith("| OSL |")]
    assert [row.split("|")[2].strip() for row in rows] == ["2", "4"]
    # No advice leaves every car to IDM: the same episodes whatever k, the same fleet speed.
    human = [line.split("|")[3] for line in result.output.splitlines() if "| No advice |" in line]
    assert len(human) == 2 and human[0] == human[1]
    # Each eval printed its own report; the penetration report is the one with the figure.
    (report,) = (path.parent for path in root.glob("report/*/speed_vs_advised.png"))
    assert {p.name for p in report.glob("time_space_*.png")} == {
        "time_space_d20_k2.png", "time_space_d20_k4.png"
    }  # fmt: skip
    # Evals at several counts and several δ are one sentence, not a pooled table.
    other = ["eval", *common, "--policy", "osl", "--delta", "50", "--set", "scenario.advised=2"]
    assert CliRunner().invoke(app, [*other, "--baselines", "human"]).exit_code == 0
    all_ids = sorted(path.name for path in root.glob("eval/*"))
    refused = CliRunner().invoke(app, ["report", *all_ids, *common])
    assert refused.exit_code == 2 and "one hold length" in refused.output


def test_pettingzoos_factory_and_scenario_keys_as_keywords():
    # PettingZoo's convention: the env module's parallel_env(**kwargs), and the scenario's
    # keys taken as plain keywords (advised=4), as scenario=ScenarioConfig(advised=4) does.
    from perp_cli.sim import parallel_env as ring
    from perp_cli.sim.parallel_env import RingParallelEnv

    made = ring.parallel_env(advised=4, **SHORT, action="speed")
    direct = RingParallelEnv(advised=4, **SHORT, action="speed")
    nested = _env(4)
    try:
        assert isinstance(made, RingParallelEnv)
        assert made.options == direct.options == nested.options
        assert made.possible_agents == ["ego", "advised_10", "advised_20", "advised_30"]
        obs, _ = made.reset(seed=3)
        assert set(obs) == set(made.possible_agents)
    finally:
        for env in (made, direct, nested):
            env.close()
    # A key on top of a given scenario sets that key only; the env's own keys stay its own.
    env = RingParallelEnv(scenario=ScenarioConfig(num_vehicles=50), advised=2, **SHORT)
    try:
        assert env.scenario == ScenarioConfig(num_vehicles=50, advised=2)
    finally:
        env.close()
    with pytest.raises(UserError, match=r"RingParallelEnv got unknown keyword\(s\) advise:"):
        RingParallelEnv(advise=4)
    with pytest.raises(UserError, match=r"RingParallelEnv: scenario\.advised"):
        RingParallelEnv(advised=0)
