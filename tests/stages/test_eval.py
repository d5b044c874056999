"""``perp eval`` and ``perp report`` end to end on the real pipeline at a tiny scale."""

from __future__ import annotations

import io
import json
import re

import numpy as np
import pyarrow.csv as pacsv
import pytest
from typer.testing import CliRunner

from perp_cli.cli import app
from perp_cli.config import ScenarioConfig
from perp_cli.errors import UserError
from perp_cli.pipeline.rollouts import PolicySpec, RolloutTask, run_rollouts
from perp_cli.policies.osl import equilibrium_speed
from perp_cli.report.tables import summarize
from perp_cli.stages import evaluate, plan

pytestmark = [pytest.mark.sumo, pytest.mark.slow]
runner = CliRunner()


def _sets():
    from conftest import TINY

    return [arg for item in TINY for arg in ("--set", item)]


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    root = tmp_path_factory.mktemp("store")
    argv = ["eval", "--delta", "20", "--build-missing", "--no-progress", "--artifacts", str(root)]
    result = runner.invoke(app, [*argv, *_sets()])
    assert result.exit_code == 0, result.output
    return root, result.output


def test_eval_prints_every_policy_row(evaluated):
    _, output = evaluated
    for name in ("OSL", "PCP", "V-RP", "TA-RP", "PeRP", "Optimal"):
        assert name in output
    assert "(paper)" in output


def test_same_eval_twice_same_parquet_bytes(evaluated, tmp_path):
    root, _ = evaluated
    from perp_cli.store import ArtifactStore

    (first,) = ArtifactStore(root).manifests("eval")
    argv = ["eval", "--delta", "20", "--no-progress", "--artifacts", str(root), "--force"]
    result = runner.invoke(app, [*argv, *_sets()])
    assert result.exit_code == 0, result.output
    (second,) = ArtifactStore(root).manifests("eval")
    digest = lambda m: next(f.sha256 for f in m.files if f.path == "rollouts.parquet")  # noqa: E731
    assert second.id == first.id and second.created_utc >= first.created_utc
    assert digest(second) == digest(first)


@pytest.mark.parametrize("fmt", ["csv", "json", "latex", "markdown"])
def test_every_report_format_parses(evaluated, fmt):
    root, _ = evaluated
    argv = ["report", "--latest", "--format", fmt, "--artifacts", str(root)]
    result = runner.invoke(app, [*argv, *_sets()])
    assert result.exit_code == 0, result.output
    text = result.stdout
    if fmt == "csv":
        table = pacsv.read_csv(io.BytesIO(text.encode()))
        assert table.num_rows > 0
    elif fmt == "json":
        assert isinstance(json.loads(text), list)
    elif fmt == "latex":
        assert "\\toprule" in text and "\\bottomrule" in text
    else:
        assert "PeRP" in text and "|" in text


def test_report_writes_figures(evaluated, tmp_path):
    root, _ = evaluated
    out = tmp_path / "out"
    argv = ["report", "--latest", "--out", str(out), "--artifacts", str(root)]
    result = runner.invoke(app, [*argv, *_sets()])
    assert result.exit_code == 0, result.output
    for name in ("speed_vs_delta.png", "time_space_d20.png", "dti_latent.png", "tables.tex"):
        assert (out / name).is_file(), name
        if name.endswith(".png"):
            assert (out / name).read_bytes().startswith(b"\x89PNG")


def test_missing_input_without_build_missing_names_the_command(make_run):
    run = make_run()
    with pytest.raises(UserError, match=r"perp train-pcp --delta 20"):
        evaluate.evaluate_deltas(run, [20], ["pcp"], plan.need(run))


def test_no_pcp_in_store_says_what_to_do(store_root, monkeypatch):
    monkeypatch.setenv("PERP_SHIPPED_STORE", "")
    result = runner.invoke(app, ["eval", "--no-progress"])
    assert result.exit_code == 2 and "perp train-pcp" in result.output


def test_an_empty_store_evaluates_the_shipped_policies(evaluated, tmp_path, monkeypatch):
    """A store with no policies reads them from the shipped one, says so, writes only its own."""
    shipped, _ = evaluated
    monkeypatch.setenv("PERP_SHIPPED_STORE", str(shipped))
    before = sorted(p.name for p in (shipped / "eval").iterdir())
    mine = tmp_path / "mine"
    result = runner.invoke(
        app, ["eval", "--delta", "20", "--no-progress", "--artifacts", str(mine), *_sets()]
    )
    assert result.exit_code == 0, result.output
    assert result.output.count("reading artifacts from the shipped store") == 1
    assert "PeRP" in result.output
    assert sorted(p.name for p in (shipped / "eval").iterdir()) == before
    assert not (mine / "pcp").exists()


def test_colliding_rollouts_are_counted_and_left_out():
    """Three rollouts of a reckless 35 m/s advice with SUMO's safety off (they collide) and
    three of the OSL advice (they do not), put under one label: the summary must drop exactly
    the colliding ones from the speed and count them."""
    reckless = ScenarioConfig(ego_safety="off")
    tasks = [
        RolloutTask(
            PolicySpec("osl", "constant", {"scenario": scenario}, advice=advice),
            20,
            i,
            seed=100 + i,
            trait_mu=0.0,
            warmup_steps=150,
            horizon=600,
            trajectory=False,
        )
        for i, (scenario, advice) in enumerate(
            [(reckless, 35.0)] * 3 + [(ScenarioConfig(), equilibrium_speed())] * 3
        )
    ]
    import pandas as pd

    rows = pd.DataFrame([row for row, _ in run_rollouts(tasks, jobs=1)])
    assert rows.collided.tolist() == [True] * 3 + [False] * 3
    assert (rows.collision_step[:3] >= 0).all() and (rows.collision_step[3:] == -1).all()
    summary = summarize(rows, resamples=200).iloc[0]
    assert summary.n_rollouts == 6 and summary.collisions == 3 and summary.n_kept == 3
    assert summary.avg_speed_mean == pytest.approx(rows.avg_speed[3:].mean())
    assert np.isfinite(summary.avg_speed_std)


