"""The paper's tables built from our aggregates, and their renderers.

``build_tables`` turns the output of ``tables.summarize`` and ``tables.paired_differences``
into a neutral table model (``Table`` → ``Row`` → ``Cell``: text as printed, the raw numbers
behind it, a bold flag). ``render`` writes that model as rich text, markdown, LaTeX (booktabs),
CSV (one long table for all tables) or JSON. The paper's own numbers (``paper``) are only ever
added as rows labelled "(paper)", never mixed into ours.

Nothing here simulates or reads the artifact store.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import pandas as pd
from rich.console import Console
from rich.table import Table as RichTable
from rich.text import Text

from perp_cli.errors import UserError
from perp_cli.names import FORMATS
from perp_cli.report import paper
from perp_cli.report.tables import (
    LEARNED_POLICIES,
    METRICS,
    RESIDUAL_POLICIES,
    best_per_column,
    display_name,
    policy_rank,
)

Format = Literal["rich", "markdown", "latex", "csv", "json"]

MISSING = "–"
"""What a cell shows where there is no number (as the paper's "-")."""

PAPER_SUFFIX = " (paper)"

SPEED_DECIMALS = 3
EMISSIONS_G_DECIMALS = 1
EMISSIONS_E8_DECIMALS = 3
# Emissions are compared for the bold mark as printed at the paper's ×10^8 scale: 3 decimals
# of 1e8 are the 1e5 digit.
_EMISSIONS_BEST_DECIMALS = -5

FEW_KEPT = 10
"""A mean over fewer kept rollouts is marked with its count and never ranked best: when a
policy crashes almost every driver, the few left say little about it."""

METRIC_LABELS: dict[str, str] = {
    "avg_speed": "avg. speed (m/s)",
    "speed_std": "avg. std (m/s)",
    "fleet_speed_std": "fleet speed std (m/s)",
    "co2_g": "CO2 (g)",
    "co2_paper": "CO2 (×10⁸)",
    "fuel": "fuel",
}

# (divide by, decimals) when a metric's paired difference is printed
_DIFF_FORMAT: dict[str, tuple[float, int]] = {
    "avg_speed": (1.0, 3),
    "speed_std": (1.0, 3),
    "fleet_speed_std": (1.0, 3),
    "co2_g": (1.0, 1),
    "co2_paper": (paper.EMISSIONS_SCALE, 3),
    "fuel": (1.0, 1),
}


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
    """A titled table; ``columns[0]`` heads the row labels, the rest head ``Row.cells``."""

    key: str
    title: str
    columns: tuple[str, ...]
    rows: tuple[Row, ...]
    footnote: str = ""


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


def delta_label(delta: int, step_length: float = 0.1) -> str:
    """The paper's column head for a hold length: "δ=20 (2 s)"."""
    return f"δ={delta} ({delta * step_length:g} s)"


def _confidence_label(frame: pd.DataFrame) -> str:
    if "confidence" in frame.columns and len(frame):
        return f"{float(frame['confidence'].iloc[0]) * 100:g}%"
    return "95%"


# --------------------------------------------------------------------------- table builders


def _speed_table(
    key: str,
    title: str,
    deltas: Sequence[int],
    policies: Sequence[str],
    lookup: dict[tuple[str, int], dict[str, Any]],
    summary: pd.DataFrame,
    optimal_speed: float | None,
    compare_paper: bool,
    step_length: float,
) -> Table:
    columns = ["Policy"]
    for delta in deltas:
        label = delta_label(delta, step_length)
        columns += [f"Avg. speed (m/s) ↑ {label}", f"Avg. std ↓ {label}"]
    rankable = summary.loc[summary["n_kept"] >= FEW_KEPT]
    best_speed = best_per_column(rankable, "avg_speed_mean", decimals=SPEED_DECIMALS)
    best_std = best_per_column(rankable, "speed_std_mean", decimals=SPEED_DECIMALS)
    few_kept = False
    rows: list[Row] = []
    if optimal_speed is not None:
        cells = [Cell(_number(optimal_speed, SPEED_DECIMALS), _clean(optimal_speed)), Cell(MISSING)]
        rows.append(Row("Optimal", tuple(cells * len(deltas))))
    if compare_paper:
        cells = [Cell(_number(paper.OPTIMAL_SPEED, SPEED_DECIMALS), paper.OPTIMAL_SPEED)]
        rows.append(
            Row("Optimal" + PAPER_SUFFIX, tuple((*cells, Cell(MISSING)) * len(deltas)), "paper")
        )
    for policy in policies:
        ours: list[Cell] = []
        for delta in deltas:
            stats = lookup.get((policy, delta))
            if stats is None:
                ours += [Cell(MISSING), Cell(MISSING)]
                continue
            kept = int(stats["n_kept"])
            marker = f" (n={kept})" if 0 < kept < FEW_KEPT else ""
            few_kept = few_kept or bool(marker)
            for metric, best in (("avg_speed", best_speed), ("speed_std", best_std)):
                mean, low, high = (stats[f"{metric}_{s}"] for s in ("mean", "ci_low", "ci_high"))
                ours.append(
                    Cell(
                        _with_ci(mean, low, high, SPEED_DECIMALS) + marker,
                        _clean(mean),
                        _clean(low),
                        _clean(high),
                        _clean(stats[f"{metric}_std"]),
                        bold=policy in best.get(delta, frozenset()) and _finite(mean),
                    )
                )
        rows.append(Row(display_name(policy), tuple(ours)))
        if compare_paper:
            reference = [paper.speed(policy, delta) for delta in deltas]
            if any(ref is not None for ref in reference):
                cells_paper: list[Cell] = []
                for ref in reference:
                    if ref is None:
                        cells_paper += [Cell(MISSING), Cell(MISSING)]
                    else:
                        cells_paper += [
                            Cell(_number(ref.avg_speed, SPEED_DECIMALS), ref.avg_speed),
                            Cell(_number(ref.avg_std, SPEED_DECIMALS), ref.avg_std),
                        ]
                rows.append(Row(display_name(policy) + PAPER_SUFFIX, tuple(cells_paper), "paper"))
    conf = _confidence_label(summary)
    footnote = (
        f"Mean over the rollouts without a collision, {conf} bootstrap CI of the mean in brackets. "
        "Avg. speed: mean speed of all vehicles; Avg. std: std over time of the ego's speed, "
        "averaged over rollouts. Optimal: the ring's uniform-flow speed (no std). "
        "Bold: the best learned policy per column (OSL is not a candidate, as in the paper)."
    )
    if few_kept:
        footnote += (
            f" (n=k): only k rollouts were left without a collision, fewer than {FEW_KEPT}; such "
            "a cell is never bold."
        )
    if compare_paper:
        footnote += (
            " Rows marked (paper) are the paper's numbers, not ours; the paper prints Optimal "
            "and OSL once, and they do not depend on δ."
        )
    return Table(key, title, tuple(columns), tuple(rows), footnote)


def _emissions_table(
    deltas: Sequence[int],
    policies: Sequence[str],
    lookup: dict[tuple[str, int], dict[str, Any]],
    summary: pd.DataFrame,
    compare_paper: bool,
    step_length: float,
) -> Table:
    columns = ["Policy"]
    for delta in deltas:
        label = delta_label(delta, step_length)
        columns += [f"CO2 (g) {label}", f"CO2 (×10⁸) {label}"]
    best = {
        "co2_g": best_per_column(summary, "co2_g_mean", decimals=EMISSIONS_G_DECIMALS),
        "co2_paper": best_per_column(summary, "co2_paper_mean", decimals=_EMISSIONS_BEST_DECIMALS),
    }
    scale = paper.EMISSIONS_SCALE
    rows: list[Row] = []
    for policy in policies:
        ours: list[Cell] = []
        for delta in deltas:
            stats = lookup.get((policy, delta))
            if stats is None:
                ours += [Cell(MISSING), Cell(MISSING)]
                continue
            for metric, divisor, decimals in (
                ("co2_g", 1.0, EMISSIONS_G_DECIMALS),
                ("co2_paper", scale, EMISSIONS_E8_DECIMALS),
            ):
                mean, std, low, high = (
                    stats[f"{metric}_{s}"] / divisor for s in ("mean", "std", "ci_low", "ci_high")
                )
                bold = policy in best[metric].get(delta, frozenset()) and _finite(mean)
                ours.append(
                    Cell(
                        _with_std(mean, std, decimals),
                        _clean(mean),
                        _clean(low),
                        _clean(high),
                        _clean(std),
                        bold,
                    )
                )
        rows.append(Row(display_name(policy), tuple(ours)))
        if compare_paper:
            reference = [paper.emissions(policy, delta) for delta in deltas]
            if any(ref is not None for ref in reference):
                cells_paper: list[Cell] = []
                for ref in reference:
                    cells_paper.append(Cell(MISSING))
                    if ref is None:
                        cells_paper.append(Cell(MISSING))
                    else:
                        text = _with_std(ref.mean, ref.std, EMISSIONS_E8_DECIMALS)
                        cells_paper.append(Cell(text, ref.mean, std=ref.std))
                rows.append(Row(display_name(policy) + PAPER_SUFFIX, tuple(cells_paper), "paper"))
    footnote = (
        "Total CO2 per rollout, mean ± std over the rollouts without a collision (std with "
        "ddof=1). g: Σ CO2 over vehicles and steps × step length; ×10⁸: the paper's unit, "
        "Σ CO2 in mg/s over vehicles and steps with no step-length factor, divided by 10⁸. "
        "Bold: the lowest learned policy per δ."
    )
    if compare_paper:
        footnote += " Rows marked (paper) are the paper's numbers (×10⁸ only), not ours."
    return Table("emissions", "Emissions", tuple(columns), tuple(rows), footnote)


def _collisions_table(
    deltas: Sequence[int],
    policies: Sequence[str],
    lookup: dict[tuple[str, int], dict[str, Any]],
    summary: pd.DataFrame,
    compare_paper: bool,
    step_length: float,
) -> Table:
    columns = ["Policy", *(delta_label(delta, step_length) for delta in deltas)]
    best = best_per_column(summary, "collisions")
    rows: list[Row] = []
    for policy in policies:
        ours: list[Cell] = []
        for delta in deltas:
            stats = lookup.get((policy, delta))
            if stats is None:
                ours.append(Cell(MISSING))
                continue
            count = int(stats["collisions"])
            ours.append(Cell(str(count), count, bold=policy in best.get(delta, frozenset())))
        rows.append(Row(display_name(policy), tuple(ours)))
        if compare_paper:
            reference = [paper.collisions(policy, delta) for delta in deltas]
            if any(ref is not None for ref in reference):
                cells_paper = tuple(
                    Cell(MISSING) if ref is None else Cell(str(ref), ref) for ref in reference
                )
                rows.append(Row(display_name(policy) + PAPER_SUFFIX, cells_paper, "paper"))
    footnote = "Number of rollouts with a collision. Bold: the fewest among the learned policies."
    if compare_paper:
        footnote += (
            f" Rows marked (paper) are the paper's counts out of {paper.ROLLOUTS} rollouts, "
            "not ours."
        )
    return Table("collisions", "Collisions", tuple(columns), tuple(rows), footnote)


def _trait_table(traits: pd.DataFrame, step_length: float) -> Table:
    mus = sorted({float(mu) for mu in traits["trait_mu"]})
    columns = ["Policy", "δ", *(f"trait {mu:+.1f}" for mu in mus)]
    lookup = {
        (str(r["policy"]), int(r["delta"]), float(r["trait_mu"])): r
        for r in traits.to_dict("records")
    }
    keys = sorted(
        {(policy, delta) for policy, delta, _ in lookup}, key=lambda k: (k[1], policy_rank(k[0]))
    )
    rows: list[Row] = []
    for policy, delta in keys:
        cells = [Cell(delta_label(delta, step_length), delta)]
        for mu in mus:
            record = lookup.get((policy, delta, mu))
            if record is None:
                cells.append(Cell(MISSING))
                continue
            speed = record["avg_speed_mean"]
            counts = f"({int(record['collisions'])}/{int(record['n_rollouts'])})"
            cells.append(Cell(f"{_number(speed, SPEED_DECIMALS)} {counts}", _clean(speed)))
        rows.append(Row(display_name(policy), tuple(cells)))
    footnote = (
        "Per driver trait (the offset's mean, m/s): the average speed over the rollouts "
        "without a collision, then (collisions/rollouts). The pooled tables average over "
        "whichever drivers did not collide, so where collisions cluster in some traits this "
        "is the like-for-like view."
    )
    title = "By driver trait: average speed (m/s) and collisions"
    return Table("by_trait", title, tuple(columns), tuple(rows), footnote)


def _kept_table(
    deltas: Sequence[int],
    policies: Sequence[str],
    lookup: dict[tuple[str, int], dict[str, Any]],
    step_length: float,
) -> Table:
    columns = ["Policy"]
    for delta in deltas:
        label = delta_label(delta, step_length)
        columns += [f"kept {label}", f"seeds {label}"]
    rows: list[Row] = []
    for policy in policies:
        cells: list[Cell] = []
        for delta in deltas:
            stats = lookup.get((policy, delta))
            if stats is None:
                cells += [Cell(MISSING), Cell(MISSING)]
                continue
            kept, total = int(stats["n_kept"]), int(stats["n_rollouts"])
            low, high = int(stats["seed_min"]), int(stats["seed_max"])
            cells += [Cell(f"{kept}/{total}", kept), Cell(f"{low}–{high}", low)]
        rows.append(Row(display_name(policy), tuple(cells)))
    footnote = (
        "Rollouts kept after excluding collisions, of those run, and the range of episode seeds "
        "(the same seeds for every policy at a δ: the comparisons are paired)."
    )
    return Table(
        "rollouts", "Rollouts kept and episode seeds", tuple(columns), tuple(rows), footnote
    )


def _paired_table(
    metric: str,
    diffs: pd.DataFrame,
    policies: Sequence[str],
    compare_paper: bool,
    step_length: float,
) -> Table | None:
    frame = diffs.loc[(diffs["metric"] == metric) & diffs["policy"].isin(policies)]
    if frame.empty:
        return None
    baseline = str(frame["baseline"].iloc[0])
    conf = _confidence_label(frame)
    divisor, decimals = _DIFF_FORMAT[metric]
    with_paper = compare_paper and metric in ("avg_speed", "speed_std")
    columns = ["Policy", "δ", "pairs", f"Δ {METRIC_LABELS[metric]} [{conf} CI]", "verdict"]
    if with_paper:
        columns.append(f"Δ{PAPER_SUFFIX}")
    rows: list[Row] = []
    ordered = sorted(frame.to_dict("records"), key=lambda r: (policy_rank(r["policy"]), r["delta"]))
    for record in ordered:
        mean, low, high = (record[s] / divisor for s in ("mean_diff", "ci_low", "ci_high"))
        delta = int(record["delta"])
        cells = [
            Cell(delta_label(delta, step_length), delta),
            Cell(str(int(record["n_pairs"])), int(record["n_pairs"])),
            Cell(
                _with_ci(mean, low, high, decimals, signed=True),
                _clean(mean),
                _clean(low),
                _clean(high),
                bold=record["verdict"] == "better",
            ),
            Cell(str(record["verdict"]), bold=record["verdict"] == "better"),
        ]
        if with_paper:
            ours_ref = paper.speed(record["policy"], delta)
            base_ref = paper.speed(baseline, delta)
            if ours_ref is None or base_ref is None:
                cells.append(Cell(MISSING))
            else:
                field_name = "avg_speed" if metric == "avg_speed" else "avg_std"
                gap = getattr(ours_ref, field_name) - getattr(base_ref, field_name)
                cells.append(Cell(_number(gap, decimals, signed=True), round(gap, 6)))
        label = f"{display_name(record['policy'])} − {display_name(baseline)}"
        rows.append(Row(label, tuple(cells)))
    footnote = (
        f"Paired difference (policy − {display_name(baseline)}) over the rollouts with the same "
        f"episode seed where neither collided; {conf} bootstrap CI of the mean difference. The "
        "verdict says whether the CI excludes 0 "
        + ("(higher is better)." if metric == "avg_speed" else "(lower is better).")
    )
    if with_paper:
        footnote += (
            " Δ (paper): the difference of the paper's two means (the paper gives no pairs or CIs)."
        )
    title = f"Paired difference to {display_name(baseline)}: {METRIC_LABELS[metric]}"
    key = f"paired_{metric}" if baseline == "pcp" else f"paired_{baseline}_{metric}"
    return Table(key, title, tuple(columns), tuple(rows), footnote)


def build_tables(
    summary: pd.DataFrame,
    diffs: pd.DataFrame | None,
    optimal_speed: float | None,
    compare_paper: bool = False,
    *,
    step_length: float = 0.1,
    paired_policies: Sequence[str] = RESIDUAL_POLICIES,
    traits: pd.DataFrame | None = None,
    osl_diffs: pd.DataFrame | None = None,
    sources: Sequence[str] = (),
) -> list[Table]:
    """The report's tables for the policies and δs present in ``summary``.

    Table I (every δ except 1: the paper's 10, 20, 50, 100 and any other evaluated), the δ = 1
    table (when δ = 1 was evaluated), emissions, collisions, kept rollouts and seeds, and one
    paired-difference table per metric in ``diffs`` (rows for ``paired_policies``). With
    ``compare_paper`` each of our rows is followed by the paper's, labelled "(paper)".
    ``optimal_speed`` is our equilibrium speed v_eq (the Optimal row; None leaves it out).
    ``traits`` (the output of ``tables.by_trait``) adds the per-trait table after collisions;
    ``osl_diffs`` (``paired_differences`` with ``baseline="osl"``) a last table, every learned
    policy against OSL. ``sources`` (the eval ids) are named in every table's footnote, so a
    table copied out of the report still says where its numbers come from.
    """
    records = summary.to_dict("records")
    lookup = {(str(r["policy"]), int(r["delta"])): r for r in records}
    policies = sorted({policy for policy, _ in lookup}, key=policy_rank)
    deltas = sorted({delta for _, delta in lookup})
    tables: list[Table] = []
    speed_deltas = [delta for delta in deltas if delta != 1]
    common = (lookup, summary, optimal_speed, compare_paper, step_length)
    if speed_deltas:
        title = "Table I: average speed and average std"
        tables.append(_speed_table("table_i", title, speed_deltas, policies, *common))
    if 1 in deltas:
        title = "Average speed and average std at δ=1"
        tables.append(_speed_table("table_delta1", title, [1], policies, *common))
    if deltas:
        args = (deltas, policies, lookup, summary, compare_paper, step_length)
        tables.append(_emissions_table(*args))
        tables.append(_collisions_table(*args))
        if traits is not None and not traits.empty:
            tables.append(_trait_table(traits, step_length))
        tables.append(_kept_table(deltas, policies, lookup, step_length))
    if diffs is not None and not diffs.empty:
        present = [metric for metric in METRICS if metric in set(diffs["metric"])]
        for metric in present:
            table = _paired_table(metric, diffs, paired_policies, compare_paper, step_length)
            if table is not None:
                tables.append(table)
    if osl_diffs is not None and not osl_diffs.empty:
        table = _paired_table("avg_speed", osl_diffs, LEARNED_POLICIES, compare_paper, step_length)
        if table is not None:
            tables.append(table)
    if sources:
        named = f"From {', '.join(sources)}."
        tables = [
            dataclasses.replace(t, footnote=f"{t.footnote} {named}" if t.footnote else named)
            for t in tables
        ]
    return tables


# --------------------------------------------------------------------------- renderers


def _rich_table(table: Table) -> RichTable:
    out = RichTable(title=table.title, caption=table.footnote or None, caption_justify="left")
    for index, column in enumerate(table.columns):
        out.add_column(column, justify="left" if index == 0 else "right", overflow="fold")
    for row in table.rows:
        row_style = "dim italic" if row.source == "paper" else ""
        cells = [Text(row.label, style=row_style)]
        for cell in row.cells:
            style = " ".join(part for part in (row_style, "bold" if cell.bold else "") if part)
            cells.append(Text(cell.text, style=style))
        out.add_row(*cells)
    return out


def render_rich(tables: Iterable[Table], console: Console) -> None:
    """Print the tables to a rich console (bold for the best, the paper's rows dimmed)."""
    for table in tables:
        console.print(_rich_table(table))
        console.print()


def _markdown_escape(text: str) -> str:
    return text.replace("|", "\\|")


def _markdown(tables: Iterable[Table]) -> str:
    parts: list[str] = []
    for table in tables:
        lines = [f"### {table.title}", ""]
        lines.append("| " + " | ".join(_markdown_escape(c) for c in table.columns) + " |")
        lines.append("|" + "|".join(["---"] + ["---:"] * (len(table.columns) - 1)) + "|")
        for row in table.rows:
            cells = [_markdown_escape(row.label)]
            for cell in row.cells:
                text = _markdown_escape(cell.text)
                cells.append(f"**{text}**" if cell.bold and text != MISSING else text)
            lines.append("| " + " | ".join(cells) + " |")
        if table.footnote:
            lines += ["", f"_{table.footnote}_"]
        parts.append("\n".join(lines))
    return "\n\n".join(parts) + "\n"


_LATEX_SPECIAL = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    "δ": r"$\delta$",
    "±": r"$\pm$",
    "×": r"$\times$",
    "⁸": r"$^{8}$",
    "↑": r"$\uparrow$",
    "↓": r"$\downarrow$",
    "−": r"$-$",
    "–": "--",
}


