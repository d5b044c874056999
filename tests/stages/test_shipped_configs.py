"""Each shipped store carries the config that built it (``config.toml`` beside its README):
every id in the store is recomputed from it, ``perp eval`` with it finds every eval cached and
``perp report --latest`` with it prints the shipped tables; and ``--latest``'s refusal names
the flags that would find evals. The README's commands run here as written."""

from __future__ import annotations

import shlex
from pathlib import Path

import pytest
from typer.testing import CliRunner

from perp_cli import pipeline
from perp_cli.cli import app
from perp_cli.config import resolve_config
from perp_cli.names import VARIANTS
from perp_cli.pipeline.runtime import EXPERIMENTS_DIR, Run
from perp_cli.stages import evaluate, train_dti, train_pcp, train_perp
from perp_cli.store import ArtifactStore

runner = CliRunner()
REPO = EXPERIMENTS_DIR.parent
PAPER = EXPERIMENTS_DIR / "results" / "paper"
TWIN = EXPERIMENTS_DIR / "results" / "twin"
PAPER_CONFIG = "experiments/results/paper/config.toml"
PAPER_BASELINES = "human,osl,fs,pi,pcp,vrp,tarp"


def _run(config: Path, store: Path, sets=(), seed=None) -> Run:
    cfg = resolve_config([config], list(sets), seed)
    return Run(cfg=cfg, store=ArtifactStore(store), command=["pytest"])


# --------------------------------------------------------------------------- ids (pure)


def test_the_paper_config_recomputes_every_id_in_the_paper_store():
    run = _run(PAPER / "config.toml", PAPER)
    evals = evaluate.latest(run)
    deltas = [int(a.config["delta"]) for a in evals]
    assert deltas == [1, 10, 20, 50, 100]
    expected = {train_dti.dti_id(run)}
    for artifact, delta in zip(evals, deltas, strict=True):
        expected.add(artifact.id)
        expected.add(train_pcp.pcp_id(run, delta))
        expected.update(train_perp.residual_id(run, delta, v) for v in VARIANTS)
        # the eval stands on exactly the PCP and residuals this config names
        policies = artifact.config["policies"]
        declared = pipeline.inputs(run, pipeline.evaluation(delta, policies))
        assert sorted(r.id for r in artifact.manifest.inputs) == sorted(
            pipeline.artifact_id(run, node) for node in declared
        )
    shipped = {m.id for m in run.store.manifests()}
    assert shipped == expected


def test_the_twin_config_and_its_documented_sets_find_every_eval_in_the_twin_store():
    config = TWIN / "config.toml"
    text = config.read_text()
    found = set()
    # The experiments the file names, with what it says to add.
    variants = [((), None), (("pcp.update=fast",), None),
                (("pcp.update=fast", "pcp.twin_rings=128"), None)]  # fmt: skip
    variants += [(("residual.backend=twin", "eval.rollouts=20"), seed) for seed in range(5)]
    for sets, seed in variants:
        for item in sets:
            assert f"--set {item}" in text, item
        run = _run(config, TWIN, sets, seed)
        evals = evaluate.latest(run)
        assert evals, (sets, seed)
        found.update(a.id for a in evals)
    assert found == {m.id for m in ArtifactStore(TWIN).manifests("eval")}


# --------------------------------------------------------------------------- the CLI


@pytest.fixture(scope="module")
def paper_store(tmp_path_factory):
    """A user's empty store over the shipped paper store (the default read-only layer)."""
    return tmp_path_factory.mktemp("over-paper")


def _report_latest(store: Path, *extra: str):
    argv = ["report", "--latest", "--config", str(REPO / PAPER_CONFIG), "--artifacts",
            str(store), *extra]  # fmt: skip
    return runner.invoke(app, argv)


@pytest.mark.slow
def test_perp_eval_with_the_shipped_config_finds_every_eval_cached(paper_store):
    argv = ["eval", "--config", str(REPO / PAPER_CONFIG), "--policy", "perp", "--baselines",
            PAPER_BASELINES, "--no-progress", "--artifacts", str(paper_store)]  # fmt: skip
    result = runner.invoke(app, argv)
    assert result.exit_code == 0, result.output
    cached = [line for line in result.stderr.splitlines() if line.startswith("cached: eval")]
    assert len(cached) == 5
    assert "evaluated:" not in result.stderr and "trained" not in result.stderr
    assert "Table I" in result.stdout
    built = {p.name for p in paper_store.iterdir() if not p.name.startswith(".")}
    assert built == {"report"}  # nothing else was built (.locks, .tmp: the store's own)


