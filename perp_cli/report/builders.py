"""The paper's tables built from our aggregates: one builder per table, and the paper's rows.

``build_tables`` turns the output of ``tables.summarize`` and ``tables.paired_comparisons``
into the table model of ``model``: Table I (and the δ = 1 table), emissions, collisions, the
per-trait view, kept rollouts and seeds, then the paired differences. It decides every cell's
text and which are bold; ``formats`` only writes them out. The paper's own numbers (``paper``)
are only ever added as rows labelled "(paper)" (``_paper_row``), never mixed into ours.

Over 400 lines on purpose: six builders of 30 to 75 lines, one per kind of table (Table I and
the δ = 1 table share one), that share the decimals, the few-kept rule and the CI labels defined
at the top; split, those shared rules would sit in a module of their own and no builder would
read more easily.

Nothing here renders, simulates or reads the artifact store.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, TypeVar

import pandas as pd

from perp_cli.names import UNLEARNED_POLICIES
from perp_cli.report import paper
from perp_cli.report.model import (
    MISSING,
    Cell,
    Row,
    Table,
    _clean,
    _finite,
    _number,
    _with_ci,
    _with_std,
)
from perp_cli.report.tables import (
    COMPARISONS,
    HIGHER_IS_BETTER,
    MIN_PAIRS_FOR_VERDICT,
    Comparison,
    best_per_column,
    display_name,
    policy_rank,
)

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


# --------------------------------------------------------------------------- labels and notes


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


_Reference = TypeVar("_Reference")


def _paper_row(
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


def _paper_speed(ref: paper.SpeedStd) -> list[Cell]:
    return [
        Cell(_number(ref.avg_speed, SPEED_DECIMALS), ref.avg_speed),
        Cell(_number(ref.avg_std, SPEED_DECIMALS), ref.avg_std),
    ]


def _paper_co2(ref: paper.MeanStd) -> list[Cell]:
    # the paper gives emissions at its ×10⁸ scale only: no grams
    text = _with_std(ref.mean, ref.std, EMISSIONS_E8_DECIMALS)
    return [Cell(MISSING), Cell(text, ref.mean, std=ref.std)]


def _paper_count(ref: int) -> list[Cell]:
    return [Cell(str(ref), ref)]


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
        if compare_paper and (row := _paper_row(policy, deltas, paper.speed, _paper_speed)):
            rows.append(row)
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
        if compare_paper and (row := _paper_row(policy, deltas, paper.emissions, _paper_co2)):
            rows.append(row)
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
        if compare_paper and (row := _paper_row(policy, deltas, paper.collisions, _paper_count)):
            rows.append(row)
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