def latex_escape(text: str) -> str:
    """Text made safe for a LaTeX tabular cell (the few unicode signs perp prints as math)."""
    return "".join(_LATEX_SPECIAL.get(char, char) for char in text)


def _latex(tables: Iterable[Table]) -> str:
    parts: list[str] = [
        "% perp report tables; needs \\usepackage{booktabs}",
    ]
    for table in tables:
        spec = "l" + " c" * (len(table.columns) - 1)
        lines = [
            r"\begin{table}[t]",
            r"\centering",
            rf"\caption{{{latex_escape(table.title)}}}",
            rf"\label{{tab:perp-{table.key.replace('_', '-')}}}",
            rf"\begin{{tabular}}{{{spec}}}",
            r"\toprule",
            " & ".join(latex_escape(c) for c in table.columns) + r" \\",
            r"\midrule",
        ]
        for row in table.rows:
            label = latex_escape(row.label)
            cells = [rf"\textit{{{label}}}" if row.source == "paper" else label]
            for cell in row.cells:
                text = latex_escape(cell.text)
                cells.append(rf"\textbf{{{text}}}" if cell.bold and cell.text != MISSING else text)
            lines.append(" & ".join(cells) + r" \\")
        lines += [r"\bottomrule", r"\end{tabular}"]
        if table.footnote:
            lines.append(rf"\par\smallskip{{\footnotesize {latex_escape(table.footnote)}}}")
        lines.append(r"\end{table}")
        parts.append("\n".join(lines))
    return "\n\n".join(parts) + "\n"


