"""A drive recorded as it goes, and published as a ``drive`` artifact (design §12.3).

While a person drives, the drive is *pending*: ``<store>/.drives/<id>/`` holds
``drive.json`` (what the drive is: its config, seed, inputs and command, written before the
first step) and one pair of part files per second of wall time, ``ring-<n>.parquet`` then
``steps-<n>.parquet``. Each part is written to a temporary name, fsynced and renamed, so a
part is whole or absent: a killed server leaves the rows up to its last second, never half
a file. The recording process holds ``alive.lock`` (``flock``) the whole time.

Publishing (``publish``) joins the parts into ``steps.parquet`` and ``ring.parquet``, adds
``simulated.parquet`` (the same episode with a simulated driver, ``counterpart``) and goes
through the store's own staging and atomic rename (``ArtifactStore.build``), then removes
the pending directory. A pending drive whose lock nobody holds was left by a killed server:
``recover`` publishes it, marked unfinished (end ``"killed"``); ``perp drive`` does so at
its start and ``perp drive --recover`` alone. A crash while publishing leaves the pending
directory, so the next recovery publishes it again (or finds it published and tidies up).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from perp_cli.store.manifest import InputRecord
from perp_cli.store.manifest_rules import is_artifact_id
from perp_cli.store.publisher import fsync_dir

#: Pending drives, beside the store's ``.tmp`` (which every build cleans: not here).
PENDING = ".drives"
STEPS_FILE = "steps.parquet"
RING_FILE = "ring.parquet"
SIMULATED_FILE = "simulated.parquet"
_DESCRIPTION = "drive.json"
_LOCK = "alive.lock"
#: How a drive ended, and which ends count as finished (the person or the drive's own end).
ENDS: dict[str, bool] = {
    "finish": True,
    "duration": True,
    "collision": True,
    "closed": False,
    "interrupted": False,
    "killed": False,
    "failed": False,
}
#: Column types of each table (``table_schemas`` holds what readers check).
STEP_TYPES: dict[str, str] = {
    "step": "int32", "time_s": "float64", "wall_s": "float64", "advice": "float64",
    "commanded": "float64", "ego_speed": "float64", "gap": "float64",
    "leader_speed": "float64", "ring_speed": "float64", "brake": "bool",
}  # fmt: skip
RING_TYPES: dict[str, str] = {
    "step": "int32", "vehicle": "int16", "position": "float32", "speed": "float32"
}  # fmt: skip
SIMULATED_TYPES: dict[str, str] = {
    "step": "int32", "time_s": "float64", "advice": "float64", "commanded": "float64",
    "ego_speed": "float64", "ring_speed": "float64",
}  # fmt: skip


#: pyarrow's name of a type where it is not the type's own.
_ARROW = {"bool": "bool_"}


def _table(columns: dict[str, list], types: dict[str, str]):
    import pyarrow as pa

    schema = pa.schema(
        [(name, getattr(pa, _ARROW.get(kind, kind))()) for name, kind in types.items()]
    )
    return pa.Table.from_pydict({name: columns[name] for name in types}, schema=schema)


def write_table(table, path: Path, artifact_id: str | None = None) -> None:
    """``table`` to ``path`` whole or not at all: a temporary name, fsynced, renamed."""
    import pyarrow.parquet as pq

    if artifact_id is not None:
        table = table.replace_schema_metadata({b"perp.artifact_id": artifact_id.encode()})
    temporary = path.with_name(path.name + ".part")
    pq.write_table(table, temporary, compression="zstd", compression_level=3)
    with temporary.open("rb") as handle:
        os.fsync(handle.fileno())
    os.replace(temporary, path)
    fsync_dir(path.parent)


@dataclass
class PendingDrive:
    """One pending drive's directory, its lock held by this process (see the module)."""

    directory: Path
    handle: Any
    parts: int = 0

    @property
    def drive_id(self) -> str:
        return self.directory.name

    @classmethod
    def begin(cls, store_root: Path, drive_id: str, description: dict) -> PendingDrive:
        """Make the drive's pending directory, take its lock, write what the drive is."""
        directory = Path(store_root) / PENDING / drive_id
        directory.mkdir(parents=True)
        handle = (directory / _LOCK).open("a")
        fcntl.flock(handle, fcntl.LOCK_EX)
        temporary = directory / f"{_DESCRIPTION}.part"
        temporary.write_text(json.dumps(description, indent=2, sort_keys=True) + "\n")
        with temporary.open("rb") as file:
            os.fsync(file.fileno())
        os.replace(temporary, directory / _DESCRIPTION)
        fsync_dir(directory)
        return cls(directory, handle)

    def write_part(self, steps: dict[str, list], ring: dict[str, list]) -> None:
        """The rows since the last part: the ring's samples first, so every step row on disk
        has its ring samples (a kill between the two leaves ring rows that are dropped)."""
        if not steps["step"]:
            return
        self.parts += 1
        write_table(_table(ring, RING_TYPES), self.directory / f"ring-{self.parts:06d}.parquet")
        write_table(_table(steps, STEP_TYPES), self.directory / f"steps-{self.parts:06d}.parquet")

    def description(self) -> dict:
        return json.loads((self.directory / _DESCRIPTION).read_text())

    def release(self) -> None:
        with contextlib.suppress(OSError, ValueError):
            fcntl.flock(self.handle, fcntl.LOCK_UN)
            self.handle.close()


