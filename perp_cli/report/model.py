"""The report's neutral table model (``Table`` → ``Row`` → ``Cell``) and how a cell prints a number.

A cell keeps its text as printed beside the numbers behind it (mean, CI bounds, std) and a bold
flag, so every format in ``formats`` writes the same table from the same data; ``builders``
fills the model. Nothing here knows the paper's tables, simulates or reads the artifact store.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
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


def first_banner(tables: Iterable[Table]) -> str:
    """The banner a rendering of ``tables`` opens with: the first table's that has one."""
    return next((table.banner for table in tables if table.banner), "")


# --------------------------------------------------------------------------- formatting
# How a cell's text prints a number: the builders and ``claims`` write cells with these, and
# the formats write a cell's numbers with ``json_number``.


def is_finite(value: object) -> bool:
    """Whether ``value`` is a number and neither NaN nor infinite."""
    try:
        return value is not None and math.isfinite(float(value))  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return False


def number_text(value: float | None, decimals: int, signed: bool = False) -> str:
    """``value`` with ``decimals`` decimals (a sign with ``signed``); ``MISSING`` if none."""
    if not is_finite(value):
        return MISSING
    return f"{value:+.{decimals}f}" if signed else f"{value:.{decimals}f}"


def ci_text(
    mean: float | None, low: float | None, high: float | None, decimals: int, signed: bool = False
) -> str:
    """ "7.123 [7.001, 7.245]": the mean and, where it has one, its CI in brackets."""
    text = number_text(mean, decimals, signed)
    if text != MISSING and is_finite(low) and is_finite(high):
        text += f" [{number_text(low, decimals, signed)}, {number_text(high, decimals, signed)}]"
    return text


def std_text(mean: float | None, std: float | None, decimals: int) -> str:
    """ "21000.5 ± 200.1": the mean and, where it has one, its std."""
    text = number_text(mean, decimals)
    if text != MISSING and is_finite(std):
        text += f" ± {std:.{decimals}f}"
    return text


def json_number(value: Any) -> float | int | None:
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
