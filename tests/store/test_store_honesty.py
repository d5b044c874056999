"""The store never hands back a wrong, stale or mixed artifact: each way it once did, replayed
on a tiny store built by the real pipeline (real SUMO, real TRPO, TINY scale), must now give
the matching artifact, a new id, or a one-sentence refusal."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from perp_cli import pipeline
from perp_cli.cli import app
from perp_cli.errors import UserError
from perp_cli.stages import collect, evaluate, plan, train_dti, train_pcp, train_perp
from perp_cli.store import ArtifactStore

pytestmark = [pytest.mark.sumo, pytest.mark.slow]
runner = CliRunner()


def _sets(*extra: str) -> list[str]:
    from conftest import TINY

    return [arg for item in (*TINY, *extra) for arg in ("--set", item)]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """A TINY store holding every stage of δ = 20 (PCP, dataset, DTI, the three residuals,
    an eval of every policy and its report)."""
    root = tmp_path_factory.mktemp("built")
    argv = ["eval", "--delta", "20", "--build-missing", "--no-progress", "--no-shipped"]
    result = runner.invoke(app, [*argv, "--artifacts", str(root), *_sets()])
    assert result.exit_code == 0, result.output
    return root


def _run(root, *overrides: str, **kwargs):
    from conftest import TINY

    from perp_cli.config import resolve_config
    from perp_cli.pipeline.runtime import Run
    from perp_cli.store import ArtifactStore

    cfg = resolve_config([], [*TINY, *overrides])
    return Run(cfg=cfg, store=ArtifactStore(root), command=["pytest"], **kwargs)


# --------------------------------------------------------------------------- stale lookups


def test_a_dti_setting_changes_the_perp_it_finds(built):
    """Once, `--set dti.hidden_size=64` still found the PeRP trained on the old DTI."""
    run = _run(built)
    assert train_perp.find(run, 20, "perp") is not None
    changed = _run(built, "dti.hidden_size=64")
    assert train_dti.dti_id(changed) != train_dti.dti_id(run)
    assert train_perp.residual_id(changed, 20, "perp") != train_perp.residual_id(run, 20, "perp")
    assert train_perp.find(changed, 20, "perp") is None
    # V-RP stands on no DTI: the same artifact serves both configs.
    assert train_perp.find(changed, 20, "vrp").id == train_perp.find(run, 20, "vrp").id
    with pytest.raises(UserError, match="perp train-perp --delta 20 --variant perp"):
        evaluate.evaluate_deltas(changed, [20], ["perp"], plan.need(changed))


def test_every_lookup_is_the_id_the_stage_would_build(built):
    run = _run(built)
    manifests = {m.kind: [] for m in run.store.manifests()}
    for m in run.store.manifests():
        manifests[m.kind].append(m.id)
    assert manifests["pcp"] == [train_pcp.pcp_id(run, 20)]
    assert manifests["dataset"] == [collect.dataset_id(run, 20)]
    assert manifests["dti"] == [train_dti.dti_id(run)]
    assert sorted(manifests["residual"]) == sorted(
        train_perp.residual_id(run, 20, v) for v in ("perp", "vrp", "tarp")
    )
    (eval_id,) = manifests["eval"]
    policies = run.store.open("eval", eval_id).config["policies"]
    assert eval_id == evaluate.eval_id(run, 20, policies)


# --------------------------------------------------------------------------- half-wired values


def test_residual_bound_reaches_the_training_env(built):
    """Once, residual_bound=3 clipped at evaluation only: trained at ±6, evaluated at ±3."""
    from perp_cli.sim import RingEnv

    run = _run(built, "residual.residual_bound=3")
    vrp = pipeline.residual(20, "vrp")
    inputs = [plan.require(_run(built), node) for node in pipeline.inputs(run, vrp)]
    env = RingEnv(**train_perp.env_kwargs(run, 20, "vrp", inputs), horizon=20)
    try:
        assert float(env.action_space.high[0]) == 3.0 and float(env.action_space.low[0]) == -3.0
    finally:
        env.close()


def test_max_speed_reaches_every_advisor(built):
    """Once, max_speed=30 made the env advise i·30/17 and the frozen PCP i·35/17."""
    from perp_cli.policies import pcp as pcp_policy
    from perp_cli.policies import residual as residual_policy

    run = _run(built, "scenario.max_speed=30")
    pcp = _run(built).store.open("pcp", train_pcp.pcp_id(_run(built), 20))
    advisor = pcp_policy.load(pcp, scenario=run.cfg.scenario)
    state = np.array([0.2, 0.2, 0.05], np.float32)
    assert advisor(state) == pytest.approx(advisor.action(state) * 30 / 17)
    vrp = residual_policy.load(
        run.store.open("residual", train_perp.residual_id(_run(built), 20, "vrp"))
    )
    assert vrp.v_max == 35.0  # the residual's own scenario, not a constant
    assert train_pcp.pcp_id(run, 20) != pcp.id  # and max_speed=30 is another PCP anyway


# --------------------------------------------------------------------------- mixing


def test_train_dti_takes_only_the_datasets_its_config_names(built, tmp_path):
    """Once, train-dti trained on every dataset in the store, of any scale, seed or δ."""
    root = tmp_path / "mixed"
    shutil.copytree(built, root)
    other = _run(root, "collect.rollouts=6", build_missing=True)
    stray = plan.build(
        other, pipeline.dataset(20)
    )  # another scale: a dataset this config never names
    run = _run(root, force=True)
    dti = plan.build(run, pipeline.dti())
    assert [i.id for i in dti.manifest.inputs] == [collect.dataset_id(run, 20)]
    assert stray.id not in {i.id for i in dti.manifest.inputs}


def test_report_refuses_evals_of_two_seeds_unless_mixed(built, tmp_path):
    root = tmp_path / "seeds"
    shutil.copytree(built, root)
    argv = ["eval", "--delta", "20", "--build-missing", "--no-progress", "--no-shipped"]
    argv += ["--policy", "pcp", "--baselines", "osl", "--artifacts", str(root)]
    first = runner.invoke(app, [*argv, *_sets()])
    second = runner.invoke(app, [*argv, "--seed", "1", *_sets()])
    assert first.exit_code == second.exit_code == 0, second.output
    ids = [line.split()[-1] for out in (first, second) for line in out.stderr.splitlines()
           if line.startswith(("evaluated:", "cached:"))]  # fmt: skip
    assert len(set(ids)) == 2
    refused = runner.invoke(app, ["report", *ids, "--artifacts", str(root), "--no-shipped"])
    assert refused.exit_code == 2
    assert "error:" in refused.output and "--mixed" in refused.output
    pooled = runner.invoke(app, ["report", *ids, "--mixed", "--artifacts", str(root)])
    assert pooled.exit_code == 0, pooled.output
    assert ids[0] in pooled.stdout and ids[1] in pooled.stdout  # every table names its evals


def test_report_takes_evals_of_other_policies_at_other_deltas(built, tmp_path):
    """Once, an eval of the PCP and the baselines at δ = 50 beside the full eval at δ = 20
    was refused as another config: a policy only one eval has is a row, not a pooled cell."""
    root = tmp_path / "policies"
    shutil.copytree(built, root)
    argv = ["eval", "--delta", "50", "--build-missing", "--no-progress", "--no-shipped"]
    argv += ["--policy", "pcp", "--baselines", "osl", "--artifacts", str(root)]
    assert runner.invoke(app, [*argv, *_sets()]).exit_code == 0
    ids = [a.id for a in ArtifactStore(root).find("eval")]
    assert len(ids) == 2
    both = runner.invoke(app, ["report", *ids, "--artifacts", str(root), "--no-shipped"])
    assert both.exit_code == 0, both.output
    # A difference both evals share is still refused: another root seed.
    other = [*argv, "--seed", "1", *_sets()]
    assert runner.invoke(app, other).exit_code == 0
    seed1 = next(a.id for a in ArtifactStore(root).find("eval") if a.id not in ids)
    at_20 = next(i for i in ids if i.startswith("eval-d20-"))
    refused = runner.invoke(app, ["report", at_20, seed1, "--artifacts", str(root)])
    assert refused.exit_code == 2 and "--mixed" in refused.output


def test_latest_takes_this_configs_evals_only(built):
    run = _run(built)
    (own,) = evaluate.latest(run)
    assert own.id == evaluate.eval_id(run, 20, own.config["policies"])
    assert evaluate.latest(_run(built, "eval.rollouts=4")) == []
    refused = runner.invoke(
        app,
        [
            "report",
            "--latest",
            "--artifacts",
            str(built),
            "--no-shipped",
            *_sets("eval.rollouts=4"),
        ],
    )
    assert refused.exit_code == 2 and "no eval of this config" in refused.output


def test_markdown_csv_and_latex_name_their_eval_ids(built):
    (own,) = evaluate.latest(_run(built))
    for fmt in ("markdown", "csv", "latex"):
        result = runner.invoke(
            app, ["report", "--latest", "--format", fmt, "--artifacts", str(built), *_sets()]
        )
        assert result.exit_code == 0 and own.id in result.stdout, fmt


# --------------------------------------------------------------------------- stale caches


def test_a_forced_pcp_with_other_weights_makes_everything_on_it_stale(built, tmp_path, monkeypatch):
    """Once, after `train-pcp --force` the eval was still served from cache."""
    root = tmp_path / "forced"
    shutil.copytree(built, root)
    store = ["--artifacts", str(root), "--no-progress", "--no-shipped", *_sets()]
    # Other weights under the same id: what an accepted code change that did change the
    # results would make (training is otherwise deterministic, see the next test).
    from perp_cli.stages import trials

    seed = trials.derive_seed
    monkeypatch.setattr(trials, "derive_seed", lambda *parts: seed(*parts) + 1)
    assert runner.invoke(app, ["train-pcp", "--delta", "20", "--force", *store]).exit_code == 0
    monkeypatch.undo()
    refused = runner.invoke(app, ["eval", "--delta", "20", *store])
    assert (
        refused.exit_code == 2 and "stale" in refused.output and "--build-missing" in refused.output
    )
    assert "different files" in refused.output
    rebuilt = runner.invoke(app, ["eval", "--delta", "20", "--build-missing", *store])
    assert rebuilt.exit_code == 0, rebuilt.output
    assert "cached: eval" not in rebuilt.stderr and "rebuilding" in rebuilt.stderr
    verify = runner.invoke(app, ["artifacts", "verify", "--artifacts", str(root), "--no-shipped"])
    assert verify.exit_code == 0, verify.output
    # What the chain rebuilt is fresh; only reports nobody asked for again may stay stale.
    stale = [line for line in verify.stderr.splitlines() if line.startswith("STALE")]
    assert all(line.startswith("STALE report artifact") for line in stale), stale


def test_a_rebuild_that_makes_the_same_files_leaves_what_stands_on_it_valid(built, tmp_path):
    """A fresh machine re-collects the datasets the shipped store leaves out; the DTI, the
    PeRPs and the evals made from the first copies stay valid, because the files match."""
    root = tmp_path / "recollected"
    shutil.copytree(built, root)
    store = ["--artifacts", str(root), "--no-progress", "--no-shipped", *_sets()]
    (dataset,) = ArtifactStore(root).find("dataset")
    before = (dataset.path / "manifest.json").read_bytes()
    collected = runner.invoke(app, ["collect", "--delta", "20", "--force", *store])
    assert collected.exit_code == 0, collected.output
    (again,) = ArtifactStore(root).find("dataset")
    assert again.id == dataset.id and (again.path / "manifest.json").read_bytes() != before
    served = runner.invoke(app, ["eval", "--delta", "20", *store])
    assert served.exit_code == 0, served.output
    assert "cached: eval" in served.stderr and "stale" not in served.output
    verify = runner.invoke(app, ["artifacts", "verify", "--artifacts", str(root), "--no-shipped"])
    assert verify.exit_code == 0 and "STALE" not in verify.stderr, verify.stderr


# --------------------------------------------------------------------------- the shipped layer


def test_the_shipped_store_is_a_whole_read_only_layer(built, tmp_path, monkeypatch):
    monkeypatch.setenv("PERP_SHIPPED_STORE", str(built))
    before = sorted(p.name for kind in built.iterdir() if kind.is_dir() for p in kind.iterdir())
    mine = tmp_path / "mine"
    store = ["--artifacts", str(mine), "--no-progress", *_sets()]
    evaluated = runner.invoke(app, ["eval", "--delta", "20", "--policy", "pcp", *store])
    assert evaluated.exit_code == 0, evaluated.output
    assert evaluated.stderr.count("reading artifacts from the shipped store") == 1
    # Once, report --latest and artifacts show failed on ids that live in the shipped store.
    assert runner.invoke(app, ["report", "--latest", *store]).exit_code == 0
    vrp = train_perp.residual_id(_run(built), 20, "vrp")
    shown = runner.invoke(app, ["artifacts", "show", vrp, "--artifacts", str(mine)])
    assert shown.exit_code == 0 and vrp in shown.stdout
    # Once, collect --build-missing retrained the PCP that ships under the very id it built.
    collected = runner.invoke(app, ["collect", "--delta", "20", "--build-missing", *store])
    assert collected.exit_code == 0 and not (mine / "pcp").exists()
    assert (
        sorted(p.name for kind in built.iterdir() if kind.is_dir() for p in kind.iterdir())
        == before
    )
    alone = runner.invoke(app, ["eval", "--delta", "20", "--no-shipped", *store])
    assert alone.exit_code == 2 and "perp train-pcp --delta 20" in alone.output
