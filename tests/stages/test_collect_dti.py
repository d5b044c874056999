"""``perp collect`` and ``perp train-dti`` on real rollouts: windows, splits, determinism."""

from __future__ import annotations

import hashlib

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from perp_cli import pipeline
from perp_cli.cli import app
from perp_cli.config import TRAITS
from perp_cli.errors import ArtifactError, UserError
from perp_cli.policies import pcp as pcp_policy
from perp_cli.stages import collect, plan, train_pcp

pytestmark = [pytest.mark.sumo, pytest.mark.slow]


@pytest.fixture(scope="module")
def dataset_run(tmp_path_factory):
    from conftest import TINY

    from perp_cli.config import resolve_config
    from perp_cli.pipeline.runtime import Run
    from perp_cli.store import ArtifactStore

    root = tmp_path_factory.mktemp("store")
    cfg = resolve_config([], TINY)
    run = Run(cfg=cfg, store=ArtifactStore(root), build_missing=True, command=["pytest"])
    return run, plan.build(run, pipeline.dataset(20))


def test_missing_pcp_names_the_command(make_run):
    with pytest.raises(UserError, match=r"perp train-pcp --delta 20"):
        plan.build(make_run(), pipeline.dataset(20))


def test_dataset_opens_with_plain_pyarrow_and_pandas(dataset_run):
    _, artifact = dataset_run
    path = artifact.file(collect.DATASET_FILE)
    table = pq.read_table(path)
    frame = pd.read_parquet(path)
    assert len(frame) == table.num_rows == artifact.manifest.metrics["windows"]
    assert table.schema.metadata[b"perp.artifact_id"] == artifact.id.encode()
    assert {
        "rollout",
        "trait_mu",
        "trait_index",
        "delta",
        "seed",
        "start_step",
        "window",
        "split",
    } <= set(frame.columns)
    assert len(frame["window"].iloc[0]) == 20 * 3


def test_traits_balanced_and_no_rollout_in_both_splits(dataset_run):
    _, artifact = dataset_run
    frame = pd.read_parquet(artifact.file(collect.DATASET_FILE))
    per_trait = frame.groupby("trait_mu").size()
    assert sorted(per_trait.index) == sorted(TRAITS) and per_trait.nunique() == 1
    splits = frame.groupby("rollout")["split"].nunique()
    assert (splits == 1).all()
    assert set(frame["split"]) == {"train", "val"}


def test_a_window_is_20_consecutive_ego_states_of_its_rollout(dataset_run):
    run, artifact = dataset_run
    frame = pd.read_parquet(artifact.file(collect.DATASET_FILE))
    row = frame[(frame.rollout == 2)].iloc[3]
    advisor = pcp_policy.load(train_pcp.find(run, 20))
    c = run.cfg.collect
    states = collect.rollout_states(
        run, 20, advisor, float(row.trait_mu), int(row.seed), c.warmup_steps, c.horizon
    )
    expected = states[row.start_step : row.start_step + 20]
    np.testing.assert_array_equal(np.asarray(row.window, np.float32).reshape(20, 3), expected)


def test_same_seed_same_parquet_bytes(dataset_run, make_run, tmp_path):
    _, artifact = dataset_run
    again = make_run(build_missing=True, root=tmp_path / "again")
    other = plan.build(again, pipeline.dataset(20))
    digest = lambda a: hashlib.sha256(a.file(collect.DATASET_FILE).read_bytes()).hexdigest()  # noqa: E731
    assert other.id == artifact.id and digest(other) == digest(artifact)


def test_train_dti_quick_writes_figure_and_metrics(dataset_run):
    run, artifact = dataset_run
    dti = plan.build(run, pipeline.dti())
    metrics = dti.manifest.metrics
    for key in ("val_recon_mse", "val_kl", "knn_accuracy", "silhouette"):
        assert key in metrics
    assert 0.0 <= metrics["knn_accuracy"] <= 1.0
    png = dti.file("latent.png").read_bytes()
    assert png.startswith(b"\x89PNG")
    assert [i.id for i in dti.manifest.inputs] == [artifact.id]


