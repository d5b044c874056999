"""The shipped claims store (`experiments/results/claims/`): whole, verified, and its README's
claims table is what `perp report --claims` prints from it today, byte for byte."""

from __future__ import annotations

import re

from conftest import claims_markdown
from typer.testing import CliRunner

from perp_cli.cli import app
from perp_cli.config import resolve_config
from perp_cli.pipeline.runtime import EXPERIMENTS_DIR, Run, open_store
from perp_cli.runs import study

runner = CliRunner()
STORE = EXPERIMENTS_DIR / "results" / "claims"
STUDY = EXPERIMENTS_DIR / "claims.toml"


def test_the_shipped_claims_store_verifies():
    result = runner.invoke(app, ["artifacts", "verify", "--artifacts", str(STORE), "--no-shipped"])
    assert result.exit_code == 0, result.output
    assert "STALE" not in result.output


def test_it_holds_every_eval_and_dti_of_the_study(tmp_path):
    spec = study.load(STUDY)
    run = Run(cfg=resolve_config(), store=open_store(tmp_path))  # the shipped layers only
    jobs = study.plan(run, spec)
    needed = [j for j in jobs if j.kind in ("eval", "dti", "pcp", "residual")]
    missing = [j.key for j in needed if not (STORE / j.kind / j.artifact_id).is_dir()]
    assert not missing
    assert len(spec.seeds) >= 3  # a verdict needs three training seeds


def test_report_claims_reproduces_the_readme_table(tmp_path):
    tables = claims_markdown(STUDY, tmp_path)
    assert "| Claim |" in tables
    assert tables in (STORE / "README.md").read_text()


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
