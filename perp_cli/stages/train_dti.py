"""``perp train-dti``: the LSTM-VAE that infers the driver's trait (design §5.2).

Trains on the "train" windows of the datasets of the hold lengths ``dti.deltas`` (each
collected under this config: the protocol's δ set at its scale and seed, never whatever
datasets the store holds), stops
early on the "val" loss, and scores how well the latent separates the five traits: k-NN
accuracy and the silhouette score, numbers the paper shows only as a picture.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from perp_cli import pipeline
from perp_cli.config import TRAITS
from perp_cli.pipeline import Need, dti_config
from perp_cli.progress import progress_bar
from perp_cli.runtime import Run
from perp_cli.seeding import derive_seed
from perp_cli.stages.collect import DATASET_FILE
from perp_cli.stages.common import build
from perp_cli.store import Artifact

CURVES_FILE = "loss_curves.parquet"
LATENT_FILE = "latent.png"


def dti_id(run: Run) -> str:
    """The id of this config's DTI: a hash over its config and the ids of the datasets of
    ``dti.deltas`` (each computed from this config, so none needs to be on disk)."""
    return pipeline.artifact_id(run, pipeline.dti())


def train_dti(run: Run, need: Need) -> Artifact:
    """Train the DTI on the datasets of ``dti.deltas`` (from ``need``: collected first under
    --build-missing)."""
    datasets = [need(node) for node in pipeline.inputs(run, pipeline.dti())]
    aid = dti_id(run)
    artifact, cached = build(
        run,
        "dti",
        aid,
        dti_config(run),
        datasets,
        lambda directory: _train(run, datasets, directory),
    )
    m = artifact.manifest.metrics
    silhouette = "n/a" if m.get("silhouette") is None else f"{m['silhouette']:.3f}"
    run.log(
        f"{'cached' if cached else 'trained'}: dti {aid} (val recon MSE {m['val_recon_mse']:.5f}, "
        f"k-NN accuracy {m['knn_accuracy']:.3f}, silhouette {silhouette})"
    )
    return artifact


def _train(run: Run, datasets: list[Artifact], directory: Path) -> dict:
    import pyarrow as pa
    import pyarrow.parquet as pq

    from perp_cli.dti import save_model
    from perp_cli.dti.figures import plot_latent
    from perp_cli.dti.training import train_vae
    from perp_cli.dti.windows import arrays, read_dataset

    # Every dataset comes from this run's collect settings, so one window length.
    window = run.cfg.collect.window
    tables = [read_dataset(a.file(DATASET_FILE), a.id, window) for a in datasets]
    table = pa.concat_tables([t.replace_schema_metadata(None) for t in tables])
    train_x, train_y = arrays(table, "train")
    val_x, val_y = arrays(table, "val")
    cfg = run.cfg.dti
    started = time.perf_counter()
    with progress_bar(
        run.progress, "train-dti", cfg.epochs, fields="val {val_loss:.5f}"
    ) as advance:
        result = train_vae(
            train_x,
            train_y,
            val_x,
            val_y,
            cfg,
            derive_seed(run.cfg.seed, "dti"),
            on_epoch=lambda epoch, row: advance(val_loss=row["val_loss"]),
        )
    wall = time.perf_counter() - started
    save_model(result, directory)
    pq.write_table(
        pa.Table.from_pandas(result.curves, preserve_index=False), directory / CURVES_FILE
    )
    plot_latent(
        result.val_latents,
        result.val_labels,
        TRAITS,
        directory / LATENT_FILE,
        f"DTI latent (validation, {len(val_y):,} windows)",
    )
    return {
        **{k: (float(v) if isinstance(v, np.floating) else v) for k, v in result.metrics.items()},
        "train_windows": len(train_y),
        "wall_seconds": wall,
        "val_windows": len(val_y),
        "datasets": [a.id for a in datasets],
    }