@pytest.mark.parametrize("damage", ["missing_column", "window_length", "truncated"])
def test_damaged_dataset_fails_naming_it(dataset_run, make_run, tmp_path, damage):
    """A dataset rebuilt with damaged Parquet (manifest re-hashed so only the content is bad)."""
    import pyarrow as pa

    from perp_cli.store import ArtifactStore

    _, artifact = dataset_run
    table = pq.read_table(artifact.file(collect.DATASET_FILE))
    store = ArtifactStore(tmp_path / "damaged")

    def make(directory):
        path = directory / collect.DATASET_FILE
        if damage == "missing_column":
            pq.write_table(table.drop_columns(["trait_mu"]), path)
        elif damage == "window_length":
            flat = pa.array(np.zeros(table.num_rows * 30, np.float32))
            short = pa.FixedSizeListArray.from_arrays(flat, 30)
            pq.write_table(
                table.set_column(table.schema.get_field_index("window"), "window", short), path
            )
        else:
            data = artifact.file(collect.DATASET_FILE).read_bytes()
            path.write_bytes(data[: len(data) // 2])
        return {"windows": table.num_rows}

    # Under the id the config names, so that train-dti takes it as its dataset.
    bad, _ = store.build(
        "dataset", artifact.id, config=artifact.config, seed=0, inputs=[], make=make
    )
    damaged_run = make_run(root=store.root)
    with pytest.raises(ArtifactError) as info:
        plan.build(damaged_run, pipeline.dti())
    assert bad.id in str(info.value)
    from conftest import TINY

    sets = [arg for item in TINY for arg in ("--set", item)]
    result = CliRunner().invoke(
        app, ["train-dti", "--artifacts", str(store.root), "--no-progress", "--no-shipped", *sets]
    )
    assert result.exit_code != 0 and bad.id in result.output and "Traceback" not in result.output


def test_latent_separates_traits_on_a_small_real_dataset(tmp_path):
    """10 rollouts per trait under a briefly trained PCP (the quick preset's), a VAE trained
    for 30 epochs: k-NN trait accuracy on the validation latents must beat chance (0.2)
    clearly. Under this PCP, k-NN on the raw standardised windows reaches 0.47, so the bound
    is what the data allows; under the paper-scale PCPs the raw windows carry far less of the
    trait (see experiments/results/paper/README.md). Pinned to ego_safety="sumo", where the
    bound was measured and no collision cuts a rollout short (so the traits' windows are
    equal); under the default mode 31 this small setting reaches 0.32. Pinned to the random
    start with the early stop, too, where the bound was measured: on the platoon start this
    small setting reached 0.37 (more of the rollout is free flow, where traits hide)."""
    from perp_cli.config import resolve_config
    from perp_cli.pipeline.runtime import EXPERIMENTS_DIR, Run
    from perp_cli.store import ArtifactStore

    cfg = resolve_config(
        [EXPERIMENTS_DIR / "quick.toml"],
        [
            "scenario.ego_safety=sumo",
            "scenario.initial_state=random",
            "scenario.perturbation_step=100",
            "collect.rollouts=50",
            "collect.horizon=400",
            "collect.warmup_steps=600",
            "dti.epochs=30",
            "dti.learning_rate=1e-3",
            "dti.batch_size=32",
            "dti.patience=5",
        ],
    )
    run = Run(cfg=cfg, store=ArtifactStore(tmp_path), build_missing=True, command=["pytest"])
    dataset = plan.build(run, pipeline.dataset(20))
    assert dataset.manifest.metrics["windows_per_trait"] == {
        f"{t:+.1f}": dataset.manifest.metrics["windows"] // 5 for t in TRAITS
    }
    metrics = plan.build(run, pipeline.dti()).manifest.metrics
    assert metrics["knn_accuracy"] > 0.4
