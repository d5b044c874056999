"""The stage graph declared once (``perp_cli.pipeline``): the plan line, the refusals and the
guard that a stage stands on what the graph says. Pure logic over ids: nothing is built."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from types import SimpleNamespace

import pytest

from perp_cli import pipeline
from perp_cli.errors import UserError
from perp_cli.stages import plan


def test_the_plan_line_lists_the_chain_each_after_its_inputs(make_run, capsys):
    run = make_run(build_missing=True)
    policies = ["perp", "osl", "pcp", "vrp", "tarp"]
    plan.announce(run, plan.steps(run, pipeline.evaluation(20, policies)))
    aid = lambda node: pipeline.artifact_id(run, node)  # noqa: E731
    expected = [
        f"perp train-pcp --delta 20 → {aid(pipeline.pcp(20))}",
        f"perp collect --delta 20 → {aid(pipeline.dataset(20))}",
        f"perp train-dti → {aid(pipeline.dti())}",
        *(
            f"perp train-perp --delta 20 --variant {v} → {aid(pipeline.residual(20, v))}"
            for v in ("perp", "vrp", "tarp")
        ),
        f"perp eval --delta 20 → {aid(pipeline.evaluation(20, policies))}",
    ]
    line = f"plan: 7 artifact(s) to build: {'; '.join(expected)}\n"
    assert capsys.readouterr().err == line


def test_every_command_is_perp_and_the_argv_a_sweep_runs(make_run):
    run = make_run()
    policies = ("pcp", "perp", "osl")
    for node in pipeline.closure(run, [pipeline.evaluation(20, policies)]):
        argv = " ".join(pipeline.argv(run, node))
        if node.kind == "eval":  # a plan line names the command typed; a job pins policies
            assert argv == "eval --delta 20 --policy pcp --baselines perp,osl"
            assert pipeline.command(run, node) == "perp eval --delta 20"
        else:
            assert pipeline.command(run, node) == f"perp {argv}"


def test_a_refused_dti_names_the_collects_still_to_run_first(make_run):
    run = make_run("dti.deltas=[10,20]")
    with pytest.raises(UserError) as refused:
        plan.require(run, pipeline.dti())
    assert "run `perp collect --delta 10 && perp collect --delta 20 && perp train-dti`" in str(
        refused.value
    )


def test_every_command_of_a_refusal_and_a_plan_line_keeps_the_users_flags(make_run, capsys):
    flags = ("--config", "'my ring.toml'", "--set", "'dti.deltas=[10,20]'", "--seed", "3")
    run = dataclasses.replace(make_run("dti.deltas=[10,20]"), flags=flags)
    with pytest.raises(UserError) as refused:
        plan.require(run, pipeline.dti())
    typed = " ".join(flags)
    chain = [f"perp collect --delta 10 {typed}", f"perp collect --delta 20 {typed}"]
    assert f"run `{' && '.join([*chain, f'perp train-dti {typed}'])}`" in str(refused.value)
    plan.announce(run, plan.steps(run, pipeline.evaluation(20, ["pcp"])))
    assert f"perp eval --delta 20 {typed} → eval-d20-" in capsys.readouterr().err


def test_a_stage_that_stands_on_other_inputs_than_declared_is_caught(make_run, monkeypatch):
    # Its id hashes the declared inputs: built on others, the artifact would lie about them.
    fake = SimpleNamespace(id="dataset-d20-000000000000", manifest=SimpleNamespace(inputs=[]))
    monkeypatch.setitem(plan.BUILDERS, "dataset", lambda run, node, need: fake)
    with pytest.raises(plan.StageInputsError, match=r"declares \['pcp-d20-"):
        plan.build(make_run(), pipeline.dataset(20))


def test_the_input_guard_holds_under_python_O(tmp_path):
    # An assert would vanish under `python -O`; the guard is a real check.
    code = (
        "import sys; from types import SimpleNamespace as N; from perp_cli import pipeline; "
        "from perp_cli.config import resolve_config; from perp_cli.pipeline.runtime import Run; "
        "from perp_cli.stages import plan; from perp_cli.store import ArtifactStore\n"
        "assert False, 'asserts are on'\n"
        "fake = N(id='dataset-d20-000000000000', manifest=N(inputs=[]))\n"
        "plan.BUILDERS['dataset'] = lambda run, node, need: fake\n"
        f"run = Run(cfg=resolve_config(), store=ArtifactStore({str(tmp_path)!r}))\n"
        "try:\n    plan.build(run, pipeline.dataset(20))\n"
        "except plan.StageInputsError:\n    sys.exit(0)\n"
        "sys.exit(1)\n"
    )
    done = subprocess.run([sys.executable, "-O", "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]


@pytest.mark.parametrize(
    "node",
    [
        pipeline.pcp(20),
        pipeline.dataset(10),
        pipeline.dti(),
        pipeline.residual(50, "tarp"),
        pipeline.evaluation(20, ["osl", "pcp"]),
    ],
)
def test_a_manifest_config_names_its_node_again(make_run, node):
    """``perp artifacts reproduce`` finds a stored artifact's node from its config."""
    run = make_run()
    config = pipeline.STAGES[node.kind].config(run, node)
    again = pipeline.node_of(node.kind, config)
    assert pipeline.artifact_id(run, again) == pipeline.artifact_id(run, node)


