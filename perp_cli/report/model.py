"""The report's neutral table model (``Table`` → ``Row`` → ``Cell``) and how a cell prints a number.

A cell keeps its text as printed beside the numbers behind it (mean, CI bounds, std) and a bold
flag, so every format in ``formats`` writes the same table from the same data; ``builders``
fills the model. Nothing here knows the paper's tables, simulates or reads the artifact store.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

MISSING = "–"
"""What a cell shows where there is no number (as the paper's "-")."""


@dataclass(frozen=True)
class Cell:
    """One printed cell and the numbers behind it (None where there are none)."""

    text: str
    value: float | int | None = None
    ci_low: float | None = None
    ci_high: float | None = None
    std: float | None = None
    bold: bool = False


@dataclass(frozen=True)
class Row:
    """A labelled row; ``source`` says whose numbers it holds: ours or the paper's."""

    label: str
    cells: tuple[Cell, ...]
    source: Literal["ours", "paper"] = "ours"


@dataclass(frozen=True)
class Table:
    """A titled table; ``columns[0]`` heads the row labels, the rest head ``Row.cells``.

    ``header``, when given, is ``(group, label)`` for each of ``columns[1:]`` (the δ and the
    quantity: ``("δ=20 (2 s)", "Avg. std ↓")``), for renderers that draw two header rows;
    ``banner`` is what every rendering of the table starts with ("" for none).
    """

    key: str
    title: str
    columns: tuple[str, ...]
    rows: tuple[Row, ...]
    footnote: str = ""
    header: tuple[tuple[str, str], ...] = ()
    banner: str = ""


# --------------------------------------------------------------------------- formatting


def _finite(value: object) -> bool:
    try:
        return value is not None and math.isfinite(float(value))  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return False


def _number(value: float | None, decimals: int, signed: bool = False) -> str:
    if not _finite(value):
        return MISSING
    return f"{value:+.{decimals}f}" if signed else f"{value:.{decimals}f}"


def _with_ci(
    mean: float | None, low: float | None, high: float | None, decimals: int, signed: bool = False
) -> str:
    text = _number(mean, decimals, signed)
    if text != MISSING and _finite(low) and _finite(high):
        text += f" [{_number(low, decimals, signed)}, {_number(high, decimals, signed)}]"
    return text


def _with_std(mean: float | None, std: float | None, decimals: int) -> str:
    text = _number(mean, decimals)
    if text != MISSING and _finite(std):
        text += f" ± {std:.{decimals}f}"
    return text


def _clean(value: Any) -> float | int | None:
    """A JSON-safe number: numpy scalars made plain, NaN and inf made None."""
    if value is None:
        return None
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, int):
        return value
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    if not math.isfinite(number):
        return None
    return int(number) if hasattr(value, "dtype") and value.dtype.kind in "iu" else number
