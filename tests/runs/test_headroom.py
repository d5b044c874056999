"""What advice could do (design §6.6): evals under any driver model, the oracle baselines,
and the headroom study (its quick grid built for real; the shipped store checked)."""

from __future__ import annotations

import pandas as pd
import pytest
from conftest import claims_markdown
from typer.testing import CliRunner

from perp_cli.cli import app
from perp_cli.config import resolve_config
from perp_cli.errors import UserError
from perp_cli.pipeline.runtime import EXPERIMENTS_DIR, Run, open_store
from perp_cli.runs import headroom, study

runner = CliRunner()
STUDY = EXPERIMENTS_DIR / "headroom.toml"
STORE = EXPERIMENTS_DIR / "results" / "headroom"


def _rollouts(root, eval_id):
    return pd.read_parquet(root / "eval" / eval_id / "rollouts.parquet")


def test_eval_under_a_perfect_driver_prints_the_oracle_and_names_the_driver(quick_eval, tmp_path):
    import shutil

    # A copy of the session's quick store: the trained policies come cached, and the tests
    # that read that store's one eval and report do not see this one.
    root = tmp_path / "store"
    shutil.copytree(quick_eval[0], root)
    argv = ["eval", "--quick", "--no-progress", "--no-shipped", "--artifacts", str(root)]
    result = runner.invoke(
        app, [*argv, "--driver", "perfect", "--baselines", "human,osl,osl-oracle"]
    )
    assert result.exit_code == 0, result.output
    assert "OSL oracle" in result.stdout
    assert "Judged under the driver model 'perfect' (eval.driver)" in result.stdout
    # The paper's numbers are of its driver: none beside a perfect follower's.
    assert "(paper)" not in result.stdout
    (eval_id,) = {line.split("From ")[1].split(".")[0] for line in result.stdout.splitlines()
                  if "From eval-" in line and "Judged" in line}  # fmt: skip
    rollouts = _rollouts(root, eval_id)
    # With a perfect driver (no trait) the oracle is OSL, rollout for rollout.
    osl, oracle = (rollouts.loc[rollouts.policy == p].reset_index(drop=True) for p in
                   ("osl", "osl-oracle"))  # fmt: skip
    pd.testing.assert_series_equal(osl["avg_speed"], oracle["avg_speed"])
    assert (rollouts["trait_mu"] == 0).all()


def test_an_unknown_driver_is_one_sentence_listing_the_models(tmp_path):
    argv = ["eval", "--quick", "--driver", "nosuch", "--artifacts", str(tmp_path)]
    result = runner.invoke(app, argv)
    assert result.exit_code == 2
    assert "--driver 'nosuch' is not one of: trait, perfect, reaction, correlated" in result.output
    assert not list(tmp_path.glob("*/*/manifest.json"))


def test_a_driver_changes_the_eval_id_only_away_from_the_papers():
    run = Run(cfg=resolve_config([EXPERIMENTS_DIR / "quick.toml"]), store=None)
    from perp_cli import pipeline

    paper = pipeline.artifact_id(run, pipeline.evaluation(20, ["osl"]))
    for sets in (["eval.driver=trait"], ["eval.driver=trait", "driver.reaction_time=3"]):
        again = Run(cfg=resolve_config([EXPERIMENTS_DIR / "quick.toml"], sets), store=None)
        assert pipeline.artifact_id(again, pipeline.evaluation(20, ["osl"])) == paper
    others = set()
    for sets in (["driver.offset_std=0.5"], ["eval.driver=reaction"],
                 ["eval.driver=reaction", "driver.reaction_time=3"]):  # fmt: skip
        cfg = resolve_config([EXPERIMENTS_DIR / "quick.toml"], sets)
        others.add(pipeline.artifact_id(Run(cfg=cfg, store=None), pipeline.evaluation(20, ["osl"])))
    assert paper not in others and len(others) == 3


