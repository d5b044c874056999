"""The robustness study (design §6.7): its plan over scenario cells, read against the shipped
claims store (pure: nothing simulates here), and the quick study built for real in SUMO."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest
from conftest import claims_markdown
from typer.testing import CliRunner

from perp_cli.cli import app
from perp_cli.config import resolve_config
from perp_cli.pipeline.runtime import EXPERIMENTS_DIR, Run
from perp_cli.runs import robustness, study
from perp_cli.store import ArtifactStore

STUDY = EXPERIMENTS_DIR / "robustness.toml"
CLAIMS_STORE = EXPERIMENTS_DIR / "results" / "claims"


def _plan(path: Path = STUDY):
    spec = study.load(path)
    run = Run(cfg=resolve_config([], []), store=ArtifactStore(CLAIMS_STORE), command=["pytest"])
    return spec, run, robustness.plan(run, spec)


def test_the_cells_judge_the_claims_policies_without_retraining_them():
    spec, run, jobs = _plan()
    kinds = Counter(job.kind for job in jobs)
    cells, seeds = len(spec.scenarios), len(spec.seeds)
    assert kinds["eval"] == cells * (seeds + 1)  # per cell each seed's, and the baselines'
    assert len({job.artifact_id for job in jobs}) == len(jobs)  # each artifact built once
    # The claims store's human-gap PCPs (δ = 20 and 50: the DTI's datasets), DTIs and PeRPs
    # are the ones every cell on the configs' ring stands on: nothing of theirs retrains.
    found = Counter(job.kind for job in jobs if run.store.exists(job.kind, job.artifact_id))
    assert found == {"pcp": 2 * seeds, "dti": seeds, "residual": seeds}
    # The cell trained on two lanes trains one PCP per seed of its own, on SUMO, and no residual.
    own = [job for job in jobs if "PCP trained on 2 lanes" in job.key and job.kind != "eval"]
    assert sorted(job.kind for job in own) == ["pcp"] * seeds
    assert all("pcp.backend=sumo" in job.argv for job in own)
    judged = [job for job in jobs if job.kind == "eval" and "2 lanes, 50 cars" in job.key]
    assert all("eval.scenario.num_vehicles=50" in job.argv for job in judged)


def test_a_cells_eval_needs_the_shared_training_jobs(tmp_path):
    _, _, jobs = _plan()
    keys = {job.key for job in jobs}
    for job in jobs:
        assert set(job.needs) <= keys, job.key  # a shared job under its first cell's key


@pytest.mark.sumo
def test_the_quick_robustness_study_builds_and_reports(tmp_path, monkeypatch):
    monkeypatch.setenv("PERP_ARTIFACTS", str(tmp_path / "store"))
    small = tmp_path / "robustness.toml"
    text = STUDY.read_text().replace('seeds = "0-2"', 'seeds = "0"')
    text = text.replace('"egos/', f'"{EXPERIMENTS_DIR}/egos/').replace(
        '"claims-config.toml"', f'"{EXPERIMENTS_DIR}/claims-config.toml"'
    )
    cells = text.index("[study.scenarios]")
    keep = ['"1 lane, 40 cars (trained on)" = []', '"2 lanes, 40 cars" = ["eval.scenario.lanes=2"]']
    small.write_text(text[:cells] + "[study.scenarios]\n" + "\n".join(keep) + "\n")
    argv = ["study", str(small), "--quick", "--jobs", "1", "--no-progress", "--no-shipped"]
    result = CliRunner().invoke(app, [*argv, "--format", "markdown"])
    assert result.exit_code == 0, result.output
    assert "Robustness: the policies on other rings, δ = 20, ego human-gap" in result.output
    row = next(line for line in result.output.splitlines() if line.startswith("| 2 lanes, 40"))
    assert "eval.scenario.lanes=2" in row and row.rstrip(" |").split("|")[-1].strip() != "–"


SHIPPED = EXPERIMENTS_DIR / "results" / "robustness"


def test_the_shipped_robustness_store_verifies_and_holds_the_plans_evals():
    result = CliRunner().invoke(app, ["artifacts", "verify", "--artifacts", str(SHIPPED)])
    assert result.exit_code == 0, result.output
    assert "STALE" not in result.output
    evals = [job for job in _plan()[2] if job.kind == "eval"]
    assert all((SHIPPED / "eval" / job.artifact_id).is_dir() for job in evals)
    two_lanes = [m for m in ArtifactStore(SHIPPED).manifests("eval")
                 if m.config["eval"].get("scenario", {}).get("lanes") == 2]  # fmt: skip
    assert two_lanes and all(m.config.get("lanes_eval_code") == 1 for m in two_lanes)


def test_the_robustness_readme_tables_are_the_reports(tmp_path):
    tables = claims_markdown(STUDY, tmp_path)
    assert "Robustness: the policies on other rings" in tables
    assert tables in (SHIPPED / "README.md").read_text()
