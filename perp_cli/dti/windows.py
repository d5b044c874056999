"""The DTI dataset (design §5.1): windows of consecutive ego states, split by rollout, in Parquet.

One row per window of ``T`` consecutive sim-step states ``(v_ego/35, v_leader/35,
headway/circumference)`` recorded after warm-up, with the rollout's trait label, hold length
δ and seed. Rollouts, never windows, are split 80/20 into "train" and "val" so that no
driver's trajectory leaks from one split into the other.

This module only shapes and checks data: it runs no simulation and trains nothing. The
Parquet bytes are a pure function of the rows (no timestamps, fixed compression and row
groups) so that the same seed gives the same dataset sha256.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from perp_cli.config import TRAITS
from perp_cli.errors import ArtifactError, UserError

#: Values in one sim-step state, in this order.
STATE_COLUMNS: tuple[str, ...] = ("v_ego/35", "v_leader/35", "headway/circumference")
STATE_DIM = len(STATE_COLUMNS)
SPLITS: tuple[str, ...] = ("train", "val")

#: Schema metadata keys.
ARTIFACT_ID_KEY = b"perp.artifact_id"
WINDOW_KEY = b"perp.window"
STATE_KEY = b"perp.state"

# Fixed writer settings: every one of them changes the file's bytes.
_COMPRESSION = "zstd"
_COMPRESSION_LEVEL = 3
_ROW_GROUP_SIZE = 65_536


def dataset_schema(window: int) -> pa.Schema:
    """The dataset's columns for windows of ``window`` sim steps (metadata not included)."""
    return pa.schema(
        [
            pa.field("rollout", pa.int32(), nullable=False),
            pa.field("trait_mu", pa.float64(), nullable=False),
            pa.field("trait_index", pa.int8(), nullable=False),
            pa.field("delta", pa.int32(), nullable=False),
            pa.field("seed", pa.int64(), nullable=False),
            pa.field("start_step", pa.int32(), nullable=False),
            # Row-major T×3: state t is values [3t, 3t+3).
            pa.field("window", pa.list_(pa.field("item", pa.float32()), window * STATE_DIM), False),
            pa.field("split", pa.string(), nullable=False),
        ]
    )


#: The schema at the paper's window length T = 20.
DATASET_SCHEMA: pa.Schema = dataset_schema(20)
WINDOW_COLUMNS: tuple[str, ...] = tuple(DATASET_SCHEMA.names)


@dataclass(frozen=True)
class RolloutStates:
    """The ego states one rollout recorded after warm-up, with what labels its windows."""

    rollout: int
    trait_mu: float
    trait_index: int  # index into config.TRAITS
    delta: int  # hold length δ of the PCP that advised
    seed: int  # the rollout's seed
    states: np.ndarray  # (steps, 3): state of every sim step after warm-up


# --------------------------------------------------------------------------- windows