def test_a_headroom_study_trains_nothing(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(
        '[study]\nname = "bad"\negos = ["e.toml"]\ndeltas = [20]\n'
        '[study.drivers]\nperfect = ["eval.driver=perfect"]\n'
    )
    (tmp_path / "e.toml").write_text("")
    with pytest.raises(UserError, match="evaluates its baselines only"):
        study.load(path)


@pytest.mark.slow
def test_the_quick_headroom_study_builds_and_reports(tmp_path):
    argv = ["study", str(STUDY), "--quick", "--artifacts", str(tmp_path), "--format", "markdown"]
    result = runner.invoke(app, argv)
    assert result.exit_code == 0, result.output
    assert "Headroom: what advice could do, δ = 20, ego human-gap" in result.stdout
    assert "Uniform-flow bound" in result.stdout and "OSL oracle" in result.stdout
    spec = study.load(STUDY, quick=True)
    run = Run(cfg=resolve_config(), store=open_store(tmp_path, shipped=False))
    jobs = headroom.plan(run, spec)
    # Per count one eval of no advice and one per driver cell, nothing trained.
    assert len(jobs) == len(spec.advised) * (1 + len(spec.drivers))
    assert {j.kind for j in jobs} == {"eval"}
    # Under the paper's driver the oracle is not OSL: it subtracts each car's trait.
    gains, bound, optimal, _ = headroom.gains(run, spec, jobs, spec.egos[0], 20)
    assert optimal == pytest.approx(8.689, abs=0.01)  # v_eq of the 40-car ring
    by = gains.set_index(["advised", "policy"])["mean_diff"]
    assert by[(1, "osl-oracle")] != by[(1, "osl")]
    assert set(bound) == set(spec.advised) and all(b > 0 for b in bound.values())
    again = ["report", "--claims", str(STUDY), "--quick", "--format", "markdown"]
    report = runner.invoke(app, [*again, "--artifacts", str(tmp_path)])
    assert report.exit_code == 0, report.output
    assert report.stdout == result.stdout


def test_the_heatmap_has_a_panel_per_advice_and_a_cell_per_driver_and_k(tmp_path):
    from perp_cli.report.figures import headroom_heatmap

    # Stand-in gains (pure figure logic): two cells, two counts, two advices.
    gains = pd.DataFrame.from_records([
        {"driver": d, "advised": k, "policy": p, "mean_diff": g, "ci_low": g - 0.1,
         "ci_high": g + 0.1, "n_pairs": 5, "collisions": 0, "n_rollouts": 5}
        for d, k, p, g in [("perfect", 1, "osl", 0.2), ("perfect", 4, "osl", 0.4),
                           ("trait", 1, "osl", -1.5), ("trait", 4, "osl-oracle", 0.05),
                           ("trait", 4, "osl", float("nan"))]  # every pair crashed
    ])  # fmt: skip
    path = tmp_path / "heat.png"
    figure = headroom_heatmap(gains, path, ["perfect", "trait"], "stand-in")
    panels = [a for a in figure.axes if a.get_title()]
    assert [a.get_title() for a in panels] == ["OSL", "OSL oracle"]
    texts = sorted(t.get_text() for t in panels[0].texts)
    assert texts == ["+0.20*", "+0.40*", "-1.50*", "0/5\ncrashed"]
    assert [t.get_text() for t in panels[1].texts] == ["+0.05"]  # its CI spans 0
    assert path.stat().st_size > 0


shipped = pytest.mark.skipif(
    not (STORE / "README.md").is_file(),
    reason="the headroom study has not been shipped (perp study experiments/headroom.toml)",
)


@shipped
def test_the_shipped_headroom_store_verifies_and_holds_the_whole_plan(tmp_path):
    result = runner.invoke(app, ["artifacts", "verify", "--artifacts", str(STORE)])
    assert result.exit_code == 0, result.output
    spec = study.load(STUDY)
    run = Run(cfg=resolve_config(), store=open_store(tmp_path))
    jobs = headroom.plan(run, spec)
    assert len(jobs) == 2 * 3 * (1 + 8)
    assert all(run.store.exists("eval", j.artifact_id) for j in jobs)
    planned = {j.artifact_id for j in jobs}
    assert {p.name for p in (STORE / "eval").glob("*")} == planned
    # Built in portable mode: another x86-64 machine rebuilds it bit for bit.
    assert all(run.store.open("eval", a, verify=False).config.get("runtime") == {"portable": True}
               for a in planned)  # fmt: skip


@shipped
def test_the_headroom_readme_tables_are_the_reports(tmp_path):
    tables = claims_markdown(STUDY, tmp_path)
    assert "Headroom: what advice could do" in tables
    assert tables in (STORE / "README.md").read_text()
