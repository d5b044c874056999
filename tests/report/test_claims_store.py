"""The shipped claims stores (`experiments/results/claims/`, and `claims-tuned/` under the
tuned PCP recipe): whole, verified, and each README's claims table is what `perp report
--claims` prints from it today, byte for byte."""

from __future__ import annotations

import re

import pytest
from conftest import claims_markdown
from typer.testing import CliRunner

from perp_cli.cli import app
from perp_cli.config import resolve_config
from perp_cli.pipeline.runtime import EXPERIMENTS_DIR, Run, open_store
from perp_cli.runs import study
from perp_cli.store import ArtifactStore

runner = CliRunner()
STORE = EXPERIMENTS_DIR / "results" / "claims"
STUDY = EXPERIMENTS_DIR / "claims.toml"


SHIPPED = pytest.mark.parametrize("name", ["claims", "claims-tuned"])


@SHIPPED
def test_the_shipped_claims_store_verifies(name):
    store = EXPERIMENTS_DIR / "results" / name
    result = runner.invoke(app, ["artifacts", "verify", "--artifacts", str(store), "--no-shipped"])
    assert result.exit_code == 0, result.output
    assert "STALE" not in result.output


@SHIPPED
def test_it_holds_every_eval_and_dti_of_the_study(name, tmp_path):
    store = EXPERIMENTS_DIR / "results" / name
    spec = study.load(EXPERIMENTS_DIR / f"{name}.toml")
    run = Run(cfg=resolve_config(), store=open_store(tmp_path))  # the shipped layers only
    jobs = study.plan(run, spec)
    needed = [j for j in jobs if j.kind in ("eval", "dti", "pcp", "residual")]
    missing = [j.key for j in needed if not (store / j.kind / j.artifact_id).is_dir()]
    assert not missing
    assert len(spec.seeds) >= 3  # a verdict needs three training seeds


@SHIPPED
def test_report_claims_reproduces_the_readme_table(name, tmp_path):
    tables = claims_markdown(EXPERIMENTS_DIR / f"{name}.toml", tmp_path)
    assert "| Claim |" in tables
    assert tables in (EXPERIMENTS_DIR / "results" / name / "README.md").read_text()


def test_the_tuned_claims_store_was_built_in_portable_mode():
    store = EXPERIMENTS_DIR / "results" / "claims-tuned"
    manifests = list(ArtifactStore(store).manifests())
    assert manifests and all(m.config.get("runtime") == {"portable": True} for m in manifests)


def test_in_a_terminal_the_claims_table_is_compact_and_fits(tmp_path):
    """The full table is some 200 columns wide: a terminal gets a verdict and a mean per cell,
    wrapped to its width, and is told where the full one is."""
    argv = ["report", "--claims", str(STUDY), "--artifacts", str(tmp_path)]
    result = runner.invoke(app, argv, env={"COLUMNS": "100"})
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert lines and max(len(line) for line in lines) <= 100
    # Claim 1 on authors-code, as the README's full table has it: the verdict and the mean
    # stay, the interval and the paper's quote go.
    readme = (STORE / "README.md").read_text()
    row = next(line for line in readme.splitlines() if line.startswith("| 1. "))
    verdict, mean, interval = re.match(
        r"(\w[\w ]*): ([+-][0-9.]+) (\[[^]]+\])", row.split(" | ")[2]
    ).groups()
    assert f"{verdict} {mean}" in result.stdout
    assert interval not in result.stdout and "Where the paper says it" not in result.stdout
    assert "--format markdown or html" in result.stdout