def make_windows(states: np.ndarray, length: int, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Windows of ``length`` consecutive rows of ``states``, one starting every ``stride`` rows.

    Returns ``(windows (n, length, d) float32, start_steps (n,) int32)`` where
    ``windows[i] == states[start_steps[i] : start_steps[i] + length]``. A rollout shorter
    than one window gives none.
    """
    states = np.asarray(states)
    if states.ndim != 2:
        raise ValueError(f"states must be (steps, {STATE_DIM}), got shape {states.shape}")
    if length < 1 or stride < 1:
        raise ValueError(f"window length and stride must be ≥ 1, got {length} and {stride}")
    steps, dim = states.shape
    if steps < length:
        return np.empty((0, length, dim), np.float32), np.empty(0, np.int32)
    view = np.lib.stride_tricks.sliding_window_view(states, length, axis=0)[::stride]
    # sliding_window_view puts the window axis last: (n, d, length) → (n, length, d).
    windows = np.ascontiguousarray(view.transpose(0, 2, 1), dtype=np.float32)
    start_steps = np.arange(0, steps - length + 1, stride, dtype=np.int32)
    return windows, start_steps


def split_rollouts(
    rollout_ids: Sequence[int],
    trait_index: Sequence[int],
    val_fraction: float,
    seed: int,
) -> dict[int, str]:
    """Assign whole rollouts to "train" or "val", stratified by trait; deterministic in seed.

    Each trait with at least two rollouts gives ``max(1, round(n·val_fraction))`` of them
    (never all) to "val", so both splits hold every trait whenever that is possible. If
    that leaves "val" empty (every trait has a single rollout) one rollout still goes to
    "val" when there are two or more in all.
    """
    ids = [int(r) for r in rollout_ids]
    traits = [int(t) for t in trait_index]
    if len(ids) != len(traits):
        raise ValueError(f"{len(ids)} rollout ids but {len(traits)} trait labels")
    if len(set(ids)) != len(ids):
        raise ValueError("rollout ids must be unique")
    if not 0.0 < val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in (0, 1), got {val_fraction}")

    by_trait: dict[int, list[int]] = {}
    for rollout, trait in zip(ids, traits, strict=True):
        by_trait.setdefault(trait, []).append(rollout)

    split = {rollout: "train" for rollout in ids}
    for trait in sorted(by_trait):
        # Sorting first makes the result independent of the order rollouts are listed in.
        members = sorted(by_trait[trait])
        if len(members) < 2:
            continue
        n_val = min(len(members) - 1, max(1, round(len(members) * val_fraction)))
        rng = np.random.default_rng(np.random.SeedSequence([seed, trait]))
        for rollout in rng.choice(members, size=n_val, replace=False):
            split[int(rollout)] = "val"

    if len(ids) >= 2 and "val" not in split.values():
        rng = np.random.default_rng(np.random.SeedSequence([seed, len(TRAITS)]))
        split[int(rng.choice(sorted(ids)))] = "val"
    return split


def windows_table(
    rollouts: list[RolloutStates],
    length: int,
    stride: int,
    val_fraction: float,
    seed: int,
    dataset_id: str,
) -> pa.Table:
    """Every rollout's windows as one table, rows ordered by rollout then start step."""
    if len(rollouts) < 2:
        raise UserError(
            f"dataset {dataset_id} needs at least 2 rollouts so that both the train and the "
            f"val split hold one (got {len(rollouts)}): raise collect.rollouts."
        )
    ordered = sorted(rollouts, key=lambda r: r.rollout)
    split_of = split_rollouts(
        [r.rollout for r in ordered], [r.trait_index for r in ordered], val_fraction, seed
    )

    columns: dict[str, list[np.ndarray]] = {name: [] for name in WINDOW_COLUMNS}
    for r in ordered:
        states = np.asarray(r.states, dtype=np.float32)
        if states.ndim != 2 or states.shape[1] != STATE_DIM:
            raise ValueError(
                f"rollout {r.rollout}: states must be (steps, {STATE_DIM}), got {states.shape}"
            )
        windows, starts = make_windows(states, length, stride)
        n = len(starts)
        columns["rollout"].append(np.full(n, r.rollout, np.int32))
        columns["trait_mu"].append(np.full(n, r.trait_mu, np.float64))
        columns["trait_index"].append(np.full(n, r.trait_index, np.int8))
        columns["delta"].append(np.full(n, r.delta, np.int32))
        columns["seed"].append(np.full(n, r.seed, np.int64))
        columns["start_step"].append(starts)
        columns["window"].append(windows.reshape(n, length * STATE_DIM))
        columns["split"].append(np.full(n, split_of[r.rollout], dtype=object))

    schema = dataset_schema(length)
    built: list[pa.Array] = []
    for field in schema:
        values = np.concatenate(columns[field.name])
        if field.name == "window":
            flat = pa.array(values.reshape(-1), pa.float32())
            built.append(pa.FixedSizeListArray.from_arrays(flat, length * STATE_DIM))
        else:
            built.append(pa.array(values, field.type))
    metadata = {
        ARTIFACT_ID_KEY: dataset_id.encode(),
        WINDOW_KEY: str(length).encode(),
        STATE_KEY: ",".join(STATE_COLUMNS).encode(),
    }
    return pa.Table.from_arrays(built, schema=schema.with_metadata(metadata))


# --------------------------------------------------------------------------- Parquet


def write_dataset(table: pa.Table, path: Path) -> None:
    """Write ``table`` as Parquet whose bytes depend only on the table's content."""
    pq.write_table(
        table,
        Path(path),
        compression=_COMPRESSION,
        compression_level=_COMPRESSION_LEVEL,
        row_group_size=_ROW_GROUP_SIZE,
        use_dictionary=True,
        write_statistics=True,
    )


def read_dataset(path: Path, dataset_id: str, window: int) -> pa.Table:
    """Read and check a dataset file; any problem is an ArtifactError of one sentence.

    Checks: readable Parquet, every column present with a usable type, windows of
    ``window`` states, no missing or non-finite values, known trait labels and splits,
    and a non-empty "train" and "val" split. A ``window`` column written as a plain list
    of equal lengths is accepted and returned as the fixed-size list.
    """
    path = Path(path)
    where = f"dataset {dataset_id} ({path.name})"
    rebuild = "rebuild it with `perp collect --force`"
    try:
        table = pq.read_table(path)
    except FileNotFoundError:
        raise ArtifactError(f"{where} does not exist: {rebuild}.") from None
    except (pa.ArrowException, OSError):
        # The reader's own message is several sentences of internals; the user needs one.
        raise ArtifactError(
            f"{where} is not a readable Parquet file (truncated or corrupted): {rebuild}."
        ) from None

    missing = [name for name in WINDOW_COLUMNS if name not in table.column_names]
    if missing:
        names = ", ".join(f"'{name}'" for name in missing)
        raise ArtifactError(f"{where} has no column {names}: {rebuild}.")

    table = table.select(list(WINDOW_COLUMNS))
    schema = dataset_schema(window)
    columns = [
        _window_column(table.column("window"), window, where, rebuild)
        if field.name == "window"
        else _cast_column(table.column(field.name), field, where, rebuild)
        for field in schema
    ]
    table = pa.Table.from_arrays(columns, schema=schema.with_metadata(table.schema.metadata))

    for name in WINDOW_COLUMNS:
        if table.column(name).null_count:
            raise ArtifactError(f"{where} has missing values in column '{name}': {rebuild}.")
    values = pc.list_flatten(table.column("window"))
    if len(values) and not pc.all(pc.is_finite(values)).as_py():
        raise ArtifactError(f"{where} has non-finite values in column 'window': {rebuild}.")
    trait_index = table.column("trait_index")
    if len(trait_index) and (
        pc.min(trait_index).as_py() < 0 or pc.max(trait_index).as_py() >= len(TRAITS)
    ):
        raise ArtifactError(
            f"{where} has a trait_index outside 0..{len(TRAITS) - 1} (config.TRAITS): {rebuild}."
        )
    labelled = pc.take(pa.array(TRAITS, pa.float64()), trait_index)
    if pc.any(pc.not_equal(labelled, table.column("trait_mu"))).as_py():
        raise ArtifactError(
            f"{where} has rows whose trait_mu is not TRAITS[trait_index]: {rebuild}."
        )
    splits = set(pc.unique(table.column("split")).to_pylist())
    unknown = sorted(splits - set(SPLITS))
    if unknown:
        raise ArtifactError(
            f"{where} has the split value '{unknown[0]}' (expected 'train' or 'val'): {rebuild}."
        )
    for split in SPLITS:
        if split not in splits:
            raise ArtifactError(
                f"{where} has no windows in its '{split}' split: rebuild it with more rollouts "
                f"(collect.rollouts) or another collect.val_fraction."
            )
    # Last, so that a damaged copy reports its damage rather than its origin.
    found_id = (table.schema.metadata or {}).get(ARTIFACT_ID_KEY)
    if found_id is not None and found_id.decode(errors="replace") != dataset_id:
        raise ArtifactError(
            f"{where} carries the artifact id '{found_id.decode(errors='replace')}' in its "
            f"metadata, not '{dataset_id}': the file was copied from another dataset; {rebuild}."
        )
    return table


def _cast_column(
    column: pa.ChunkedArray, field: pa.Field, where: str, rebuild: str
) -> pa.ChunkedArray:
    if column.type == field.type:
        return column
    try:
        return column.cast(field.type)  # safe cast: an overflow or fraction raises
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        raise ArtifactError(
            f"{where} has column '{field.name}' of type {column.type}, expected {field.type}: "
            f"{rebuild}."
        ) from None


def _window_column(
    column: pa.ChunkedArray, window: int, where: str, rebuild: str
) -> pa.ChunkedArray:
    """The ``window`` column as fixed_size_list<float32>[window·3], or an ArtifactError."""
    expected = window * STATE_DIM
    kind = column.type
    if pa.types.is_fixed_size_list(kind):
        sizes = {kind.list_size}
    elif pa.types.is_list(kind) or pa.types.is_large_list(kind):
        sizes = set(pc.unique(pc.list_value_length(column)).to_pylist()) - {None}
    else:
        raise ArtifactError(
            f"{where} has column 'window' of type {kind}, expected a list of {expected} "
            f"floats: {rebuild}."
        )
    if sizes and sizes != {expected}:
        found = ", ".join(_describe_size(size) for size in sorted(sizes))
        raise ArtifactError(
            f"{where} has windows of {found} but {window} states (×{STATE_DIM}) are expected: "
            f"rebuild it with collect.window = {window} or train with that window length."
        )
    if not pa.types.is_floating(kind.value_type):
        raise ArtifactError(
            f"{where} has column 'window' holding {kind.value_type}, expected floats: {rebuild}."
        )
    target = pa.list_(pa.field("item", pa.float32()), expected)
    try:
        return column.cast(target)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        raise ArtifactError(
            f"{where} has column 'window' of type {kind} that cannot be read as {target}: "
            f"{rebuild}."
        ) from None


def _describe_size(size: int) -> str:
    if size % STATE_DIM == 0:
        return f"{size // STATE_DIM} states"
    return f"{size} values (not a whole number of {STATE_DIM}-value states)"


def arrays(table: pa.Table, split: str) -> tuple[np.ndarray, np.ndarray]:
    """One split's windows ``(n, T, 3) float32`` and their trait indices ``(n,) int64``."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    rows = table.filter(pc.equal(table.column("split"), split))
    column = rows.column("window").combine_chunks()
    size = column.type.list_size
    # A writable copy: Arrow's buffers are read-only and torch warns on those.
    values = np.array(column.flatten().to_numpy(zero_copy_only=False), dtype=np.float32)
    x = values.reshape(len(rows), size // STATE_DIM, STATE_DIM)
    labels = rows.column("trait_index").to_numpy().astype(np.int64)
    return x, labels
