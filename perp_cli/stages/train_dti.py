"""``perp train-dti``: the LSTM-VAE that infers the driver's trait (SPEC §5).

Trains on the "train" windows of every dataset given (default: all in the store), stops
early on the "val" loss, and scores how well the latent separates the five traits: k-NN
accuracy and the silhouette score, numbers the paper shows only as a picture.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from perp_cli.config import TRAITS, stage_config
from perp_cli.errors import UserError
from perp_cli.progress import progress_bar
from perp_cli.runtime import Run
from perp_cli.seeding import derive_seed
from perp_cli.stages.collect import DATASET_FILE
from perp_cli.stages.common import build
from perp_cli.store import Artifact, artifact_id

CURVES_FILE = "loss_curves.parquet"
LATENT_FILE = "latent.png"


def dti_config(run: Run) -> dict:
    return {"seed": run.cfg.seed, **stage_config(run.cfg, "dti")}


def dti_id(run: Run, datasets: list[Artifact]) -> str:
    return artifact_id("dti", dti_config(run), datasets, "dti")


def find_for(run: Run, dataset: Artifact) -> Artifact | None:
    """The newest DTI of this config trained on (among others) ``dataset``."""
    wanted = dti_config(run)
    found = run.store.find(
        "dti",
        lambda m: m.config == wanted and any(i.id == dataset.id for i in m.inputs),
    )
    return found[-1] if found else None


def run(run: Run, dataset_ids: list[str] | None = None) -> Artifact:
    if dataset_ids:
        datasets = [_open_dataset(run, d) for d in dataset_ids]
    else:
        datasets = run.store.find("dataset")
        if not datasets:
            raise UserError(f"no dataset in {run.store.root}: run `perp collect --delta 20` first.")
    datasets = sorted(datasets, key=lambda a: a.id)
    aid = dti_id(run, datasets)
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


def _open_dataset(run: Run, dataset_id: str) -> Artifact:
    artifact = run.store.get(dataset_id)
    if artifact.kind != "dataset":
        raise UserError(f"{dataset_id} is a {artifact.kind} artifact, not a dataset.")
    return artifact


def _train(run: Run, datasets: list[Artifact], directory: Path) -> dict:
    import pyarrow as pa
    import pyarrow.parquet as pq

    from perp_cli.dti import save_model
    from perp_cli.dti.figures import plot_latent
    from perp_cli.dti.training import train_vae
    from perp_cli.dti.windows import arrays, read_dataset

    windows = {a.config["collect"]["window"] for a in datasets}
    if len(windows) != 1:
        raise UserError(
            f"datasets {', '.join(a.id for a in datasets)} have different window lengths "
            f"{sorted(windows)}: train one DTI per window length (--datasets)."
        )
    (window,) = windows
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
