"""The claims DTI's training time, and whether it learns the same (issue #36, design §5.2).

Retrains shipped DTIs of the claims store (``experiments/results/claims/dti/``) from their
datasets, each under its own config and seed, exactly as ``perp train-dti`` does, twice in
one run: with Adam's per-parameter loop (torch's default on the CPU, how every shipped DTI
was trained) and with its multi-tensor update (``foreach``, what ``perp train-dti`` runs
now). Prints per DTI the wall seconds of each, their ratio, the epochs run, the k-NN trait
accuracy of each and of the shipped DTI, and whether the new weights equal the shipped ones
to the bit: the new ones to the old loop's, and the loop's to the stored ones where the
datasets hold the bytes the DTI was trained on (a native build on another host may not).

The datasets are not shipped (35 MB): build them into a store first, e.g. ``perp study
experiments/claims.toml --artifacts DIR`` (datasets are cheap, a DTI is cached), and pass
``--datasets DIR``. Usage:

    python bench/dti_training.py --datasets DIR [--store DIR] [--dti ID ...] [--seed 0]
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import torch

from perp_cli.config import DTIConfig
from perp_cli.dti import MODEL_FILE
from perp_cli.dti.training import train_vae
from perp_cli.dti.windows import arrays, read_dataset
from perp_cli.seeding import derive_seed
from perp_cli.stages.collect import DATASET_FILE
from perp_cli.store import ArtifactStore
from perp_cli.store.manifest import content_sha256

CLAIMS = Path(__file__).resolve().parents[1] / "experiments" / "results" / "claims"


@contextlib.contextmanager
def per_parameter_adam():
    """Adam as every shipped DTI was trained: its loop over parameters (foreach off)."""
    original = torch.optim.Adam

    class LoopAdam(original):
        def __init__(self, params, **kwargs):
            kwargs["foreach"] = False
            super().__init__(params, **kwargs)

    torch.optim.Adam = LoopAdam
    try:
        yield
    finally:
        torch.optim.Adam = original


def windows(datasets: ArtifactStore, dti) -> tuple[tuple[np.ndarray, ...], bool]:
    """The DTI's train and val windows from its datasets, and whether every dataset holds
    the bytes the DTI was trained on (a native build elsewhere may differ in its floats)."""
    tables, same_data = [], True
    for record in dti.manifest.inputs:
        dataset = datasets.open(record.kind, record.id)
        same_data &= content_sha256(dataset.manifest) == record.content_sha256
        window = int(dataset.config["collect"]["window"])
        table = read_dataset(dataset.file(DATASET_FILE), dataset.id, window)
        tables.append(table.replace_schema_metadata(None))
    table = pa.concat_tables(tables)
    return (*arrays(table, "train"), *arrays(table, "val")), same_data


def timed(data, cfg: DTIConfig, seed: int):
    started = time.perf_counter()
    result = train_vae(*data, cfg, derive_seed(seed, "dti"))
    return result, time.perf_counter() - started


def same_weights(weights: dict[str, torch.Tensor], other: dict[str, torch.Tensor]) -> bool:
    return set(weights) == set(other) and all(torch.equal(weights[k], other[k]) for k in other)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", type=Path, required=True, help="a store with the datasets")
    parser.add_argument("--dti", nargs="*", help="DTI ids (default: the claims' seed --seed)")
    parser.add_argument("--seed", type=int, default=0, help="training seed of the DTIs chosen")
    parser.add_argument(
        "--store", type=Path, default=CLAIMS, help="where the DTIs are (default: the claims')"
    )
    args = parser.parse_args()

    shipped_store = ArtifactStore(args.store)
    datasets = ArtifactStore(args.datasets)
    ids = args.dti or [m.id for m in shipped_store.manifests("dti") if m.seed == args.seed]
    print(f"{len(ids)} DTI(s) of the claims store; torch {torch.__version__}, "
          f"{torch.get_num_threads()} thread(s) available (training uses 1)")  # fmt: skip
    print(f"{'dti':18} {'windows':>8} {'epochs':>6} {'loop s':>7} {'foreach s':>9} "
          f"{'ratio':>6} {'kNN stored/loop/foreach':>24}  bits: foreach=loop, loop=stored "
          "(its datasets' bytes the same)")  # fmt: skip
    ratios = []
    for dti_id in ids:
        dti = shipped_store.open("dti", dti_id)
        cfg = DTIConfig(**dti.config["dti"])
        data, same_data = windows(datasets, dti)
        shipped = torch.load(dti.file(MODEL_FILE), map_location="cpu", weights_only=True)
        with per_parameter_adam():
            before, loop_s = timed(data, cfg, dti.manifest.seed)
        after, foreach_s = timed(data, cfg, dti.manifest.seed)
        ratios.append(loop_s / foreach_s)
        knn = (dti.manifest.metrics["knn_accuracy"], before.metrics["knn_accuracy"],
               after.metrics["knn_accuracy"])  # fmt: skip
        print(
            f"{dti_id:18} {len(data[0]):>8,} {len(after.curves):>6} {loop_s:>7.1f} "
            f"{foreach_s:>9.1f} {loop_s / foreach_s:>6.2f} "
            f"{'/'.join(f'{k:.3f}' for k in knn):>24}  "
            f"{same_weights(after.state_dict, before.state_dict)}, "
            f"{same_weights(before.state_dict, shipped)} ({same_data})"
        )
    print(f"median speed-up of foreach over the loop: {statistics.median(ratios):.2f}×")


if __name__ == "__main__":
    main()
