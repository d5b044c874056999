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
from perp_cli.pipeline.runtime import Run
from perp_cli.progress import progress_bar
from perp_cli.seeding import derive_seed
from perp_cli.stages.collect import DATASET_FILE
from perp_cli.stages.common import build
from perp_cli.store import Artifact

CURVES_FILE = "loss_curves.parquet"
LATENT_FILE = "latent.png"
#: Only in a DTI that read drives (``dti.drives``): each drive window's latent and trait.
DRIVE_LATENTS_FILE = "drive_latents.parquet"


def dti_id(run: Run) -> str:
    """The id of this config's DTI: a hash over its config and the ids of the datasets of
    ``dti.deltas`` (each computed from this config, so none needs to be on disk)."""
    return pipeline.artifact_id(run, pipeline.dti())


def train_dti(run: Run, need: Need) -> Artifact:
    """Train the DTI on the datasets of ``dti.deltas`` (from ``need``: collected first under
    --build-missing); with ``dti.drives``, also infer each drive's trait (``_read_drives``)."""
    inputs = [need(node) for node in pipeline.inputs(run, pipeline.dti())]
    datasets = [a for a in inputs if a.kind == "dataset"]
    drives = [a for a in inputs if a.kind == "drive"]
    aid = dti_id(run)
    artifact, cached = build(
        run,
        "dti",
        aid,
        dti_config(run),
        inputs,
        lambda directory: _train(run, datasets, directory, drives),
    )
    m = artifact.manifest.metrics
    silhouette = "n/a" if m.get("silhouette") is None else f"{m['silhouette']:.3f}"
    run.log(
        f"{'cached' if cached else 'trained'}: dti {aid} (val recon MSE {m['val_recon_mse']:.5f}, "
        f"k-NN accuracy {m['knn_accuracy']:.3f}, silhouette {silhouette})"
    )
    for drive_id, read in (m.get("drives") or {}).items():
        trait = read["inferred_trait"]
        said = "no window to read" if trait is None else f"inferred trait {trait:+.2f} m/s"
        run.log(f"  {drive_id}: {said} ({read['windows']} windows; latent.png draws it)")
    return artifact


def _train(
    run: Run, datasets: list[Artifact], directory: Path, drives: list[Artifact] = ()
) -> dict:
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
    read = _read_drives(run, result, drives, directory) if drives else {}
    # A drive shorter than one window has no latent to draw (its metrics say 0 windows).
    drawn = {i: (z, m["inferred_trait"]) for i, (z, m) in read.items() if m["windows"]}
    plot_latent(
        result.val_latents,
        result.val_labels,
        TRAITS,
        directory / LATENT_FILE,
        f"DTI latent (validation, {len(val_y):,} windows)",
        **({"drives": drawn} if drawn else {}),
    )
    metrics = {
        **{k: (float(v) if isinstance(v, np.floating) else v) for k, v in result.metrics.items()},
        "train_windows": len(train_y),
        "wall_seconds": wall,
        "val_windows": len(val_y),
        "datasets": [a.id for a in datasets],
    }
    if read:
        metrics["drives"] = {drive_id: m for drive_id, (_, m) in read.items()}
    return metrics


def drive_states(drive: Artifact) -> np.ndarray:
    """A drive's ego state after every sim step, scaled as the DTI's windows are (speeds by
    ``max_speed``, the gap by the circumference, clipped to [0, 1]), (steps, 3) float32."""
    from perp_cli.config import ScenarioConfig
    from perp_cli.store import table_schemas

    steps = table_schemas.read(
        drive, "steps.parquet", table_schemas.DRIVE_STEPS, "perp drive (a drive is not rebuilt)"
    )
    scenario = ScenarioConfig.model_validate(drive.config.get("scenario") or {})
    raw = steps[["ego_speed", "leader_speed", "gap"]].to_numpy(dtype=np.float64)
    scale = np.array([scenario.max_speed, scenario.max_speed, scenario.circumference])
    return np.clip(raw / scale, 0.0, 1.0).astype(np.float32)


def _read_drives(run: Run, result, drives: list[Artifact], directory: Path) -> dict:
    """Each drive's windows (``collect.window`` long, every ``collect.window_stride`` steps)
    through the trained encoder, and the trait their latents are nearest to among the
    train windows' (``infer_traits``); the windows' latents and inferred traits go to
    ``DRIVE_LATENTS_FILE``. Never training data: the weights are the same without them."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from perp_cli.dti import TraitEncoder
    from perp_cli.dti.training import infer_traits
    from perp_cli.dti.windows import make_windows

    encoder = TraitEncoder(result.state_dict, result.model_config)
    c = run.cfg.collect
    read, rows = {}, []
    for drive in drives:
        windows, starts = make_windows(drive_states(drive), c.window, c.window_stride)
        empty = np.empty((0, encoder.latent_dim), np.float32)
        latents = encoder.encode_batch(windows) if len(windows) else empty
        shares, inferred = infer_traits(
            result.train_latents, result.train_labels, latents, TRAITS, run.cfg.dti.knn_k
        )
        mean = float(inferred.mean()) if len(inferred) else None
        read[drive.id] = (
            latents,
            {
                "windows": len(windows),
                "inferred_trait": mean,
                "trait_shares": {
                    f"{t:+g}": float(v) for t, v in zip(TRAITS, shares.mean(0), strict=True)
                },
            },
        )
        for start, z, trait in zip(starts, latents, inferred, strict=True):
            row = {"drive": drive.id, "start_step": int(start), "inferred_trait": float(trait)}
            rows.append(row | {f"z_{i + 1}": float(v) for i, v in enumerate(z)})
    if rows:
        pq.write_table(pa.Table.from_pylist(rows), directory / DRIVE_LATENTS_FILE)
    return read