def test_the_one_car_quick_eval_keeps_todays_ids():
    # One advised car is the paper's ring: `perp eval --quick` (the CI's main job) builds
    # the same eval and report as before several advised cars existed. A change that means
    # to move them bumps a code version, says so in the CHANGELOG and updates these.
    from perp_cli.config import resolve_config
    from perp_cli.pipeline.runtime import EXPERIMENTS_DIR, Run
    from perp_cli.stages.report import report_config
    from perp_cli.store.manifest import artifact_id

    run = Run(cfg=resolve_config([EXPERIMENTS_DIR / "quick.toml"], []), store=None)
    policies = ["perp", "osl", "pcp", "vrp", "tarp"]  # `perp eval`'s default policy and baselines
    node = pipeline.evaluation(20, policies)
    eval_id = pipeline.artifact_id(run, node)
    assert eval_id == "eval-d20-e0f1388d45e6"
    # The report bootstraps as its evals' config says (200 resamples at the quick scale, its
    # root seed), whichever config the report runs under: `perp report EVAL_ID` is this one.
    eval_config = pipeline.STAGES["eval"].config(run, node)
    for under in (run, Run(cfg=resolve_config(), store=None)):
        config = report_config(under, [eval_id], compare_paper=True, eval_configs=[eval_config])
        assert artifact_id("report", config, [eval_id], "report") == "report-447bc98ec1a2"


def test_reproduce_rebuilds_with_the_stage_graphs_own_command(tmp_path):
    # `perp artifacts reproduce` runs the command the pipeline declares for the artifact's
    # node, as a plan line and a sweep do: the shipped claims store's artifacts, by kind.
    from perp_cli.config import resolve_config
    from perp_cli.pipeline.runtime import EXPERIMENTS_DIR
    from perp_cli.runs.reproduce.config import refuse_what_is_not_computed, stage_argv
    from perp_cli.store import ArtifactStore

    store = ArtifactStore(EXPERIMENTS_DIR / "results" / "claims")
    cfg = resolve_config()
    seen = set()
    for manifest in (
        m for kind in ("pcp", "dti", "residual", "eval") for m in store.manifests(kind)
    ):
        artifact = store.open(manifest.kind, manifest.id, verify=False)
        config, argv = artifact.config, stage_argv(cfg, store, artifact)
        refuse_what_is_not_computed(artifact)
        delta = str(config.get("delta"))
        expected = {
            "pcp": ["train-pcp", "--delta", delta],
            "dti": ["train-dti"],
            "residual": ["train-perp", "--delta", delta, "--variant", config.get("variant")],
            "eval": ["eval", "--delta", delta, "--policy", *config.get("policies", [""])[:1],
                     "--baselines", ",".join(config.get("policies", [])[1:])],
        }[artifact.kind]  # fmt: skip
        assert argv == expected
        seen.add(artifact.kind)
    assert seen == {"pcp", "dti", "residual", "eval"}
    for kind, config, said in [
        ("report", {}, "a rendering of evals"),
        ("drive", {}, "recorded, not computed"),
        ("pcp", {"pcp": {"source": "authors"}, "delta": 20}, "imported PCP"),
    ]:
        fake = SimpleNamespace(kind=kind, id=f"{kind}-x", config=config)
        with pytest.raises(UserError, match=said):
            refuse_what_is_not_computed(fake)