@pytest.mark.slow
def test_report_latest_with_the_shipped_config_prints_the_shipped_tables(paper_store):
    # The README was written from `perp report EVAL_ID... --compare-paper --format markdown`.
    result = _report_latest(paper_store, "--compare-paper", "--format", "markdown")
    assert result.exit_code == 0, result.output
    readme = (PAPER / "README.md").read_text()
    blocks = [b.strip() for b in result.stdout.split("\n\n") if b.strip()]
    assert len(blocks) > 20 and blocks[0] == "### Table I: average speed and average std"
    assert [b for b in blocks if b not in readme] == []


def test_latest_over_the_shipped_store_names_its_config(tmp_path):
    result = runner.invoke(app, ["report", "--latest", "--artifacts", str(tmp_path)])
    assert result.exit_code != 0
    said = " ".join(result.output.split())  # rich wraps long lines
    # (the path as the working directory sees it: the repository's root in CI)
    assert "results/paper/config.toml to find 5 (δ = 1, 10, 20, 50, 100)" in said
    assert "run `perp eval` first" not in said


def test_latest_over_an_empty_store_says_run_perp_eval(tmp_path):
    argv = ["report", "--latest", "--artifacts", str(tmp_path), "--no-shipped"]
    said = " ".join(runner.invoke(app, argv).output.split())
    assert "no eval of this config" in said and "run `perp eval` first" in said


@pytest.mark.sumo
def test_latest_after_a_quick_eval_says_add_quick_or_what_differs(quick_eval):
    root, _ = quick_eval
    base = ["report", "--latest", "--artifacts", str(root), "--no-shipped"]
    said = " ".join(runner.invoke(app, base).output.split())
    assert "add --quick to find 1 (δ = 20)" in said and "run `perp eval` first" not in said
    result = runner.invoke(app, [*base, "--quick", "--set", "eval.rollouts=7"])
    said = " ".join(result.output.split())
    assert result.exit_code != 0
    assert "the nearest differs in eval.rollouts = 5 there, 7 here" in said


# --------------------------------------------------------------------------- the README's


#: The commands the README gives for the shipped store and the HTML report (NOTES-29.md has the
#: README text), run as written from a folder where experiments/ is the repository's.
README_COMMANDS = (
    "perp report --latest --config experiments/results/paper/config.toml --compare-paper",
    "perp eval --config experiments/results/paper/config.toml --policy perp "
    "--baselines human,osl,fs,pi,pcp,vrp,tarp",
    "perp report --latest --config experiments/results/paper/config.toml --compare-paper "
    "--format html --out report/",
    "perp replay eval-d20-8c32ea816d00 --policy perp --rollout 0 --out ring.gif",
)


@pytest.mark.slow
@pytest.mark.parametrize("command", README_COMMANDS)
def test_the_readmes_commands_run_as_written(command, paper_store, tmp_path, monkeypatch):
    (tmp_path / "experiments").symlink_to(EXPERIMENTS_DIR)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("PERP_ARTIFACTS", str(paper_store))  # never the repository's artifacts/
    readme = (REPO / "README.md").read_text()
    if "results/paper/config.toml" in readme:  # once the README has them, it has them verbatim
        assert command in readme
    argv = shlex.split(command)
    assert argv[0] == "perp"
    result = runner.invoke(app, argv[1:])
    assert result.exit_code == 0, result.output
    if "--format html" in command:
        page = (tmp_path / "report" / "index.html").read_text()
        assert page.count("<table>") >= 8 and "eval-d20-8c32ea816d00" in page
    elif argv[1] == "replay":
        assert "wrote ring.gif: 400 frames" in result.stdout
        assert (tmp_path / "ring.gif").read_bytes().startswith(b"GIF89a")
    else:  # the shipped tables, every eval found in the shipped store
        assert "Table I" in result.stdout and "eval-d100-2ad14b9a528f" in result.stdout
        assert "evaluated:" not in result.stderr
