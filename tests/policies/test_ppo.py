"""PPO beside TRPO (``pcp.algorithm`` / ``residual.algorithm = "ppo"``): real
Stable-Baselines3 PPO for a few iterations on both backends, its own ids, the same loading
and advice as a TRPO artifact, and one sentence for a combination that cannot train."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from perp_cli import pipeline
from perp_cli.cli import app
from perp_cli.policies import pcp as pcp_policy
from perp_cli.policies import residual as residual_policy
from perp_cli.policies.pcp import speeds as pcp_speeds
from perp_cli.stages import plan, train_pcp

pytestmark = [pytest.mark.sumo, pytest.mark.slow]
runner = CliRunner()
TWIN = ("pcp.backend=twin", "pcp.twin_rings=4")


@pytest.mark.parametrize("backend", [(), TWIN], ids=["sumo", "twin"])
def test_a_ppo_pcp_trains_loads_and_advises_one_of_the_levels(make_run, backend):
    trpo = train_pcp.train_pcp(make_run("pcp.iterations=2", *backend), 20)
    ppo = train_pcp.train_pcp(make_run("pcp.iterations=2", "pcp.algorithm=ppo", *backend), 20)
    assert ppo.id != trpo.id
    assert ppo.config["pcp"]["algorithm"] == "ppo" and "algorithm" not in trpo.config["pcp"]
    # PPO's own keys enter its id, and only its: a TRPO's config never holds them.
    assert ppo.config["pcp"]["clip_range"] == 0.2 and "clip_range" not in trpo.config["pcp"]
    assert ppo.manifest.metrics["iterations"] == 2
    assert any("/ppo_1/" in f.path for f in ppo.manifest.files)  # its TensorBoard run
    advisor, model = pcp_policy.load(ppo), pcp_policy.load_model(ppo)
    assert type(model).__name__ == "PPO"
    for state in np.random.default_rng(0).uniform(0, 1, size=(20, 3)).astype(np.float32):
        assert np.isclose(pcp_speeds(35.0), advisor(state)).any()
        action, _ = model.predict(state, deterministic=True)
        assert advisor.action(state) == int(action)


def test_ppo_is_repeatable_and_its_hyperparameters_reach_it(make_run, tmp_path):
    sets = ("pcp.iterations=2", "pcp.algorithm=ppo", *TWIN)
    first = train_pcp.train_pcp(make_run(*sets, root=tmp_path / "a"), 20)
    again = train_pcp.train_pcp(make_run(*sets, root=tmp_path / "b"), 20)
    assert first.id == again.id
    assert first.file("model.zip").read_bytes() == again.file("model.zip").read_bytes()
    clipped = train_pcp.train_pcp(make_run(*sets, "pcp.clip_range=0.05", root=tmp_path / "c"), 20)
    assert clipped.id != first.id
    assert pcp_policy.load_model(clipped).clip_range(1.0) == pytest.approx(0.05)


def test_a_ppo_residual_trains_on_its_ppo_pcp(make_run):
    run = make_run(
        "pcp.algorithm=ppo", "residual.algorithm=ppo", "residual.backend=twin",
        "residual.twin_rings=4", build_missing=True,
    )  # fmt: skip
    artifact = plan.build(run, pipeline.residual(20, "vrp"))
    assert artifact.config["residual"]["algorithm"] == "ppo"
    model = residual_policy.load_model(artifact)
    assert type(model).__name__ == "PPO"
    action, _ = model.predict(np.zeros(model.observation_space.shape, dtype=np.float32))
    assert action.shape == model.action_space.shape and np.isfinite(action).all()


def test_ppo_with_the_fast_trpo_update_is_one_sentence_and_writes_nothing(store_root):
    argv = ["train-pcp", "--quick", "--set", "pcp.algorithm=ppo", "--set", "pcp.update=fast",
            "--artifacts", str(store_root)]  # fmt: skip
    result = runner.invoke(app, argv)
    assert result.exit_code == 2
    assert "update 'fast' is perp's computation of TRPO's update" in result.output
    assert "set update = 'sb3-contrib'" in result.output
    assert not store_root.exists() or not any(store_root.rglob("manifest.json"))
