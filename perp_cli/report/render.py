"""The paper's tables built from our aggregates, and their renderers.

``build_tables`` turns the output of ``tables.summarize`` and ``tables.paired_comparisons``
into a neutral table model (``Table`` → ``Row`` → ``Cell``: text as printed, the raw numbers
behind it, a bold flag). ``render`` writes that model as rich text, markdown, LaTeX (booktabs),
CSV (one long table for all tables) or JSON; ``latex_document`` wraps the LaTeX in a document
that pdflatex compiles as it is. The paper's own numbers (``paper``) are only ever added as
rows labelled "(paper)", never mixed into ours.

Nothing here simulates or reads the artifact store.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import re
import unicodedata
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import pandas as pd
from rich.console import Console
from rich.table import Table as RichTable
from rich.text import Text

from perp_cli.errors import UserError
from perp_cli.names import FORMATS, UNLEARNED_POLICIES
from perp_cli.report import paper
from perp_cli.report.tables import (
    COMPARISONS,
    HIGHER_IS_BETTER,
    MIN_PAIRS_FOR_VERDICT,
    Comparison,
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

QUICK_SCALE_BANNER = "QUICK SCALE — a smoke test of the pipeline, not results"
"""What every format of a report made from quick-scale evals starts with (``quick_scale``)."""

# The quick preset evaluates 5 rollouts of 600 steps (experiments/quick.toml); the paper 100 of
# 4000. Below these an eval is a smoke test whatever else its config says.
QUICK_MAX_ROLLOUTS = 19
"""Fewer than 20 rollouts per policy (4 per driver trait) is a smoke test: the by-trait cells
rest on one or two drivers, and a CI over so few is wider than the gaps the paper reports."""
QUICK_MAX_HORIZON = 999
"""Under 1000 steps (100 s, a quarter of the paper's 400 s) the ego meets only a few
stop-and-go waves: its speed std and the emissions are too short a sample."""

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


def delta_label(delta: int, step_length: float = 0.1) -> str:
    """The paper's column head for a hold length: "δ=20 (2 s)"."""
    return f"δ={delta} ({delta * step_length:g} s)"


def _confidence_label(frame: pd.DataFrame) -> str:
    if "confidence" in frame.columns and len(frame):
        return f"{float(frame['confidence'].iloc[0]) * 100:g}%"
    return "95%"


def _ci_label(frame: pd.DataFrame) -> str:
    """ "95% bootstrap CI, 2000 resamples": the resample count is what a verdict near the edge
    moves with, so every table with a CI says it."""
    text = f"{_confidence_label(frame)} bootstrap CI"
    if "resamples" in frame.columns and len(frame):
        counts = sorted({int(n) for n in frame["resamples"] if _finite(n)})
        if counts:
            text += f", {'/'.join(str(n) for n in counts)} resamples"
    return text


def _baselines_note(policies: Sequence[str]) -> str:
    names = [display_name(p) for p in policies if p in UNLEARNED_POLICIES]
    if not names:
        return "(OSL is not a candidate, as in the paper)"
    return f"(the baselines {', '.join(names)} are not candidates; the paper never bolds OSL)"


def quick_scale(eval_configs: Iterable[Mapping[str, Any]]) -> str | None:
    """Why evals with these configs are a smoke test rather than results, or None.

    Read from each eval's own ``eval`` section (what its rollouts were run with), not from the
    config the report runs under: one quick eval among paper-scale ones is enough. Thresholds
    rather than "differs from the paper": the variants (another seed, safety mode, reward)
    differ from the paper on purpose and are results; what makes a smoke test is too few
    rollouts or too short a horizon. A config without those keys (an older eval) is not
    judged quick.
    """
    for config in eval_configs:
        section = config.get("eval") or {}
        rollouts, horizon = section.get("rollouts"), section.get("horizon")
        if isinstance(rollouts, int) and rollouts <= QUICK_MAX_ROLLOUTS:
            return f"{rollouts} rollouts per policy at δ = {config.get('delta')}"
        if isinstance(horizon, int) and horizon <= QUICK_MAX_HORIZON:
            return f"a horizon of {horizon} steps at δ = {config.get('delta')}"
    return None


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
    header: list[tuple[str, str]] = []
    for delta in deltas:
        label = delta_label(delta, step_length)
        columns += [f"Avg. speed (m/s) ↑ {label}", f"Avg. std ↓ {label}"]
        header += [(label, "Avg. speed (m/s) ↑"), (label, "Avg. std ↓")]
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
    footnote = (
        "Mean over the rollouts without a collision, with the CI of the mean in brackets "
        f"({_ci_label(summary)}). Avg. speed: mean speed of all vehicles; Avg. std: std over "
        "time of the ego's speed, averaged over rollouts. Optimal: the ring's uniform-flow "
        "speed (no std). "
        f"Bold: the best learned policy per column {_baselines_note(policies)}."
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
    return Table(key, title, tuple(columns), tuple(rows), footnote, tuple(header))


def _emissions_table(
    deltas: Sequence[int],
    policies: Sequence[str],
    lookup: dict[tuple[str, int], dict[str, Any]],
    summary: pd.DataFrame,
    compare_paper: bool,
    step_length: float,
) -> Table:
    columns = ["Policy"]
    header: list[tuple[str, str]] = []
    for delta in deltas:
        label = delta_label(delta, step_length)
        columns += [f"CO2 (g) {label}", f"CO2 (×10⁸) {label}"]
        header += [(label, "CO2 (g)"), (label, "CO2 (×10⁸)")]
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
        f"Bold: the lowest learned policy per δ {_baselines_note(policies)}."
    )
    if compare_paper:
        footnote += " Rows marked (paper) are the paper's numbers (×10⁸ only), not ours."
    return Table("emissions", "Emissions", tuple(columns), tuple(rows), footnote, tuple(header))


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
    footnote = (
        "Number of rollouts with a collision. Bold: the fewest among the learned policies "
        f"{_baselines_note(policies)}."
    )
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
    header: list[tuple[str, str]] = []
    for delta in deltas:
        label = delta_label(delta, step_length)
        columns += [f"kept {label}", f"seeds {label}"]
        header += [(label, "kept"), (label, "seeds")]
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
    title = "Rollouts kept and episode seeds"
    return Table("rollouts", title, tuple(columns), tuple(rows), footnote, tuple(header))


def _comparison_title(comparison: Comparison, metric_label: str) -> str:
    baselines = [display_name(b) for b in comparison.baselines]
    policies = list(dict.fromkeys(display_name(p) for p, _ in comparison.pairs))
    if len(baselines) == 1:
        return f"Paired difference to {baselines[0]}: {metric_label}"
    who = policies[0] if len(policies) == 1 else "each policy"
    return f"Paired difference of {who} to {' and '.join(baselines)}: {metric_label}"


def _paired_table(
    comparison: Comparison,
    diffs: pd.DataFrame,
    compare_paper: bool,
    step_length: float,
) -> Table | None:
    metric = comparison.metric
    pairs = set(comparison.pairs)
    wanted = [
        (str(policy), str(baseline)) in pairs
        for policy, baseline in zip(diffs["policy"], diffs["baseline"], strict=True)
    ]
    frame = diffs.loc[(diffs["metric"] == metric).to_numpy() & pd.Series(wanted).to_numpy()]
    if frame.empty:
        return None
    ci = _ci_label(frame)
    divisor, decimals = _DIFF_FORMAT[metric]
    with_paper = compare_paper and metric in ("avg_speed", "speed_std")
    conf = _confidence_label(frame)
    columns = ["Policy", "δ", "pairs", f"Δ {METRIC_LABELS[metric]} [{conf} CI]", "verdict"]
    if with_paper:
        columns.append(f"Δ{PAPER_SUFFIX}")
    order = {pair: index for index, pair in enumerate(comparison.pairs)}
    ordered = sorted(
        frame.to_dict("records"),
        key=lambda r: (order[(r["policy"], r["baseline"])], r["delta"]),
    )
    rows: list[Row] = []
    for record in ordered:
        baseline = str(record["baseline"])
        mean, low, high = (record[s] / divisor for s in ("mean_diff", "ci_low", "ci_high"))
        delta = int(record["delta"])
        better = record["verdict"] == "better"
        cells = [
            Cell(delta_label(delta, step_length), delta),
            Cell(str(int(record["n_pairs"])), int(record["n_pairs"])),
            Cell(
                _with_ci(mean, low, high, decimals, signed=True),
                _clean(mean),
                _clean(low),
                _clean(high),
                bold=better,
            ),
            Cell(str(record["verdict"]), bold=better),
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
    side = "(higher is better)" if HIGHER_IS_BETTER[metric] else "(lower is better)"
    footnote = (
        "Paired difference (policy − baseline) over the rollouts with the same episode seed "
        f"where neither collided, with the CI of the mean difference in brackets ({ci}). The "
        f"verdict says whether the CI excludes 0 {side}; with fewer than "
        f'{MIN_PAIRS_FOR_VERDICT} pairs there is none ("too few pairs (n)"): so few pairs give '
        "a CI that moves with the resample count."
    )
    if with_paper:
        footnote += (
            " Δ (paper): the difference of the paper's two means (the paper gives no pairs or CIs)."
        )
    title = _comparison_title(comparison, METRIC_LABELS[metric])
    return Table(comparison.key, title, tuple(columns), tuple(rows), footnote)


def build_tables(
    summary: pd.DataFrame,
    diffs: pd.DataFrame | None,
    optimal_speed: float | None,
    compare_paper: bool = False,
    *,
    step_length: float = 0.1,
    traits: pd.DataFrame | None = None,
    sources: Sequence[str] = (),
    banner: str | None = None,
    comparisons: Sequence[Comparison] = COMPARISONS,
) -> list[Table]:
    """The report's tables for the policies and δs present in ``summary``.

    Table I (every δ except 1: the paper's 10, 20, 50, 100 and any other evaluated), the δ = 1
    table (when δ = 1 was evaluated), emissions, collisions, kept rollouts and seeds, then one
    paired-difference table per entry of ``comparisons`` that ``diffs`` (the output of
    ``tables.paired_comparisons`` or of several ``paired_differences``) has rows for: the
    residuals − PCP (speed and std), the learned policies − OSL and − no advice, PeRP − V-RP
    and − TA-RP. Every policy evaluated gets a row in the first tables, the baselines (no
    advice, OSL, FollowerStopper, PI-Sat) included; only learned policies are bold. With
    ``compare_paper`` each of our rows is followed by the paper's, labelled "(paper)".
    ``optimal_speed`` is our equilibrium speed v_eq (the Optimal row; None leaves it out).
    ``traits`` (the output of ``tables.by_trait``) adds the per-trait table after collisions.
    ``sources`` (the eval ids) are named in every table's footnote, so a table copied out of
    the report still says where its numbers come from; ``banner`` (``QUICK_SCALE_BANNER``)
    is what every rendering starts with.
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
        for comparison in comparisons:
            table = _paired_table(comparison, diffs, compare_paper, step_length)
            if table is not None:
                tables.append(table)
    if sources:
        named = f"From {', '.join(sources)}."
        tables = [
            dataclasses.replace(t, footnote=f"{t.footnote} {named}" if t.footnote else named)
            for t in tables
        ]
    if banner:
        tables = [dataclasses.replace(t, banner=banner) for t in tables]
    return tables


# --------------------------------------------------------------------------- renderers


def _banner(tables: Sequence[Table]) -> str:
    return next((table.banner for table in tables if table.banner), "")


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
    tables = list(tables)
    banner = _banner(tables)
    if banner:
        console.print(Text(banner, style="bold"))
        console.print()
    for table in tables:
        console.print(_rich_table(table))
        console.print()


def _markdown_escape(text: str) -> str:
    return text.replace("|", "\\|")


def _markdown(tables: Sequence[Table]) -> str:
    parts: list[str] = []
    banner = _banner(tables)
    if banner:
        parts.append(f"**{_markdown_escape(banner)}**")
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


# --------------------------------------------------------------------------- LaTeX

# pdflatex reads UTF-8 but has a glyph for few characters beyond ASCII (it stops at "Unicode
# character Σ (U+03A3) not set up for use with LaTeX"), so every character the report can
# print leaves as ASCII LaTeX: text commands, or math set in $...$ (consecutive math merged,
# so "×10⁸" is one "$\times 10^{8}$" and never the "$$" of display math).
_LATEX_TEXT: dict[str, str] = {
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
    "–": "--",
    "—": "---",
    "…": r"\ldots{}",
    "‘": "`",
    "’": "'",
    "“": "``",
    "”": "''",
    "§": r"\S{}",
    "°": r"\ensuremath{^\circ}",
    "\u00a0": "~",
}
_LATEX_MATH: dict[str, str] = {
    "δ": r"\delta",
    "Δ": r"\Delta",
    "Σ": r"\Sigma",
    "σ": r"\sigma",
    "μ": r"\mu",
    "β": r"\beta",
    "γ": r"\gamma",
    "α": r"\alpha",
    "±": r"\pm",
    "×": r"\times",
    "·": r"\cdot",
    "−": "-",
    "≤": r"\leq",
    "≥": r"\geq",
    "≈": r"\approx",
    "→": r"\rightarrow",
    "↑": r"\uparrow",
    "↓": r"\downarrow",
    # In OT1 (pdflatex's default font encoding) these three print other glyphs in text.
    "<": "<",
    ">": ">",
    "|": "|",
}
_SUPERSCRIPTS: dict[str, str] = dict(zip("⁰¹²³⁴⁵⁶⁷⁸⁹⁻⁺", "0123456789-+", strict=True))
_SUBSCRIPTS: dict[str, str] = dict(zip("₀₁₂₃₄₅₆₇₈₉", "0123456789", strict=True))


def _latex_fallback(char: str) -> str:
    """A character perp does not expect: its ASCII decomposition (é → e), else "?"."""
    ascii_part = unicodedata.normalize("NFKD", char).encode("ascii", "ignore").decode()
    return "".join(_LATEX_TEXT.get(c, c) for c in ascii_part) or "?"


def latex_escape(text: str) -> str:
    """Text made safe for LaTeX, in ASCII: specials escaped, δ Δ Σ ± − × ⁸ … as math/commands."""
    pieces: list[tuple[bool, str]] = []  # (is math, LaTeX)

    def add(is_math: bool, latex: str) -> None:
        if pieces and pieces[-1][0] == is_math:
            previous = pieces[-1][1]
            # a control word followed by a letter or digit needs a space between
            word_end = is_math and re.search(r"\\[A-Za-z]+$", previous) is not None
            joiner = " " if word_end and latex[:1].isalnum() else ""
            pieces[-1] = (is_math, previous + joiner + latex)
        else:
            pieces.append((is_math, latex))

    index = 0
    while index < len(text):
        char = text[index]
        scripts = next((m for m in (_SUPERSCRIPTS, _SUBSCRIPTS) if char in m), None)
        if scripts is not None:
            end = index
            while end < len(text) and text[end] in scripts:
                end += 1
            run = "".join(scripts[c] for c in text[index:end])
            # the digits just before (the "10" of "10⁸") belong to the math
            base = ""
            if pieces and not pieces[-1][0]:
                match = re.search(r"\d+$", pieces[-1][1])
                if match:
                    base = match.group()
                    rest = pieces[-1][1][: match.start()]
                    pieces[-1] = (False, rest)
                    if not rest:
                        pieces.pop()
            add(True, f"{base}{'^' if scripts is _SUPERSCRIPTS else '_'}{{{run}}}")
            index = end
            continue
        if char in _LATEX_MATH:
            add(True, _LATEX_MATH[char])
        elif char in _LATEX_TEXT:
            add(False, _LATEX_TEXT[char])
        elif char.isascii():
            add(False, char)
        else:
            add(False, _latex_fallback(char))
        index += 1
    return "".join(f"${latex}$" if is_math else latex for is_math, latex in pieces)


_ROMAN_TITLE = re.compile(r"^Table ([IVXLC]+): (.+)$")


def _latex_caption(title: str) -> str:
    """LaTeX numbers its own tables ("Table 1: ..."), so "Table I: ..." becomes "... (the
    paper's Table I)"."""
    match = _ROMAN_TITLE.match(title)
    if match:
        roman, rest = match.groups()
        title = f"{rest[:1].upper()}{rest[1:]} (the paper's Table {roman})"
    return latex_escape(title)


LATEX_SPLIT_GROUPS = 3
"""A table with column groups (δs) and several quantities per group is set as one tabular per
quantity from this many groups on: Table I at four δs with CIs is ~780 pt wide in one tabular,
each of its two halves fits a page."""

# Shrink a tabular to the line width when (only when) it is wider: a narrow table keeps its
# size. \providecommand: the fragment may be \input more than once.
_LATEX_FIT = (
    r"\providecommand{\perpfit}[1]{\setbox0=\hbox{#1}"
    r"\ifdim\wd0>\linewidth\resizebox{\linewidth}{!}{\box0}\else\box0\fi}"
)


def _latex_cell(cell: Cell) -> str:
    text = latex_escape(cell.text)
    return rf"\textbf{{{text}}}" if cell.bold and cell.text != MISSING else text


def _latex_row(row: Row, columns: Sequence[int]) -> str:
    label = latex_escape(row.label)
    cells = [rf"\textit{{{label}}}" if row.source == "paper" else label]
    cells += [_latex_cell(row.cells[index]) for index in columns]
    return " & ".join(cells) + r" \\"


def _runs(labels: Sequence[str]) -> list[tuple[str, int, int]]:
    """(label, first, last) of each run of equal consecutive labels (1-based tabular columns
    after the row-label column)."""
    runs: list[tuple[str, int, int]] = []
    for offset, label in enumerate(labels):
        column = offset + 2
        if runs and runs[-1][0] == label:
            runs[-1] = (label, runs[-1][1], column)
        else:
            runs.append((label, column, column))
    return runs


def _latex_tabular(table: Table, columns: Sequence[int]) -> list[str]:
    """One booktabs tabular of ``table``'s data columns ``columns`` (indices into cells)."""
    lines = [r"\perpfit{%", rf"\begin{{tabular}}{{l{'c' * len(columns)}}}", r"\toprule"]
    if table.header:
        groups = [table.header[index][0] for index in columns]
        labels = [table.header[index][1] for index in columns]
        if len(set(labels)) == 1:
            top, bottom = _runs(labels), groups
        else:
            top, bottom = _runs(groups), labels
        spans = [rf"\multicolumn{{{b - a + 1}}}{{c}}{{{latex_escape(t)}}}" for t, a, b in top]
        lines.append(" & " + " & ".join(spans) + r" \\")
        lines.append("".join(rf"\cmidrule(lr){{{a}-{b}}}" for _, a, b in top))
        heads = [table.columns[0], *bottom]
    else:
        heads = [table.columns[0], *(table.columns[index + 1] for index in columns)]
    lines += [" & ".join(latex_escape(head) for head in heads) + r" \\", r"\midrule"]
    lines += [_latex_row(row, columns) for row in table.rows]
    lines += [r"\bottomrule", r"\end{tabular}}"]
    return lines


def _latex_parts(table: Table) -> list[list[int]]:
    """The data columns of each tabular the table is set as (see ``LATEX_SPLIT_GROUPS``)."""
    count = len(table.columns) - 1
    if not table.header:
        return [list(range(count))]
    groups = list(dict.fromkeys(group for group, _ in table.header))
    labels = list(dict.fromkeys(label for _, label in table.header))
    if len(labels) < 2 or len(groups) < LATEX_SPLIT_GROUPS:
        return [list(range(count))]
    return [[i for i in range(count) if table.header[i][1] == label] for label in labels]


def _latex_table(table: Table) -> str:
    lines = [
        r"\begin{table}[tbp]",
        r"\centering",
        rf"\caption{{{_latex_caption(table.title)}}}",
        rf"\label{{tab:perp-{table.key.replace('_', '-')}}}",
    ]
    if table.banner:
        # floats move away from the document's banner line: each carries its own
        lines.append(rf"{{\footnotesize\textbf{{{latex_escape(table.banner)}}}\par\smallskip}}")
    lines += [r"\small", r"\setlength{\tabcolsep}{4pt}"]
    for index, columns in enumerate(_latex_parts(table)):
        if index:
            lines.append(r"\par\medskip")
        lines += _latex_tabular(table, columns)
    if table.footnote:
        lines.append(
            rf"\par\smallskip{{\raggedright\footnotesize {latex_escape(table.footnote)}\par}}"
        )
    lines.append(r"\end{table}")
    return "\n".join(lines)


def _latex_comment(text: str) -> str:
    return "% " + "".join(
        char if char.isascii() else _LATEX_TEXT.get(char, _latex_fallback(char)) for char in text
    )


def _latex(tables: Sequence[Table]) -> str:
    parts: list[str] = [
        "% perp report tables; needs \\usepackage{booktabs} and \\usepackage{graphicx}",
    ]
    banner = _banner(tables)
    if banner:
        parts[0] += "\n" + _latex_comment(banner)
    parts[0] += "\n" + _LATEX_FIT
    if banner:
        parts.append(rf"\noindent\textbf{{{latex_escape(banner)}}}\par")
    parts += [_latex_table(table) for table in tables]
    return "\n\n".join(parts) + "\n"


LATEX_PREAMBLE = r"""\documentclass{article}
\usepackage[margin=2cm]{geometry}
\usepackage{booktabs}
\usepackage{graphicx}
"""
"""What ``latex_document`` needs: article, booktabs, graphicx (\resizebox) and geometry, all in
TeX Live's texlive-latex-base and texlive-latex-recommended."""


def latex_document(tables: Iterable[Table]) -> str:
    """A complete LaTeX document of the tables that ``pdflatex`` compiles as it is."""
    body = _latex(list(tables))
    return LATEX_PREAMBLE + "\\begin{document}\n\n" + body + "\n\\end{document}\n"


# --------------------------------------------------------------------------- CSV, JSON

CSV_COLUMNS: tuple[str, ...] = (
    "banner",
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


def _csv(tables: Sequence[Table]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for table in tables:
        for row in table.rows:
            for column, cell in zip(table.columns[1:], row.cells, strict=True):
                writer.writerow(
                    [
                        table.banner,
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
        if table.footnote:
            # One row per table (source "note") keeps the footnote, and with it the eval ids
            # the table came from, beside the numbers it explains.
            note = [table.banner, table.key, table.title, "", "note", "footnote"]
            writer.writerow([*note, table.footnote, "", "", "", "", "false"])
    return buffer.getvalue()


def table_to_dict(table: Table) -> dict[str, Any]:
    """A table as plain JSON-safe data (NaN becomes null; no banner is null)."""
    return {
        "banner": table.banner or None,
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


def _json(tables: Sequence[Table]) -> str:
    data = [table_to_dict(table) for table in tables]
    return json.dumps(data, indent=2, ensure_ascii=False, allow_nan=False) + "\n"


def render(tables: Iterable[Table], fmt: Format, width: int = 200) -> str:
    """The tables as one string in ``fmt`` (rich: plain text of the rich tables, ``width`` wide).

    A table's ``banner`` (the quick-scale warning) opens every format: a bold first line in
    rich and markdown, a comment and a bold line in LaTeX, a field in CSV and JSON.
    """
    tables = list(tables)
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
