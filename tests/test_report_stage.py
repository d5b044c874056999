"""``perp report --latest`` picks evals run on the current scenario (pure store logic: the
eval artifacts here are stand-ins holding a placeholder file, no simulation)."""

from __future__ import annotations

from perp_cli.config import PerpConfig, ScenarioConfig
from perp_cli.stages.report import latest_evals


def _eval(store, delta: int, safety: str) -> str:
    scenario = ScenarioConfig(ego_safety=safety).model_dump(mode="json")
    config = {"delta": delta, "scenario": scenario}
    aid = f"eval-d{delta}-{safety}"

    def make(directory):
        (directory / "rollouts.parquet").write_text("stand-in")
        return {}

    store.build("eval", aid, config=config, seed=0, inputs=[], make=make)
    return aid


def test_latest_never_mixes_scenarios(make_run):
    run = make_run("scenario.ego_safety=sumo")
    sumo_20 = _eval(run.store, 20, "sumo")
    _eval(run.store, 20, "reference")  # newer, but another scenario
    sumo_50 = _eval(run.store, 50, "sumo")
    assert [a.id for a in latest_evals(run)] == [sumo_20, sumo_50]
    default_run = make_run(root=run.store.root)
    assert PerpConfig().scenario.ego_safety == "reference"
    assert [a.id for a in latest_evals(default_run)] == ["eval-d20-reference"]
