"""Several lanes through the CLI (#41): the quick chain on a two-lane ring, real SUMO and real
TRPO end to end, prints a lane-change table; the twin refuses two lanes before any work."""

from __future__ import annotations

import pandas as pd
import pytest
from typer.testing import CliRunner

from perp_cli.cli import app
from perp_cli.store import ArtifactStore

runner = CliRunner()
pytestmark = pytest.mark.sumo


def test_the_quick_eval_on_two_lanes_prints_its_lane_changes(store_root):
    result = runner.invoke(app, ["eval", "--quick", "--no-progress", "--set", "scenario.lanes=2"])
    assert result.exit_code == 0, result.output
    assert "Lane changes per" in result.output  # the title, wrapped to the width
    evals = list(ArtifactStore(store_root).manifests("eval"))
    assert len(evals) == 1 and evals[0].config["scenario"]["lanes"] == 2
    rollouts = pd.read_parquet(store_root / "eval" / evals[0].id / "rollouts.parquet")
    assert (rollouts["lane_changes"] > 0).any()
    trajectories = pd.read_parquet(store_root / "eval" / evals[0].id / "trajectories.parquet")
    assert set(trajectories["lane"]) == {0, 1}


@pytest.mark.parametrize(
    "argv",
    [
        ["train-pcp", "--quick", "--set", "pcp.backend=twin", "--set", "scenario.lanes=2"],
        ["eval", "--quick", "--set", "residual.backend=twin", "--set", "scenario.lanes=2"],
    ],
)
def test_the_twin_refuses_two_lanes_in_one_sentence_writing_nothing(argv, store_root):
    result = runner.invoke(app, argv)
    assert result.exit_code == 2, result.output
    assert "one-lane ring" in result.output and "SUMO" in result.output
    assert "Traceback" not in result.output
    assert not store_root.exists() or not any(store_root.rglob("*"))


def test_a_policy_is_judged_on_another_ring_without_retraining(store_root):
    first = runner.invoke(app, ["eval", "--quick", "--no-progress"])
    assert first.exit_code == 0, first.output
    store = ArtifactStore(store_root)
    trained = {m.id for m in store.manifests() if m.kind in ("pcp", "residual", "dti")}
    sets = ["--set", "eval.scenario.lanes=2", "--set", "eval.scenario.num_vehicles=30"]
    judged = runner.invoke(app, ["eval", "--quick", "--no-progress", *sets])
    assert judged.exit_code == 0, judged.output
    assert "plan: 1 artifact(s) to build" in judged.output  # the eval alone
    assert {m.id for m in store.manifests() if m.kind in ("pcp", "residual", "dti")} == trained
    evals = {m.id: m for m in store.manifests("eval")}
    assert len(evals) == 2
    other = next(m for m in evals.values() if m.config["eval"].get("scenario"))
    plain = next(m for m in evals.values() if not m.config["eval"].get("scenario"))
    assert sorted(r.id for r in other.inputs) == sorted(r.id for r in plain.inputs)
    rollouts = pd.read_parquet(store_root / "eval" / other.id / "rollouts.parquet")
    assert "lane_changes" in rollouts.columns
    trajectories = pd.read_parquet(store_root / "eval" / other.id / "trajectories.parquet")
    assert trajectories["vehicle"].nunique() == 30
    assert "eval.scenario" in judged.output and "scenario.num_vehicles = 30" in judged.output


def test_an_unknown_eval_scenario_key_is_one_sentence(store_root):
    result = runner.invoke(app, ["eval", "--quick", "--set", "eval.scenario.lanez=2"])
    assert result.exit_code == 2 and "eval.scenario has no key 'lanez'" in result.output
    assert not store_root.exists() or not any(store_root.rglob("*"))
