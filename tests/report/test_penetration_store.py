"""The shipped penetration store (`experiments/results/penetration/`): whole, verified, and
its README's tables are what `perp report --claims experiments/penetration.toml` prints from
it today, byte for byte."""

from __future__ import annotations

import pytest
from conftest import claims_markdown
from typer.testing import CliRunner

from perp_cli.cli import app
from perp_cli.config import resolve_config
from perp_cli.pipeline.runtime import EXPERIMENTS_DIR, Run, open_store
from perp_cli.runs import study

runner = CliRunner()
STORE = EXPERIMENTS_DIR / "results" / "penetration"
STUDY = EXPERIMENTS_DIR / "penetration.toml"

pytestmark = pytest.mark.skipif(
    not (STORE / "README.md").is_file(),
    reason="the penetration study has not been shipped (perp study experiments/penetration.toml)",
)


def test_the_shipped_penetration_store_verifies():
    # Its one-car PCPs and datasets are the claims store's: verified with it as a layer.
    result = runner.invoke(app, ["artifacts", "verify", "--artifacts", str(STORE)])
    assert result.exit_code == 0, result.output
    assert "STALE" not in result.output


def test_it_holds_every_trained_policy_and_eval_of_the_study(tmp_path):
    spec = study.load(STUDY)
    # The grid of the issue: three training seeds, two egos, four counts.
    assert spec.advised == (1, 2, 4, 8) and len(spec.seeds) >= 3 and len(spec.egos) == 2
    run = Run(cfg=resolve_config(), store=open_store(tmp_path))  # the shipped layers only
    jobs = study.plan(run, spec)
    missing = [
        j.key for j in jobs if j.kind in ("eval", "dti", "pcp", "residual")
        and not run.store.exists(j.kind, j.artifact_id)
    ]  # fmt: skip
    assert not missing
    # And nothing else: no artifact an older plan named (an eval of older code).
    planned = {(j.kind, j.artifact_id) for j in jobs}
    kinds = ("eval", "dti", "pcp", "residual")
    extra = [p.name for k in kinds for p in (STORE / k).glob("*") if (k, p.name) not in planned]
    assert not extra


def test_report_reproduces_the_readme_tables(tmp_path):
    tables = claims_markdown(STUDY, tmp_path)
    assert "Penetration: several advised cars" in tables
    assert tables in (STORE / "README.md").read_text()