CSV_COLUMNS: tuple[str, ...] = (
    "table",
    "title",
    "row",
    "source",
    "column",
    "text",
    "value",
    "ci_low",
    "ci_high",
    "std",
    "bold",
)


def _csv_number(value: float | int | None) -> str:
    cleaned = _clean(value)
    return "" if cleaned is None else repr(float(cleaned))


def _csv(tables: Iterable[Table]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for table in tables:
        for row in table.rows:
            for column, cell in zip(table.columns[1:], row.cells, strict=True):
                writer.writerow(
                    [
                        table.key,
                        table.title,
                        row.label,
                        row.source,
                        column,
                        cell.text,
                        _csv_number(cell.value),
                        _csv_number(cell.ci_low),
                        _csv_number(cell.ci_high),
                        _csv_number(cell.std),
                        "true" if cell.bold else "false",
                    ]
                )
    return buffer.getvalue()


def table_to_dict(table: Table) -> dict[str, Any]:
    """A table as plain JSON-safe data (NaN becomes null)."""
    return {
        "key": table.key,
        "title": table.title,
        "columns": list(table.columns),
        "footnote": table.footnote,
        "rows": [
            {
                "label": row.label,
                "source": row.source,
                "cells": [
                    {
                        "text": cell.text,
                        "value": _clean(cell.value),
                        "ci_low": _clean(cell.ci_low),
                        "ci_high": _clean(cell.ci_high),
                        "std": _clean(cell.std),
                        "bold": cell.bold,
                    }
                    for cell in row.cells
                ],
            }
            for row in table.rows
        ],
    }


def _json(tables: Iterable[Table]) -> str:
    data = [table_to_dict(table) for table in tables]
    return json.dumps(data, indent=2, ensure_ascii=False, allow_nan=False) + "\n"


def render(tables: Sequence[Table], fmt: Format, width: int = 200) -> str:
    """The tables as one string in ``fmt`` (rich: plain text of the rich tables, ``width`` wide)."""
    if fmt == "rich":
        buffer = io.StringIO()
        console = Console(file=buffer, width=width, color_system=None, force_terminal=False)
        render_rich(tables, console)
        return buffer.getvalue()
    if fmt == "markdown":
        return _markdown(tables)
    if fmt == "latex":
        return _latex(tables)
    if fmt == "csv":
        return _csv(tables)
    if fmt == "json":
        return _json(tables)
    raise UserError(f"unknown report format '{fmt}': use one of {', '.join(FORMATS)}.")
