"""The columns and types perp reads back from each kind of Parquet file it writes.

A table from elsewhere (a shared store's rollouts, say) passes its sha256 check whatever it
holds, so every reader checks the columns it uses against its file kind's schema before it
uses one, and a mismatch is one sentence naming the artifact and the file, never a
traceback from pandas mid-report. Types are checked by family (any float width is a float,
any integer width an integer), as perp writes them; a column perp never leaves empty may
hold no nulls. The datasets' schema is ``perp_cli.dti.windows.dataset_schema``, which
``read_dataset`` checks the same way (with the windows' length and values too).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from perp_cli.errors import ArtifactError, ArtifactValueError

if TYPE_CHECKING:
    import pandas as pd
    import pyarrow as pa

    from perp_cli.store import Artifact


@dataclass(frozen=True)
class Column:
    name: str
    family: str
    required: bool = True


#: What each family is called in a sentence, and the Arrow types that belong to it.
_FAMILIES: dict[str, str] = {
    "string": "strings",
    "integer": "integers",
    "float": "floats",
    "boolean": "booleans",
}


def _belongs(family: str) -> Callable[[pa.DataType], bool]:
    import pyarrow as pa

    return {
        "string": lambda t: pa.types.is_string(t) or pa.types.is_large_string(t),
        "integer": pa.types.is_integer,
        "float": pa.types.is_floating,
        "boolean": pa.types.is_boolean,
    }[family]


@dataclass(frozen=True)
class TableSchema:
    """A file kind: its name in sentences, its columns, the command that rewrites it."""

    what: str
    columns: tuple[Column, ...]


#: ``rollouts.parquet`` of an eval: one row per (policy, δ, rollout); what the report's
#: tables (``perp_cli.report.tables.ROLLOUT_COLUMNS``, ``by_trait``) and titles read.
ROLLOUTS = TableSchema(
    "rollouts table",
    (
        Column("policy", "string"),
        Column("delta", "integer"),
        Column("rollout", "integer"),
        Column("seed", "integer"),
        Column("trait_mu", "float"),
        Column("collided", "boolean"),
        Column("avg_speed", "float"),
        Column("speed_std", "float"),
        Column("fleet_speed_std", "float"),
        Column("co2_g", "float"),
        Column("co2_paper", "float"),
        Column("fuel", "float"),
        # Only with several advised cars: the SUMO ids in the rollout's collision, "" if none.
        Column("collided_vehicles", "string", required=False),
        # Only on a ring of several lanes (names.LANE_CHANGES).
        Column("lane_changes", "float", required=False),
    ),
)
#: ``trajectories.parquet`` of an eval: what the time–space diagram draws.
TRAJECTORIES = TableSchema(
    "trajectories table",
    (
        Column("policy", "string"),
        Column("delta", "integer"),
        Column("step", "integer"),
        Column("vehicle", "integer"),
        Column("position", "float"),
        Column("speed", "float"),
        Column("is_ego", "boolean"),
        # Only on a ring of several lanes: the lane index, 0 the rightmost.
        Column("lane", "integer", required=False),
    ),
)
#: ``training_curve.parquet`` of a PCP or a residual: what the training-curve figure draws
#: (``trial`` only when several seeds were trained).
TRAINING_CURVE = TableSchema(
    "training curve",
    (
        Column("iteration", "integer"),
        Column("mean_ego_speed", "float"),
        Column("trial", "integer", required=False),
    ),
)


#: ``steps.parquet`` of a drive (``perp drive``): one row per sim step the person drove.
DRIVE_STEPS = TableSchema(
    "drive's steps table",
    tuple(
        Column(name, family)
        for name, family in (
            ("step", "integer"), ("time_s", "float"), ("wall_s", "float"), ("advice", "float"),
            ("commanded", "float"), ("ego_speed", "float"), ("gap", "float"),
            ("leader_speed", "float"), ("ring_speed", "float"), ("brake", "boolean"),
        )
    ),
)  # fmt: skip
#: ``ring.parquet`` of a drive: every car's place and speed every ``ring_stride`` steps.
DRIVE_RING = TableSchema(
    "drive's ring table",
    (
        Column("step", "integer"),
        Column("vehicle", "integer"),
        Column("position", "float"),
        Column("speed", "float"),
    ),
)
#: ``simulated.parquet`` of a drive: the same episode with a simulated driver.
DRIVE_SIMULATED = TableSchema(
    "drive's simulated-driver table",
    tuple(
        Column(name, family)
        for name, family in (
            ("step", "integer"), ("time_s", "float"), ("advice", "float"),
            ("commanded", "float"), ("ego_speed", "float"), ("ring_speed", "float"),
        )
    ),
)  # fmt: skip
#: ``drive_latents.parquet`` of a DTI that read drives (``dti.drives``): per drive window.
DRIVE_LATENTS = TableSchema(
    "drives' latents table",
    (
        Column("drive", "string"),
        Column("start_step", "integer"),
        Column("inferred_trait", "float"),
    ),
)


def check(table: pa.Table, schema: TableSchema, where: str, rebuild: str) -> None:
    """Nothing if ``table`` has ``schema``'s columns with their types; else one sentence."""
    for column in schema.columns:
        if column.name not in table.column_names:
            if not column.required:
                continue
            raise ArtifactValueError(
                f"{where}: the {schema.what} has no column '{column.name}', which perp always "
                f"writes: rebuild it with `{rebuild}`, or get the store again."
            )
        kind = table.schema.field(column.name).type
        if not _belongs(column.family)(kind):
            raise ArtifactValueError(
                f"{where}: column '{column.name}' of the {schema.what} holds {kind}, not "
                f"{_FAMILIES[column.family]}: perp never writes that; rebuild it with "
                f"`{rebuild}`, or get the store again."
            )
        if column.family != "float" and table.column(column.name).null_count:
            raise ArtifactValueError(
                f"{where}: column '{column.name}' of the {schema.what} has missing values, "
                f"which perp never writes: rebuild it with `{rebuild}`, or get the store again."
            )


def read(artifact: Artifact, name: str, schema: TableSchema, rebuild: str) -> pd.DataFrame:
    """The artifact's Parquet file ``name`` as pandas, checked against ``schema`` first.
    A file pyarrow cannot read is damaged (exit 1); one of the wrong shape is refused with
    the sentence of ``check`` (exit 2)."""
    import pyarrow.parquet as pq

    where = f"{artifact.kind} artifact {artifact.id} ({name})"
    path = artifact.file(name)
    try:
        table = pq.read_table(path)
    except Exception as exc:  # pyarrow raises several types for a damaged file
        raise ArtifactError(
            f"{where} cannot be read ({type(exc).__name__}): rebuild it with `{rebuild}`."
        ) from None
    check(table, schema, where, rebuild)
    return table.to_pandas()
