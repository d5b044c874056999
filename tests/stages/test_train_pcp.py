"""``perp train-pcp`` on the real SUMO ring with real sb3-contrib TRPO, at a tiny scale."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from perp_cli.cli import app
from perp_cli.errors import ArtifactError
from perp_cli.policies import pcp as pcp_policy
from perp_cli.policies.pcp import speeds as pcp_speeds
from perp_cli.stages import train_pcp
from perp_cli.store import Manifest

pytestmark = [pytest.mark.sumo, pytest.mark.slow]
runner = CliRunner()


def test_quick_cli_makes_one_artifact_and_reuses_it(store_root):
    from sb3_contrib import TRPO

    argv = ["train-pcp", "--delta", "20", "--quick", "--no-progress", "--set", "pcp.iterations=2"]
    first = runner.invoke(app, argv)
    assert first.exit_code == 0, first.output
    (pcp_dir,) = (store_root / "pcp").iterdir()
    manifest = Manifest.model_validate_json((pcp_dir / "manifest.json").read_text())
    assert manifest.kind == "pcp" and manifest.config["delta"] == 20
    assert manifest.metrics["iterations"] == 2 and manifest.metrics["sim_steps"] > 0
    assert {"model.zip", "training_curve.parquet"} <= {f.path for f in manifest.files}
    assert any(f.path.startswith("tensorboard/") for f in manifest.files)
    model = TRPO.load(pcp_dir / "model.zip", device="cpu")
    assert model.action_space.n == 18
    second = runner.invoke(app, argv)
    assert second.exit_code == 0 and "cached" in second.output
    assert [p.name for p in (store_root / "pcp").iterdir()] == [pcp_dir.name]


def test_loaded_policy_advises_one_of_the_18_speeds_and_matches_sb3(make_run):
    run = make_run()
    artifact = train_pcp.train_pcp(run, 20)
    advisor = pcp_policy.load(artifact)
    model = pcp_policy.load_model(artifact)
    rng = np.random.default_rng(0)
    for state in rng.uniform(0, 1, size=(50, 3)).astype(np.float32):
        speed = advisor(state)
        assert np.isclose(pcp_speeds(35.0), speed).any()
        action, _ = model.predict(state, deterministic=True)
        assert advisor.action(state) == int(action)


def test_same_seed_same_policy_parameters(make_run, tmp_path):
    """SB3 seeds python, numpy and torch and the env from one seed; on the CPU with one env
    that makes TRPO's updates bitwise repeatable, which this checks on the saved weights."""
    first = train_pcp.train_pcp(make_run(root=tmp_path / "a"), 20)
    second = train_pcp.train_pcp(make_run(root=tmp_path / "b"), 20)
    assert first.id == second.id
    a = pcp_policy.load_model(first).policy.state_dict()
    b = pcp_policy.load_model(second).policy.state_dict()
    assert all(np.array_equal(a[k].numpy(), b[k].numpy()) for k in a)
    # And the same bytes: no wall-clock time, staging path or zip mtime in the checkpoint.
    assert first.file("model.zip").read_bytes() == second.file("model.zip").read_bytes()
    other = train_pcp.train_pcp(make_run("seed=1", root=tmp_path / "c"), 20)
    c = pcp_policy.load_model(other).policy.state_dict()
    assert other.id != first.id
    assert not all(np.array_equal(a[k].numpy(), c[k].numpy()) for k in a)


def test_two_processes(make_run):
    run = make_run("pcp.iterations=3", "pcp.n_envs=2")
    artifact = train_pcp.train_pcp(run, 20)
    metrics = artifact.manifest.metrics
    assert metrics["decisions_per_iteration"] == 2 * 10
    assert metrics["iterations"] == 3


def test_trials_keep_the_best_and_record_all(make_run):
    run = make_run("pcp.iterations=1", "pcp.trials=2", "pcp.trial_rollouts=2")
    metrics = train_pcp.train_pcp(run, 20).manifest.metrics
    trials = metrics["trials"]
    assert [t["trial"] for t in trials] == [0, 1]
    assert len({t["seed"] for t in trials}) == 2
    scores = [t["score_mean_ego_speed"] for t in trials]
    assert metrics["best_trial"] == int(np.argmax(scores))


def test_the_fleet_reward_trains_another_pcp_scored_by_the_fleets_speed(make_run):
    # Two advised cars on the twin, rewarded with the ring's mean speed: its own id, trials
    # scored by the fleet's speed, the curve's ego speed read from the observation.
    sets = ("pcp.iterations=1", "pcp.trials=2", "pcp.trial_rollouts=1", "scenario.advised=2")
    twin = ("pcp.backend=twin", "pcp.update=fast")
    own = train_pcp.train_pcp(make_run(*sets, *twin), 20)
    fleet = train_pcp.train_pcp(make_run(*sets, *twin, "pcp.reward=fleet"), 20)
    assert fleet.id != own.id and fleet.config["pcp"]["reward"] == "fleet"
    assert "reward" not in own.config["pcp"]  # the default leaves every id as it was
    scores = [t["score_mean_fleet_speed"] for t in fleet.manifest.metrics["trials"]]
    assert all(0 < score < 35 for score in scores)
    assert 0 < fleet.manifest.metrics["final_mean_ego_speed"] < 35


def test_corrupted_zip_fails_naming_the_file(make_run, store_root):
    run = make_run(root=store_root)
    artifact = train_pcp.train_pcp(run, 20)
    zip_path = artifact.path / "model.zip"
    data = bytearray(zip_path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    zip_path.write_bytes(bytes(data))
    with pytest.raises(ArtifactError, match=r"model\.zip"):
        pcp_policy.load(run.store.open("pcp", artifact.id))
    verify = runner.invoke(app, ["artifacts", "verify"])
    assert verify.exit_code == 1 and "model.zip" in verify.output and artifact.id in verify.output
    sets = [arg for item in _tiny() for arg in ("--set", item)]
    collect = runner.invoke(app, ["collect", "--delta", "20", "--no-progress", *sets])
    assert collect.exit_code == 1 and "model.zip" in collect.output


def _tiny():
    from conftest import TINY

    return TINY
