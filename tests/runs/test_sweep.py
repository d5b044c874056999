"""`perp sweep`: the grid's plan, the report over training seeds, and real tiny sweeps on
the local and the Ray executor (the same ids and bytes), a killed job, a rerun."""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest
from scipy import stats
from typer.testing import CliRunner

from perp_cli.cli import app
from perp_cli.errors import UserError
from perp_cli.report import seeds as over
from perp_cli.runs import sweep
from perp_cli.stages import evaluate, train_dti, train_pcp, train_perp
from perp_cli.store import ArtifactStore

runner = CliRunner()


def _sets() -> list[str]:
    from conftest import TINY

    return [arg for item in TINY for arg in ("--set", item)]


# --------------------------------------------------------------------------- the plan


@pytest.mark.parametrize(
    ("raw", "seeds"),
    [("0-4", [0, 1, 2, 3, 4]), ("3", [3]), ("0,3,7", [0, 3, 7]), ("1-2,5", [1, 2, 5])],
)
def test_seeds_parse_as_ranges_and_lists(raw, seeds):
    assert sweep.parse_seeds(raw) == seeds


@pytest.mark.parametrize("raw", ["4-1", "a", "1,1", "", "-1"])
def test_bad_seeds_are_one_sentence(raw):
    with pytest.raises(UserError, match="--seeds"):
        sweep.parse_seeds(raw)


def test_the_plan_names_the_ids_the_stages_build_each_after_its_inputs(make_run):
    run = make_run("dti.deltas=[10,20]")
    jobs = sweep.plan(run, [20, 50], [0, 3], ["perp"], ["osl", "tarp"])
    keys = [j.key for j in jobs]
    assert len(keys) == len(set(keys))
    for i, job in enumerate(jobs):
        assert set(job.needs) <= set(keys[:i]), job.key
    by_key = {j.key: j for j in jobs}
    for seed in (0, 3):
        r = sweep.seed_run(run, seed)
        # The DTI's δ = 10 gets a PCP and a dataset though the sweep evaluates 20 and 50.
        assert by_key[f"pcp-d10-s{seed}"].artifact_id == train_pcp.pcp_id(r, 10)
        assert by_key[f"dti-s{seed}"].artifact_id == train_dti.dti_id(r)
        # A residual among the baselines is trained like a variant.
        assert by_key[f"tarp-d50-s{seed}"].artifact_id == train_perp.residual_id(r, 50, "tarp")
        policies = ["pcp", "perp", "tarp", "osl"]
        assert by_key[f"eval-d20-s{seed}"].artifact_id == evaluate.eval_id(r, 20, policies)
        assert "--seed" in by_key[f"eval-d20-s{seed}"].argv
    assert by_key["pcp-d20-s0"].artifact_id != by_key["pcp-d20-s3"].artifact_id
    assert "dataset-d50-s0" not in by_key  # the DTI does not train on δ = 50


def test_a_sweep_of_the_authors_pcps_is_refused(make_run):
    with pytest.raises(UserError, match=r"pcp\.source"):
        sweep.plan(make_run("pcp.source=authors"), [20], [0], ["vrp"], [])


def test_the_cli_refuses_seed_and_a_bad_executor(tmp_path):
    store = ["--artifacts", str(tmp_path)]
    seeded = runner.invoke(app, ["sweep", "--seed", "3", *store])
    assert seeded.exit_code == 2 and "--seeds" in seeded.output
    bad = runner.invoke(app, ["sweep", "--executor", "slurm", *store])
    assert bad.exit_code == 2 and "--executor" in bad.output
    assert not any(tmp_path.iterdir())


# --------------------------------------------------------------------------- over seeds


def _stand_in_rollouts() -> pd.DataFrame:
    """A stand-in rollouts table (pure logic): 3 training seeds × 4 rollouts, PCP and PeRP,
    PeRP faster by 0.1 + 0.05 · seed, one PCP rollout collided."""
    rows = []
    for training_seed in range(3):
        for rollout in range(4):
            base = 7.0 + 0.2 * training_seed + 0.01 * rollout
            for policy, speed in (("pcp", base), ("perp", base + 0.1 + 0.05 * training_seed)):
                collided = policy == "pcp" and training_seed == 2 and rollout == 0
                row = {"policy": policy, "delta": 20, "rollout": rollout, "seed": 100 + rollout}
                row |= {"training_seed": training_seed, "collided": collided, "avg_speed": speed}
                rows.append(row)
    return pd.DataFrame(rows)


def test_means_over_seeds_take_the_seed_as_the_unit():
    table = over.over_seeds(_stand_in_rollouts()).set_index("policy")
    per_seed = [7.0 + 0.2 * s + 0.015 + 0.1 + 0.05 * s for s in range(3)]
    assert table.loc["perp", "mean"] == pytest.approx(np.mean(per_seed))
    low, high = stats.t.interval(0.95, 2, loc=np.mean(per_seed), scale=stats.sem(per_seed))
    assert (table.loc["perp", "ci_low"], table.loc["perp", "ci_high"]) == pytest.approx((low, high))
    assert table.loc["pcp", "collisions"] == 1 and table.loc["pcp", "n_seeds"] == 3