def test_report_needs_evals(store_root):
    # An empty store: run perp eval. Over the shipped store, whose evals are of its own
    # config: the flag that finds them (tests/stages/test_shipped_configs.py has the details).
    result = runner.invoke(app, ["report", "--latest", "--no-shipped"])
    assert result.exit_code == 2 and "run `perp eval` first" in result.output
    result = runner.invoke(app, ["report", "--latest"])
    assert result.exit_code == 2 and "results/paper/config.toml to find 5" in result.output


def test_jobs_do_not_change_results():
    osl = PolicySpec("osl", "constant", {"scenario": ScenarioConfig()}, advice=8.0)
    tasks = [
        RolloutTask(
            osl, 20, i, seed=i, trait_mu=2.5, warmup_steps=150, horizon=100, trajectory=False
        )
        for i in range(3)
    ]
    serial = [row for row, _ in run_rollouts(tasks, jobs=1)]
    parallel = [row for row, _ in run_rollouts(tasks, jobs=2)]
    assert serial == parallel


def test_no_advice_leaves_the_ego_an_idm_human_whatever_the_trait():
    """``human``: no speed is commanded, the ego keeps its minGap and speed mode, and the
    driver's trait changes nothing (there is no advice to offset)."""
    from perp_cli.sim import RingEnv
    from perp_cli.sim.ring_env import libsumo

    speeds = {}
    for trait in (-5.0, 5.0):
        env = RingEnv(hold_length=5, warmup_steps=300, horizon=200, trait_mu=trait, action="none")
        try:
            env.reset(seed=3)
            assert libsumo.vehicle.getMinGap(env.ego_id) == pytest.approx(2.0)
            assert libsumo.vehicle.getSpeedMode(env.ego_id) == 31  # SUMO's default
            done, trace = False, []
            while not done:
                _, _, terminated, truncated, _ = env.step(0)
                trace.append(libsumo.vehicle.getSpeed(env.ego_id))
                done = terminated or truncated
            speeds[trait] = trace
        finally:
            env.close()
    assert speeds[-5.0] == speeds[5.0] and max(speeds[5.0]) > 0


def test_quick_eval_prints_every_baseline_row(quick_eval):
    _, result = quick_eval  # `perp eval --quick --baselines osl,human,fs,pi` (conftest)
    tables = result.stdout.split("Table I")[1]
    for name in ("No advice", "OSL", "FollowerStopper", "PI-Sat", "PeRP"):
        assert name in tables, name
    assert "PeRP − No advice" in result.stdout


def test_report_of_an_eval_prints_what_the_eval_printed(quick_eval):
    """Once, `perp eval --quick` bootstrapped 200 times and `perp report EVAL_ID` (under the
    default config) 2000: two sets of CIs for one eval. The report takes its statistics from
    the eval, so it is the very report the eval printed."""
    root, evaluated = quick_eval
    (eval_dir,) = (root / "eval").iterdir()
    report = runner.invoke(app, ["report", eval_dir.name, "--artifacts", str(root), "--no-shipped"])
    assert report.exit_code == 0, report.output
    assert report.stdout == evaluated.stdout and "(paper)" in report.stdout
    made = re.findall(r"report (report-[0-9a-f]+):", evaluated.stderr)
    assert made and made == re.findall(r"report (report-[0-9a-f]+):", report.stderr)


@pytest.fixture(scope="module")
def ring_of_50(tmp_path_factory):
    """A quick eval of the baselines that learn nothing on a 50-car ring (seconds)."""
    root = tmp_path_factory.mktemp("ring-of-50")
    argv = ["eval", "--quick", "--policy", "osl", "--baselines", "human", "--set",
            "scenario.num_vehicles=50", "--no-progress", "--no-shipped", "--artifacts",
            str(root)]  # fmt: skip
    result = runner.invoke(app, argv)
    assert result.exit_code == 0, result.output
    return root, result


def test_a_50_car_eval_prints_no_paper_row(ring_of_50):
    """The paper's numbers are of its 40-car ring: beside another they are left out, by
    `perp eval` and `perp report --compare-paper` alike, and each says why once."""
    root, evaluated = ring_of_50
    (eval_dir,) = (root / "eval").iterdir()
    argv = ["report", eval_dir.name, "--compare-paper", "--artifacts", str(root), "--no-shipped"]
    reported = runner.invoke(app, argv)
    assert reported.exit_code == 0, reported.output
    for result in (evaluated, reported):
        assert "(paper)" not in result.stdout and "Optimal (" not in result.stdout
        assert "Δ (paper)" not in result.stdout and "8.650" not in result.stdout
        assert result.stderr.count("the paper's numbers are left out") == 1
        assert "scenario.num_vehicles = 50" in result.stderr
    assert reported.stdout == evaluated.stdout
