"""``perp tune`` on the real pipeline at the quick scale: real twin training with the fast
update, a twin score, Optuna's TPE and median pruner. A rerun is cached; a search killed
half-way finishes the same study without running a finished trial again; bad input is one
sentence, exit 2, nothing written."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from perp_cli.cli import app
from perp_cli.config import resolve_config
from perp_cli.pipeline.runtime import EXPERIMENTS_DIR
from perp_cli.tune import search, space

pytestmark = [pytest.mark.slow]
runner = CliRunner()
QUICK = EXPERIMENTS_DIR / "tune" / "quick.toml"


def _tune(root: Path) -> subprocess.CompletedProcess:
    argv = ["tune", str(QUICK), "--quick", "--artifacts", str(root), "--no-progress"]
    return subprocess.run([sys.executable, "-m", "perp_cli", *argv], capture_output=True,
                          text=True, timeout=300)  # fmt: skip


def _trials(root: Path) -> pd.DataFrame:
    (table,) = root.glob(f"tune/*/{search.TRIALS_FILE}")
    return pd.read_parquet(table)


@pytest.fixture(scope="module")
def searched(tmp_path_factory):
    root = tmp_path_factory.mktemp("tune")
    return root, _tune(root)


def test_a_quick_search_publishes_its_trials_best_layer_and_figures(searched):
    root, done = searched
    assert done.returncode == 0, done.stderr
    spec = space.load(QUICK, quick=True)
    trials = _trials(root)
    assert len(trials) == spec.trials and set(trials.state) <= {"complete", "pruned"}
    (directory,) = root.glob("tune/tune-*")
    for name in (search.JOURNAL_FILE, search.BEST_FILE, search.HISTORY_FILE,
                 search.IMPORTANCE_FILE):  # fmt: skip
        assert (directory / name).stat().st_size > 0
    # The best layer is a config layer: passed with --config, it gives the best trial's values.
    best = trials.loc[trials.score_fleet_speed.idxmax()]
    cfg = resolve_config([directory / search.BEST_FILE])
    assert repr(cfg.pcp.target_kl) == best["param pcp.target_kl"]
    assert f"{best.pcp}" in done.stdout and "judge it in SUMO" in done.stdout
    # Every complete trial's PCP is a pipeline artifact of the store, an input of the tune.
    assert all((root / "pcp" / p).is_dir() for p in trials.pcp.dropna())
    manifest = json.loads((directory / "manifest.json").read_text())
    assert sorted(i["id"] for i in manifest["inputs"]) == sorted(trials.pcp.dropna())


def test_a_trials_pcp_is_the_one_train_pcp_makes_of_its_values(searched, tmp_path):
    """The pruner scores the model as it trains: that must change nothing it learns."""
    root, _ = searched
    trial = _trials(root).dropna(subset=["pcp"]).iloc[-1]
    sets = [item for key in trial.index if key.startswith("param ")
            for item in ("--set", f"{key.removeprefix('param ')}={trial[key]}")]  # fmt: skip
    configs = [c for path in space.load(QUICK).configs for c in ("--config", str(path))]
    argv = ["train-pcp", "--delta", "20", *configs, "--quick", *sets, "--artifacts",
            str(tmp_path), "--no-progress"]  # fmt: skip
    result = runner.invoke(app, argv)
    assert result.exit_code == 0, result.output
    again = tmp_path / "pcp" / trial.pcp / "model.zip"
    assert again.read_bytes() == (root / "pcp" / trial.pcp / "model.zip").read_bytes()


def test_a_rerun_is_cached_and_trains_nothing(searched):
    root, _ = searched
    again = _tune(root)
    assert again.returncode == 0, again.stderr
    assert "cached: tune" in again.stderr and "every one of its" in again.stderr
    assert "trained pcp" not in again.stderr


def test_a_killed_search_finishes_the_same_study_and_runs_no_finished_trial_again(
    searched, tmp_path
):
    import optuna

    root, _ = searched
    argv = ["tune", str(QUICK), "--quick", "--artifacts", str(tmp_path), "--no-progress"]
    child = subprocess.Popen([sys.executable, "-m", "perp_cli", *argv],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    finished = optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED
    deadline, done_before = time.monotonic() + 120, []
    while time.monotonic() < deadline and not done_before:
        for journal in tmp_path.rglob(search.JOURNAL_FILE):
            storage = optuna.storages.JournalStorage(
                optuna.storages.journal.JournalFileBackend(str(journal))
            )
            for summary in optuna.get_all_study_summaries(storage):
                study = optuna.load_study(study_name=summary.study_name, storage=storage)
                done_before = study.get_trials(states=finished)
        time.sleep(0.05)
    assert done_before, "no trial finished within 120 s"
    os.kill(child.pid, signal.SIGKILL)
    child.communicate()
    assert not list(tmp_path.glob("tune/tune-*")), "a killed search published a tune"

    resumed = _tune(tmp_path)
    assert resumed.returncode == 0, resumed.stderr
    # The same study as the uninterrupted one: the same trials, values and outcomes.
    # (Optuna's own number skips the trial cut off, which was asked again.)
    drop = {"columns": ["optuna_number"]}
    pd.testing.assert_frame_equal(_trials(tmp_path).drop(**drop), _trials(root).drop(**drop))
    # A trial finished before the kill is not trained again: its PCP is served from the store.
    for trial in done_before:
        if trial.state == optuna.trial.TrialState.COMPLETE:
            assert f"trained pcp {trial.user_attrs['pcp']}" not in resumed.stderr


@pytest.mark.parametrize(
    ("space_line", "said"),
    [
        ('"pcp.nosuch" = { low = 1, high = 2 }', "pcp.nosuch"),
        ('"pcp.target_kl" = { low = 0.5, high = 0.1 }', "low 0.5 above high 0.1"),
        ('"eval.rollouts" = { low = 1, high = 5 }', "not a key a PCP reads"),
        ('"pcp.levels" = { choices = [0, 18] }', "pcp.levels"),
    ],
)
def test_bad_input_is_one_sentence_exit_2_and_nothing_written(tmp_path, space_line, said):
    tune_file = tmp_path / "bad.toml"
    tune_file.write_text(
        f'[tune]\nconfigs = ["{EXPERIMENTS_DIR / "claims-config.toml"}"]\n\n'
        f"[tune.space]\n{space_line}\n"
    )
    store = tmp_path / "store"
    result = runner.invoke(app, ["tune", str(tune_file), "--quick", "--artifacts", str(store)])
    assert result.exit_code == 2, result.output
    assert said in result.output and result.output.count("\n") <= 2
    assert not list(store.rglob("manifest.json")) and not list(store.rglob("*.journal"))


@pytest.mark.parametrize("tune_file", sorted((EXPERIMENTS_DIR / "tune").glob("pcp-*.toml")))
def test_every_shipped_tune_file_is_a_search_perp_accepts(tune_file):
    spec = space.load(tune_file)
    search.check(lambda sets: resolve_config(list(spec.configs), sets), spec)
    assert spec.trials >= 20 and spec.space


def test_the_tuned_recipe_is_a_config_layer_of_its_searchs_keys():
    recipe = EXPERIMENTS_DIR / "recipes" / "tuned.toml"
    cfg = resolve_config([recipe])
    spec = space.load(EXPERIMENTS_DIR / "tune" / "pcp-ridge.toml")
    assert cfg.pcp.speed_range == (8.4, 9.0) and cfg.pcp.reward == "fleet"
    searched = {p.key for p in spec.space}
    written = {f"pcp.{line.split(' = ')[0]}" for line in recipe.read_text().splitlines()
               if " = " in line and not line.startswith("#")}  # fmt: skip
    assert written <= searched
