"""What the table builders share: the (policy, δ) grid, its column heads, the per-δ cell loop,
the CI labels and footnote phrases, and the paper's "(paper)" rows.

Every table of ``delta_tables`` has a column group per hold length; ``delta_columns`` heads
them, ``policy_rows`` fills a row per policy (a missing (policy, δ) leaves its group's cells
``MISSING``) and adds the paper's row under ours where asked (``paper_row``), so the loop over
δs is written once. Nothing here renders, simulates or reads the artifact store.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import pandas as pd

from perp_cli.names import UNLEARNED_POLICIES, Metric
from perp_cli.report.model import MISSING, Cell, Row, is_finite
from perp_cli.report.tables import display_name, policy_rank

PAPER_SUFFIX = " (paper)"
"""What a row of the paper's numbers is labelled with, after the policy's name."""

FEW_KEPT = 10
"""A mean over fewer kept rollouts is marked with its count and never ranked best: when a
policy crashes almost every driver, the few left say little about it."""

Stats = dict[str, Any]
"""One row of ``tables.summarize``: a (policy, δ)'s counts and every metric's statistics."""


@dataclass(frozen=True)
class Grid:
    """The (policy, δ) cells a report covers: the summary, each cell's row of it, and the
    policies (in the paper's order) and δs present; how the tables are to be drawn."""

    summary: pd.DataFrame
    lookup: dict[tuple[str, int], Stats]
    policies: tuple[str, ...]
    deltas: tuple[int, ...]
    compare_paper: bool
    step_length: float

    @classmethod
    def of(cls, summary: pd.DataFrame, compare_paper: bool, step_length: float) -> Grid:
        lookup = {(str(r["policy"]), int(r["delta"])): r for r in summary.to_dict("records")}
        policies = tuple(sorted({policy for policy, _ in lookup}, key=policy_rank))
        deltas = tuple(sorted({delta for _, delta in lookup}))
        return cls(summary, lookup, policies, deltas, compare_paper, step_length)


# --------------------------------------------------------------------------- heads and labels


def delta_label(delta: int, step_length: float = 0.1) -> str:
    """The paper's column head for a hold length: "δ=20 (2 s)"."""
    return f"δ={delta} ({delta * step_length:g} s)"


def delta_columns(
    deltas: Sequence[int], heads: Sequence[str], step_length: float
) -> tuple[tuple[str, ...], tuple[tuple[str, str], ...]]:
    """The columns of a table with one group of ``heads`` per δ ("Avg. std ↓ δ=20 (2 s)"),
    and its ``Table.header``: ``(δ label, head)`` for each."""
    header = tuple((delta_label(delta, step_length), head) for delta in deltas for head in heads)
    return ("Policy", *(f"{head} {label}" for label, head in header)), header


def best_decimals(metric: Metric) -> int:
    """The decimals of the unscaled value at which two means print alike: the bold mark ties
    them (3 decimals of CO2 at ×10⁸ are the 10⁵ digit: -5)."""
    return metric.decimals - round(math.log10(metric.scale))


def confidence_label(frame: pd.DataFrame) -> str:
    """ "95%": the confidence level the frame's intervals were taken at."""
    if "confidence" in frame.columns and len(frame):
        return f"{float(frame['confidence'].iloc[0]) * 100:g}%"
    return "95%"


def ci_label(frame: pd.DataFrame) -> str:
    """ "95% bootstrap CI, 2000 resamples": the resample count is what a verdict near the edge
    moves with, so every table with a CI says it."""
    text = f"{confidence_label(frame)} bootstrap CI"
    if "resamples" in frame.columns and len(frame):
        counts = sorted({int(n) for n in frame["resamples"] if is_finite(n)})
        if counts:
            text += f", {'/'.join(str(n) for n in counts)} resamples"
    return text


def baselines_note(policies: Sequence[str]) -> str:
    """Which policies the bold mark leaves out, for a footnote."""
    names = [display_name(p) for p in policies if p in UNLEARNED_POLICIES]
    if not names:
        return "(OSL is not a candidate, as in the paper)"
    return f"(the baselines {', '.join(names)} are not candidates; the paper never bolds OSL)"


# --------------------------------------------------------------------------- rows

_Reference = TypeVar("_Reference")

CellsOf = Callable[[str, int, Stats], list[Cell]]
"""A (policy, δ)'s cells of one column group, from its row of the summary."""


def paper_row(
    policy: str,
    deltas: Sequence[int],
    reference: Callable[[str, int], _Reference | None],
    cells: Callable[[_Reference], list[Cell]],
) -> Row | None:
    """The "(paper)" row under ``policy``'s own: ``cells`` of the paper's number at each δ it
    reports (``reference``), as many missing cells at the others; None where the paper
    reports the policy at none of ``deltas``."""
    per_delta = [reference(policy, delta) for delta in deltas]
    printed = [None if number is None else cells(number) for number in per_delta]
    width = next((len(group) for group in printed if group is not None), None)
    if width is None:
        return None
    blank = [Cell(MISSING)] * width
    row_cells = [cell for group in printed for cell in (blank if group is None else group)]
    return Row(display_name(policy) + PAPER_SUFFIX, tuple(row_cells), "paper")


def policy_rows(
    grid: Grid,
    deltas: Sequence[int],
    width: int,
    cells: CellsOf,
    reference: Callable[[str, int], _Reference | None] | None = None,
    paper_cells: Callable[[_Reference], list[Cell]] | None = None,
) -> list[Row]:
    """A row per policy of ``grid``: ``cells`` at each of ``deltas`` (``width`` missing cells
    where the policy was not evaluated), each followed, when the grid compares with the
    paper and the paper has the policy (``reference``), by the paper's row."""
    rows: list[Row] = []
    for policy in grid.policies:
        ours: list[Cell] = []
        for delta in deltas:
            stats = grid.lookup.get((policy, delta))
            ours += [Cell(MISSING)] * width if stats is None else cells(policy, delta, stats)
        rows.append(Row(display_name(policy), tuple(ours)))
        if grid.compare_paper and reference is not None and paper_cells is not None:
            if row := paper_row(policy, deltas, reference, paper_cells):
                rows.append(row)
    return rows


def driver_label(eval_config: dict) -> str | None:
    """How a table names the driver model an eval judged with ("'perfect'", "'trait'
    (offset_std 0.5)"), or None for the paper's driver with its defaults."""
    driver = (eval_config.get("eval") or {}).get("driver", "trait")
    params = eval_config.get("driver") or {}
    if driver == "trait" and not params:
        return None
    settings = ", ".join(f"{key} {value:g}" for key, value in sorted(params.items()))
    return f"'{driver}'" + (f" ({settings})" if settings else "")
