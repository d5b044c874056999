"""Residual policies on a frozen PCP: inputs, ids, the advised speed, PeRP's latent, rewards."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from typer.testing import CliRunner

from perp_cli import pipeline
from perp_cli.cli import app
from perp_cli.errors import UserError
from perp_cli.names import VARIANTS
from perp_cli.policies import residual as residual_policy
from perp_cli.stages import plan, train_perp

pytestmark = [pytest.mark.sumo, pytest.mark.slow]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """Every variant trained at the tiny scale in one store (PCP, dataset, DTI built on the way)."""
    from conftest import TINY

    from perp_cli.config import resolve_config
    from perp_cli.pipeline.runtime import Run
    from perp_cli.store import ArtifactStore

    cfg = resolve_config([], TINY)
    run = Run(
        cfg=cfg,
        store=ArtifactStore(tmp_path_factory.mktemp("store")),
        build_missing=True,
        command=["pytest"],
    )
    return run, {v: plan.build(run, pipeline.residual(20, v)) for v in VARIANTS}


def test_each_variant_lists_its_inputs(trained):
    run, artifacts = trained
    kinds = {v: sorted(i.kind for i in a.manifest.inputs) for v, a in artifacts.items()}
    assert kinds == {"perp": ["dti", "pcp"], "vrp": ["pcp"], "tarp": ["pcp"]}
    for variant, artifact in artifacts.items():
        assert artifact.config["variant"] == variant and artifact.config["residual"]["reward"]
        for record in artifact.manifest.inputs:
            assert record.manifest_sha256 == run.store.open(record.kind, record.id).manifest_sha256


def test_another_pcp_changes_the_residual_id(trained, make_run):
    run, artifacts = trained
    assert train_perp.residual_id(run, 20, "vrp") == artifacts["vrp"].id
    # A PCP trained longer is another PCP: the residual on it is another residual.
    longer = make_run("pcp.iterations=3", root=run.store.root)
    assert train_perp.residual_id(longer, 20, "vrp") != artifacts["vrp"].id
    assert train_perp.find(longer, 20, "vrp") is None


def test_trials_on_the_twin_keep_the_best_by_sumo_fleet_speed(trained, make_run):
    run, artifacts = trained
    # trials = 1 is the setting's default: the single training, under the same id.
    assert train_perp.residual_id(make_run("residual.trials=1", root=run.store.root), 20, "vrp") \
        == artifacts["vrp"].id  # fmt: skip
    trials = make_run(
        "residual.trials=2", "residual.trial_rollouts=2", "residual.backend=twin",
        "residual.twin_rings=4", root=run.store.root,
    )  # fmt: skip
    artifact = plan.build(trials, pipeline.residual(20, "vrp"))
    assert artifact.id != artifacts["vrp"].id
    m = artifact.manifest.metrics
    assert [t["trial"] for t in m["trials"]] == [0, 1] and m["backend"] == "twin"
    scores = [t["score_fleet_speed"] for t in m["trials"]]
    assert all(2.0 < s < 20.0 for s in scores) and len({t["seed"] for t in m["trials"]}) == 2
    assert m["best_trial"] == int(np.argmax(scores))
    # The first trial's seed is the single training's.
    assert m["trials"][0]["seed"] == artifacts["vrp"].manifest.metrics["seed"]


def test_a_residual_trains_with_the_fast_update_on_the_twin(trained, make_run):
    run, artifacts = trained
    fast = make_run(
        "residual.backend=twin", "residual.twin_rings=4", "residual.update=fast",
        root=run.store.root,
    )  # fmt: skip
    artifact = plan.build(fast, pipeline.residual(20, "tarp"))
    assert artifact.id != artifacts["tarp"].id
    assert artifact.manifest.metrics["update"] == "fast"
    assert artifact.manifest.config["residual"]["update"] == "fast"
    model = residual_policy.load_model(artifact)  # an sb3-contrib TRPO, nothing unpickled
    action, _ = model.predict(np.zeros(model.observation_space.shape, dtype=np.float32))
    assert action.shape == model.action_space.shape and np.isfinite(action).all()


def _rollout(run, artifact, variant, steps=15):
    from perp_cli.sim import RingEnv

    inputs = [run.store.open(i.kind, i.id) for i in artifact.manifest.inputs]
    kwargs = train_perp.env_kwargs(run, 20, variant, inputs)
    advisor = residual_policy.load(artifact)
    env = RingEnv(
        **{
            **kwargs,
            "warmup_steps": 150,
            "horizon": 20 * steps,
            "trait_mu": 2.5,
            "return_window": True,
        }
    )
    records = []
    try:
        obs, info = env.reset(seed=3)
        for _ in range(steps):
            residual = advisor.residual(obs)
            expected = advisor(obs)
            base = kwargs["base_policy"](obs[:3])
            next_obs, reward, terminated, truncated, info = env.step(np.array([residual]))
            records.append((obs, residual, expected, base, reward, info))
            obs = next_obs
            if terminated or truncated:
                break
    finally:
        env.close()
    return kwargs, records


@pytest.mark.parametrize("variant", VARIANTS)
def test_advised_speed_is_clipped_base_plus_residual(trained, variant):
    run, artifacts = trained
    _, records = _rollout(run, artifacts[variant], variant)
    for obs, residual, expected, base, _, info in records:
        advised = info["advised_speed"]
        assert 0.0 <= advised <= 35.0
        assert advised == pytest.approx(np.clip(base + residual, 0, 35), abs=1e-4)
        assert advised == pytest.approx(expected, abs=1e-4)
        assert obs[3] * 35 == pytest.approx(base, abs=1e-4)


def test_perp_observes_the_latent_of_exactly_the_last_20_sim_steps(trained):
    run, artifacts = trained
    kwargs, records = _rollout(run, artifacts["perp"], "perp")
    encoder = kwargs["trait_encoder"]
    for (_, _, _, _, _, info), (next_obs, *_rest) in itertools.pairwise(records):
        window = info["window"]
        assert window.shape == (20, 3)
        np.testing.assert_allclose(next_obs[4:], encoder(window), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(window[-1], next_obs[:3], atol=1e-6)


def test_unknown_variant_exits_2_listing_them(store_root):
    result = CliRunner().invoke(app, ["train-perp", "--variant", "xrp"])
    assert result.exit_code == 2 and "perp, vrp, tarp" in result.output


def test_missing_inputs_name_the_command(make_run):
    run = make_run()
    with pytest.raises(UserError, match=r"perp train-pcp --delta 20"):
        plan.build(run, pipeline.residual(20, "vrp"))


def test_perp_without_a_dataset_names_collect(make_run):
    from perp_cli.stages import train_pcp

    run = make_run()
    train_pcp.train_pcp(run, 20)
    with pytest.raises(UserError, match=r"perp collect --delta 20"):
        plan.build(run, pipeline.residual(20, "perp"))


@pytest.mark.parametrize("reward", ["paper", "speed"])
def test_reward_matches_the_formula_on_a_hand_checked_step(reward):
    """Perfect driver, δ = 1, base advice 10 m/s, residual +2: a_driver = 12, so the paper's
    reward is (12 − |12 − 10|)/35 = 10/35; 'speed' is the ego's speed after the step / 35."""
    from perp_cli.sim import RingEnv

    env = RingEnv(
        hold_length=1,
        warmup_steps=150,
        horizon=10,
        driver="perfect",
        action="residual",
        base_policy=lambda s: 10.0,
        observe=("base_speed",),
        reward=reward,
        ego_safety="off",
    )
    try:
        env.reset(seed=0)
        obs, value, *_, info = env.step(np.array([2.0], dtype=np.float32))
    finally:
        env.close()
    assert info["driver_speed"] == pytest.approx(12.0)
    if reward == "paper":
        assert value == pytest.approx(10.0 / 35.0, abs=1e-6)
    else:
        assert value == pytest.approx(obs[0], abs=1e-6)
