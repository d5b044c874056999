"""The DTI dataset: windowing, the rollout split and the Parquet file with its checks."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from perp_cli.config import TRAITS
from perp_cli.dti.windows import (
    ARTIFACT_ID_KEY,
    DATASET_SCHEMA,
    WINDOW_COLUMNS,
    WINDOW_KEY,
    RolloutStates,
    arrays,
    dataset_schema,
    make_windows,
    read_dataset,
    split_rollouts,
    windows_table,
    write_dataset,
)
from perp_cli.errors import ArtifactError

DATASET_ID = "dataset-d20-0123456789ab"


def standin_states(steps: int, rollout: int) -> np.ndarray:
    """Stand-in for a recorded rollout: distinct, traceable values (step, rollout) per row."""
    step = np.arange(steps, dtype=np.float64)
    states = np.stack([step / 1000, np.full(steps, rollout / 100), (step + 0.5) / 1000], axis=1)
    return states.astype(np.float32)


def standin_rollouts(per_trait: int, steps: int = 40) -> list[RolloutStates]:
    return [
        RolloutStates(
            rollout=r,
            trait_mu=TRAITS[r % len(TRAITS)],
            trait_index=r % len(TRAITS),
            delta=20,
            seed=1000 + r,
            states=standin_states(steps, r),
        )
        for r in range(per_trait * len(TRAITS))
    ]


def assert_one_sentence(message: str, *names: str) -> None:
    assert message.endswith("."), message
    assert ". " not in message and "\n" not in message, message
    for name in names:
        assert name in message, (name, message)


# --------------------------------------------------------------------------- make_windows


def test_each_window_is_consecutive_states_of_its_start() -> None:
    states = standin_states(50, rollout=3)
    windows, starts = make_windows(states, length=20)
    assert windows.shape == (31, 20, 3) and windows.dtype == np.float32
    assert starts.tolist() == list(range(31))
    for window, start in zip(windows, starts, strict=True):
        np.testing.assert_array_equal(window, states[start : start + 20].astype(np.float32))


def test_stride_spaces_window_starts() -> None:
    windows, starts = make_windows(standin_states(50, 0), length=20, stride=7)
    assert starts.tolist() == [0, 7, 14, 21, 28]
    assert len(windows) == 5


def test_rollout_shorter_than_a_window_gives_none() -> None:
    windows, starts = make_windows(standin_states(19, 0), length=20)
    assert windows.shape == (0, 20, 3) and len(starts) == 0


@settings(max_examples=40, deadline=None)
@given(steps=st.integers(0, 80), length=st.integers(1, 30), stride=st.integers(1, 10))
def test_window_count_matches_formula(steps: int, length: int, stride: int) -> None:
    states = standin_states(steps, 1)
    windows, starts = make_windows(states, length, stride)
    expected = 0 if steps < length else (steps - length) // stride + 1
    assert len(windows) == len(starts) == expected
    if expected:
        assert starts[-1] + length <= steps
        np.testing.assert_array_equal(windows[-1], states[starts[-1] : starts[-1] + length])


# --------------------------------------------------------------------------- split


def test_split_is_80_20_by_rollout_with_every_trait_in_both() -> None:
    ids = list(range(50))
    traits = [r % 5 for r in ids]
    split = split_rollouts(ids, traits, val_fraction=0.2, seed=7)
    assert set(split) == set(ids)
    val = [r for r in ids if split[r] == "val"]
    assert len(val) == 10
    for trait in range(5):
        in_val = [r for r in val if traits[r] == trait]
        assert len(in_val) == 2  # 10 rollouts per trait → 2 held out, 8 trained on


def test_split_is_deterministic_and_independent_of_listing_order() -> None:
    ids = list(range(30))
    traits = [r % 5 for r in ids]
    first = split_rollouts(ids, traits, 0.2, seed=3)
    assert split_rollouts(ids, traits, 0.2, seed=3) == first
    assert split_rollouts(ids[::-1], traits[::-1], 0.2, seed=3) == first
    others = [split_rollouts(ids, traits, 0.2, seed=s) for s in range(4, 9)]
    assert any(other != first for other in others)


def test_split_with_one_rollout_per_trait_still_has_a_val_rollout() -> None:
    split = split_rollouts(list(range(5)), list(range(5)), 0.2, seed=0)
    assert sorted(split.values()) == ["train"] * 4 + ["val"]


# --------------------------------------------------------------------------- table


def test_table_rows_are_windows_of_their_rollout_and_no_rollout_is_split() -> None:
    rollouts = standin_rollouts(per_trait=2, steps=40)
    table = windows_table(
        rollouts, length=20, stride=5, val_fraction=0.2, seed=0, dataset_id=DATASET_ID
    )
    assert table.schema.equals(DATASET_SCHEMA)  # metadata aside
    assert table.schema.names == list(WINDOW_COLUMNS)
    assert table.num_rows == 10 * 5  # starts 0, 5, ..., 20 in each of 10 rollouts
    frame = table.to_pandas()
    assert (frame.groupby("rollout")["split"].nunique() == 1).all()
    assert set(frame["split"]) == {"train", "val"}
    by_id = {r.rollout: r for r in rollouts}
    for row in frame.itertuples():
        source = by_id[row.rollout]
        expected = source.states[row.start_step : row.start_step + 20].astype(np.float32)
        np.testing.assert_array_equal(np.asarray(row.window).reshape(20, 3), expected)
        assert row.trait_mu == TRAITS[row.trait_index] == source.trait_mu
        assert row.seed == source.seed and row.delta == 20
    assert table.schema.metadata[ARTIFACT_ID_KEY] == DATASET_ID.encode()
    assert table.schema.metadata[WINDOW_KEY] == b"20"


def test_traits_are_balanced_in_the_table() -> None:
    table = windows_table(standin_rollouts(3), 20, 1, 0.2, 0, DATASET_ID)
    counts = pc.value_counts(table.column("trait_index")).to_pylist()
    assert len(counts) == 5
    assert len({c["counts"] for c in counts}) == 1


def test_arrays_returns_one_split_as_windows() -> None:
    table = windows_table(standin_rollouts(2), 20, 5, 0.2, 0, DATASET_ID)
    x, labels = arrays(table, "val")
    n_val = pc.sum(pc.equal(table.column("split"), "val")).as_py()
    assert x.shape == (n_val, 20, 3) and x.dtype == np.float32
    assert labels.shape == (n_val,)
    assert x.flags.writeable
    first = table.filter(pc.equal(table.column("split"), "val")).slice(0, 1).to_pylist()[0]
    np.testing.assert_array_equal(x[0].reshape(-1), np.float32(first["window"]))
    assert labels[0] == first["trait_index"]


# --------------------------------------------------------------------------- Parquet


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _write(tmp_path: Path, name: str = "windows.parquet", window: int = 20) -> Path:
    table = windows_table(standin_rollouts(2, steps=45), window, 3, 0.2, 5, DATASET_ID)
    path = tmp_path / name
    write_dataset(table, path)
    return path


def test_parquet_opens_with_plain_pyarrow_and_pandas(tmp_path: Path) -> None:
    path = _write(tmp_path)
    table = pq.read_table(path)
    assert table.schema.metadata[ARTIFACT_ID_KEY] == DATASET_ID.encode()
    frame = pd.read_parquet(path)
    assert list(frame.columns) == list(WINDOW_COLUMNS)
    assert len(frame) == table.num_rows > 0
    assert len(frame["window"].iloc[0]) == 60


def test_same_inputs_give_the_same_parquet_bytes(tmp_path: Path) -> None:
    first = _write(tmp_path, "a.parquet")
    second = _write(tmp_path, "b.parquet")
    assert _sha256(first) == _sha256(second)
    table = windows_table(standin_rollouts(2, steps=45), 20, 3, 0.2, 6, DATASET_ID)
    other = tmp_path / "c.parquet"
    write_dataset(table, other)  # another split seed → other rows' split → other bytes
    assert _sha256(other) != _sha256(first)


def test_read_dataset_round_trips(tmp_path: Path) -> None:
    path = _write(tmp_path)
    table = read_dataset(path, DATASET_ID, window=20)
    assert table.schema.equals(dataset_schema(20))
    assert table.equals(pq.read_table(path))


def test_read_dataset_accepts_a_window_column_written_by_pandas(tmp_path: Path) -> None:
    frame = pd.read_parquet(_write(tmp_path))
    frame["window"] = frame["window"].map(list)  # a plain list column, not fixed-size
    path = tmp_path / "from_pandas.parquet"
    frame.to_parquet(path)
    table = read_dataset(path, DATASET_ID, window=20)
    assert pa.types.is_fixed_size_list(table.schema.field("window").type)


def test_missing_column_is_named(tmp_path: Path) -> None:
    path = tmp_path / "w.parquet"
    pq.write_table(pq.read_table(_write(tmp_path)).drop_columns(["trait_mu"]), path)
    with pytest.raises(ArtifactError) as caught:
        read_dataset(path, DATASET_ID, window=20)
    assert_one_sentence(str(caught.value), DATASET_ID, "'trait_mu'")


def test_wrong_window_length_says_found_and_expected(tmp_path: Path) -> None:
    path = _write(tmp_path, window=15)
    with pytest.raises(ArtifactError) as caught:
        read_dataset(path, DATASET_ID, window=20)
    assert_one_sentence(str(caught.value), DATASET_ID, "15 states", "20 states")


def test_truncated_file_is_an_artifact_error(tmp_path: Path) -> None:
    path = _write(tmp_path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ArtifactError) as caught:
        read_dataset(path, DATASET_ID, window=20)
    assert_one_sentence(str(caught.value), DATASET_ID, "truncated")


def test_file_that_is_not_parquet_is_an_artifact_error(tmp_path: Path) -> None:
    path = tmp_path / "w.parquet"
    path.write_text("rollout,trait_mu\n0,2.5\n")
    with pytest.raises(ArtifactError) as caught:
        read_dataset(path, DATASET_ID, window=20)
    assert_one_sentence(str(caught.value), DATASET_ID, "not a readable Parquet file")


def test_empty_split_is_an_artifact_error(tmp_path: Path) -> None:
    table = pq.read_table(_write(tmp_path))
    all_train = pa.array(["train"] * table.num_rows)
    table = table.set_column(table.schema.get_field_index("split"), "split", all_train)
    path = tmp_path / "all_train.parquet"
    pq.write_table(table, path)
    with pytest.raises(ArtifactError) as caught:
        read_dataset(path, DATASET_ID, window=20)
    assert_one_sentence(str(caught.value), DATASET_ID, "'val'")


def test_file_of_another_dataset_is_an_artifact_error(tmp_path: Path) -> None:
    path = _write(tmp_path)
    with pytest.raises(ArtifactError) as caught:
        read_dataset(path, "dataset-d10-ffffffffffff", window=20)
    assert_one_sentence(str(caught.value), "dataset-d10-ffffffffffff", DATASET_ID)


def test_non_finite_state_is_an_artifact_error(tmp_path: Path) -> None:
    rollouts = standin_rollouts(2, steps=30)
    rollouts[0].states[3, 1] = np.nan
    path = tmp_path / "nan.parquet"
    write_dataset(windows_table(rollouts, 20, 5, 0.2, 0, DATASET_ID), path)
    with pytest.raises(ArtifactError) as caught:
        read_dataset(path, DATASET_ID, window=20)
    assert_one_sentence(str(caught.value), DATASET_ID, "non-finite")


def test_trait_mu_that_contradicts_its_index_is_an_artifact_error(tmp_path: Path) -> None:
    table = pq.read_table(_write(tmp_path))
    flipped = pc.negate(table.column("trait_mu"))
    table = table.set_column(table.schema.get_field_index("trait_mu"), "trait_mu", flipped)
    path = tmp_path / "flipped.parquet"
    pq.write_table(table, path)
    with pytest.raises(ArtifactError) as caught:
        read_dataset(path, DATASET_ID, window=20)
    assert_one_sentence(str(caught.value), DATASET_ID, "trait_mu")


def test_damaged_copy_reports_its_damage_before_its_origin(tmp_path: Path) -> None:
    path = _write(tmp_path, window=10)  # carries DATASET_ID, read under another id
    with pytest.raises(ArtifactError) as caught:
        read_dataset(path, "dataset-d20-bad", window=20)
    assert_one_sentence(str(caught.value), "dataset-d20-bad", "10 states")