def claim_orphans(store_root: Path) -> list[PendingDrive]:
    """The pending drives no process is recording (their server was killed), each locked for
    the caller; a directory with no description (killed before its first write) is removed."""
    import shutil

    base = Path(store_root) / PENDING
    claimed = []
    for directory in sorted(base.iterdir()) if base.is_dir() else []:
        if not (directory.is_dir() and is_artifact_id("drive", directory.name)):
            continue
        handle = (directory / _LOCK).open("a")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            continue  # a live drive
        if not (directory / _DESCRIPTION).is_file():
            shutil.rmtree(directory, ignore_errors=True)
            handle.close()
            continue
        claimed.append(PendingDrive(directory, handle))
    return claimed


@dataclass(frozen=True)
class _Recorded:
    """An input as ``drive.json`` recorded it when the drive began (``Artifact.ref``)."""

    record: InputRecord

    def ref(self) -> InputRecord:
        return self.record


def joined(pending: PendingDrive):
    """The steps and ring rows of every part on disk, as two pyarrow tables."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    def read(prefix: str, types: dict[str, str]):
        paths = sorted(pending.directory.glob(f"{prefix}-*.parquet"))
        empty = _table({name: [] for name in types}, types)
        return pa.concat_tables([empty, *(pq.read_table(p) for p in paths)])

    steps = read("steps", STEP_TYPES)
    ring = read("ring", RING_TYPES)
    if steps.num_rows:
        last = int(steps.column("step")[-1].as_py())
        ring = ring.filter(np.asarray(ring.column("step")) <= last)
    return steps, ring


def publish(
    store: Any,
    pending: PendingDrive,
    end: str,
    counterpart: Callable[[dict, int], dict[str, list] | None],
):
    """Publish ``pending`` as its ``drive`` artifact, ended by ``end`` (``ENDS``); the
    simulated driver's episode of as many steps comes from ``counterpart(config, steps)``
    (None: the table is left out, the metrics say so). Removes the pending directory. A
    drive of no step (the page closed before the first) is no data: nothing is published,
    and None returned."""
    import shutil

    description = pending.description()
    config, drive_id = description["config"], pending.drive_id
    steps, ring = joined(pending)
    if not steps.num_rows:
        shutil.rmtree(pending.directory, ignore_errors=True)
        pending.release()
        return None

    def make(directory: Path) -> dict[str, Any]:
        write_table(steps, directory / STEPS_FILE, drive_id)
        write_table(ring, directory / RING_FILE, drive_id)
        simulated = counterpart(config, steps.num_rows)
        if simulated is not None:
            table = _table(simulated, SIMULATED_TYPES)
            write_table(table, directory / SIMULATED_FILE, drive_id)
        return drive_metrics(steps.to_pydict(), simulated, end)

    inputs = [_Recorded(InputRecord.model_validate(r)) for r in description["inputs"]]
    artifact, _ = store.build(
        "drive",
        drive_id,
        config=config,
        seed=description["seed"],
        inputs=inputs,
        make=make,
        command=description["command"],
    )
    shutil.rmtree(pending.directory, ignore_errors=True)
    pending.release()
    return artifact


def drive_metrics(steps: dict[str, list], simulated: dict[str, list] | None, end: str) -> dict:
    """What a drive's manifest says of it: how it ended, how long, how it was driven."""
    advice = np.asarray(steps["advice"], dtype=float)
    commanded = np.asarray(steps["commanded"], dtype=float)
    offset = commanded - advice
    advised = np.isfinite(offset)

    def mean(values) -> float | None:
        values = np.asarray(values, dtype=float)
        return float(values.mean()) if values.size else None

    times = steps["time_s"]
    return {
        "finished": ENDS[end],
        "end": end,
        "steps": len(times),
        "duration_s": float(times[-1]) if times else 0.0,
        "wall_s": float(steps["wall_s"][-1]) if times else 0.0,
        "collided": end == "collision",
        "mean_offset": mean(offset[advised]),
        "offset_std": float(offset[advised].std()) if advised.any() else None,
        "mean_ring_speed": mean(steps["ring_speed"]),
        "mean_ego_speed": mean(steps["ego_speed"]),
        "simulated_mean_ring_speed": mean(simulated["ring_speed"]) if simulated else None,
        "simulated": simulated is not None,
    }