def test_paired_differences_pair_within_a_seed_and_drop_collisions():
    (row,) = over.paired_over_seeds(_stand_in_rollouts()).itertuples()
    assert row.policy == "perp" and row.n_pairs == 11  # 12 pairs, one PCP collided
    assert row.mean_diff == pytest.approx(np.mean([0.1, 0.15, 0.2]))
    assert row.verdict == "better"


def test_best_of_seeds_is_the_best_mean():
    best = over.best_of_seeds(_stand_in_rollouts()).set_index("policy")
    assert best.loc["perp", "training_seed"] == 2


# --------------------------------------------------------------------------- real sweeps

GRID = ["--delta", "20", "--seeds", "0-1", "--variants", "vrp", "--baselines", "osl"]


def _files(root) -> dict[str, str]:
    """sha256 of every model and rollouts file in a store, by kind/id/name."""
    out = {}
    for kind in ("pcp", "residual", "eval"):
        for path in sorted((root / kind).glob("*/*")):
            if path.name in ("model.zip", "rollouts.parquet"):
                out[f"{kind}/{path.parent.name}/{path.name}"] = hashlib.sha256(
                    path.read_bytes()
                ).hexdigest()
    return out


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    root = tmp_path_factory.mktemp("local")
    argv = ["sweep", *GRID, "--jobs", "2", "--artifacts", str(root), "--no-shipped", *_sets()]
    result = runner.invoke(app, argv)
    assert result.exit_code == 0, result.output
    return root, result


@pytest.mark.slow
def test_a_local_sweep_builds_the_grid_and_reports_over_seeds(local_sweep):
    root, result = local_sweep
    assert "6/6 done (0 cached)" in result.stderr
    assert "| PCP | 20 | 2 |" in result.stdout and "| V-RP | 20 | 2 |" in result.stdout
    assert "Best of the seeds" in result.stdout
    verify = runner.invoke(app, ["artifacts", "verify", "--artifacts", str(root), "--no-shipped"])
    assert verify.exit_code == 0 and "STALE" not in verify.stderr
    again = runner.invoke(app, ["sweep", *GRID, "--artifacts", str(root), "--no-shipped", *_sets()])
    assert again.exit_code == 0 and "6/6 done (6 cached)" in again.stderr
    assert again.stdout == result.stdout


@pytest.mark.slow
def test_ray_builds_the_same_ids_and_bytes_as_local(local_sweep, tmp_path):
    pytest.importorskip("ray")
    root, _ = local_sweep
    argv = ["sweep", *GRID, "--executor", "ray", "--jobs", "2", "--artifacts", str(tmp_path)]
    result = runner.invoke(app, [*argv, "--no-shipped", *_sets()])
    assert result.exit_code == 0, result.output
    assert _files(tmp_path) == _files(root) and _files(root)


@pytest.mark.slow
def test_a_killed_job_leaves_nothing_half_written_and_a_rerun_finishes(local_sweep, tmp_path):
    root, _ = local_sweep
    store = tmp_path / "store"
    shutil.copytree(root, store)
    original = _files(root)
    for artifact in ArtifactStore(store).find("eval"):
        shutil.rmtree(artifact.path)
    argv = [sys.executable, "-m", "perp_cli", "sweep", *GRID, "--jobs", "1"]
    argv += ["--artifacts", str(store), "--no-shipped", *_sets()]
    sweeping = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    victim = _wait_for_job(store, "eval")
    os.kill(victim, signal.SIGKILL)
    _, err = sweeping.communicate(timeout=600)
    assert sweeping.returncode != 0 and "failed" in err
    verify = runner.invoke(app, ["artifacts", "verify", "--artifacts", str(store), "--no-shipped"])
    assert verify.exit_code == 0, verify.output
    rerun = subprocess.run(argv, capture_output=True, text=True, timeout=600)
    assert rerun.returncode == 0, rerun.stderr
    assert _files(store) == original


def _wait_for_job(store, command: str) -> int:
    """The pid of the sweep's ``perp <command>`` process on ``store``, once it runs."""
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        found = subprocess.run(
            ["pgrep", "-f", f"perp_cli {command} .*{store}"], capture_output=True, text=True
        ).stdout.split()
        if found:
            time.sleep(1.0)  # let it start building
            return int(found[0])
        time.sleep(0.2)
    raise AssertionError(f"no perp {command} started within 300 s")


def test_ray_without_ray_says_how_to_get_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # what `import ray` sees where it is absent
    with pytest.raises(UserError, match=r"pip install -e '\.\[ray\]'"):
        sweep.ray_executor(None, 2)
