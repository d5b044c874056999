"""A person's drive in the report (``perp report --drive ID``, design §12.4): one table and
two figures, from the drive's tables.

- the table: what the drive was (policy, how it ended, how long), how the person drove
  against the advice (their mean offset, its spread, how much of the time they were within
  1 m/s of it), the ring's speed and their own against the same episode with a simulated
  driver, and the trait the DTI inferred from their windows where a DTI read the drive;
- ``drive_offset.png``: the advice, the commanded and the driven speed over time, and the
  offset from the advice (its 1 s mean) under them;
- ``drive_ring_speed.png``: the ring's mean speed over time, the person's drive against the
  simulated driver's.

Nothing here simulates or reads the store: the stage hands in the tables.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from perp_cli.names import DISPLAY_NAMES
from perp_cli.report.figures import _save
from perp_cli.report.files import figure_name
from perp_cli.report.model import MISSING, Cell, Row, Table, number_text

OFFSET_FIGURE = figure_name("drive_offset")
RING_FIGURE = figure_name("drive_ring_speed")
#: Within this of the advice (m/s), a step counts as following it.
FOLLOWING = 1.0


def _mean(values) -> float | None:
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    return float(values.mean()) if values.size else None


def _cell(value: float | None, decimals: int = 2, signed: bool = False, unit: str = "") -> Cell:
    text = number_text(value, decimals, signed)
    return Cell(text + (f" {unit}" if unit and text != MISSING else ""), value)


def drive_table(
    drive_id: str,
    config: dict,
    metrics: dict,
    steps: pd.DataFrame,
    simulated: pd.DataFrame | None,
    inferred: tuple[str, dict] | None,
) -> Table:
    """The drive's table (see the module docstring); ``inferred`` is (the DTI's id, its
    metrics of this drive) where a DTI read it."""
    offset = (steps["commanded"] - steps["advice"]).to_numpy(dtype=float)
    offset = offset[np.isfinite(offset)]
    policy = config.get("policy", "?")
    name = "No advice" if policy == "none" else DISPLAY_NAMES.get(policy, policy)
    held = f", δ = {config['delta']}" if config.get("delta") else ""
    end = f"{'finished' if metrics.get('finished') else 'unfinished'} ({metrics.get('end')})"
    length = f"{metrics.get('duration_s', 0):.1f} s at ×{config.get('speed', 1):g}"
    ring, ego = _mean(steps["ring_speed"]), _mean(steps["ego_speed"])
    sim_ring = None if simulated is None else _mean(simulated["ring_speed"])
    sim_ego = None if simulated is None else _mean(simulated["ego_speed"])
    gain = None if ring is None or sim_ring is None else ring - sim_ring
    following = float((np.abs(offset) <= FOLLOWING).mean() * 100) if offset.size else None
    spread = float(offset.std()) if offset.size else None
    blank = Cell("")
    rows = [
        Row("Advice", (Cell(f"{name}{held}"), blank)),
        Row("Drive", (Cell(end), Cell(length))),
        Row("Offset from the advice: mean, std", (
            _cell(_mean(offset), signed=True, unit="m/s"), _cell(spread, unit="m/s"))),
        Row(f"Steps within {FOLLOWING:g} m/s of the advice", (
            _cell(following, 0, unit="%"), blank)),
        Row("Ring speed: you, simulated driver", (
            _cell(ring, unit="m/s"), _cell(sim_ring, unit="m/s"))),
        Row("Ring speed: you − simulated driver", (
            _cell(gain, signed=True, unit="m/s"), blank)),
        Row("Your car's speed: you, simulated driver", (
            _cell(ego, unit="m/s"), _cell(sim_ego, unit="m/s"))),
    ]  # fmt: skip
    footnote = (
        f"From {drive_id}. The simulated driver drives the same episode (seed "
        f"{config.get('episode_seed')}) under the same advice: the "
        f"'{config.get('simulated_driver', 'trait')}' driver model with trait 0, or IDM "
        "where there is no advice."
    )
    if inferred is not None:
        dti_id, read = inferred
        trait = _cell(read.get("inferred_trait"), 1, signed=True, unit="m/s")
        rows.append(Row("Trait the DTI infers", (trait, Cell(f"{read.get('windows')} windows"))))
        footnote += f" The trait is inferred by {dti_id} (perp train-dti --drives)."
    else:
        footnote += f" No DTI read it: `perp train-dti --drives {drive_id}` infers its trait."
    if simulated is None:
        footnote += " It has no simulated counterpart (its policy's artifacts were gone)."
    return Table(
        "drive",
        f"Drive {drive_id}: a person at the wheel",
        ("", "Value", ""),
        tuple(rows),
        footnote=footnote,
    )


def offset_figure(steps: pd.DataFrame, path: Path, title: str) -> Figure:
    """The advice, command and speed over time, and the offset from the advice beneath."""
    figure = Figure(figsize=(8.0, 5.6), dpi=110)
    top, bottom = figure.subplots(2, 1, sharex=True, height_ratios=(3, 2))
    t = steps["time_s"].to_numpy(dtype=float)
    top.plot(t, steps["advice"], color="tab:blue", linewidth=2, label="advice")
    top.plot(t, steps["commanded"], color="tab:red", linewidth=1.2, label="you command")
    top.plot(t, steps["ego_speed"], color="black", linewidth=1, alpha=0.7, label="your speed")
    top.set_ylabel("speed (m/s)")
    top.legend(loc="best", fontsize="small")
    top.grid(True, alpha=0.3)
    top.set_title(title)
    offset = (steps["commanded"] - steps["advice"]).astype(float)
    per_second = offset.rolling(10, min_periods=1).mean()
    bottom.plot(t, offset, color="tab:red", linewidth=0.6, alpha=0.4, label="per step")
    bottom.plot(t, per_second, color="tab:red", linewidth=1.6, label="1 s mean")
    bottom.axhline(0.0, color="tab:blue", linewidth=1)
    bottom.set_ylabel("offset from advice (m/s)")
    bottom.set_xlabel("time since warm-up (s)")
    bottom.grid(True, alpha=0.3)
    if offset.notna().any():
        bottom.legend(loc="best", fontsize="small")
    else:
        bottom.text(0.5, 0.5, "no advice: no offset", transform=bottom.transAxes, ha="center")
    figure.tight_layout()
    _save(figure, path)
    return figure


def ring_speed_figure(
    steps: pd.DataFrame, simulated: pd.DataFrame | None, path: Path, title: str
) -> Figure:
    """The ring's mean speed over time: the person's drive and the simulated driver's."""
    figure = Figure(figsize=(8.0, 3.6), dpi=110)
    axes = figure.add_subplot()
    axes.plot(steps["time_s"], steps["ring_speed"], color="tab:red", label="your drive")
    if simulated is not None:
        axes.plot(simulated["time_s"], simulated["ring_speed"], color="tab:gray",
                  label="the same episode, simulated driver")  # fmt: skip
    axes.set_xlabel("time since warm-up (s)")
    axes.set_ylabel("mean speed of the 40 cars (m/s)")
    axes.set_title(title)
    axes.grid(True, alpha=0.3)
    axes.legend(loc="best", fontsize="small")
    figure.tight_layout()
    _save(figure, path)
    return figure
