"""The report's paired-difference tables: one per ``tables.Comparison``, a row per (policy,
baseline, δ) with the mean difference, its CI and the verdict.

A metric's label, scale and decimals come from its declaration (``names.
ROLLOUT_METRICS``). With the paper compared, the speed tables add the difference of the
paper's two means (``paper.speed_difference``), labelled as the paper's. Nothing here renders,
simulates or reads the artifact store.
"""

from __future__ import annotations

import pandas as pd

from perp_cli.names import ROLLOUT_METRICS, Metric
from perp_cli.report import paper
from perp_cli.report.common import PAPER_SUFFIX, ci_label, confidence_label, delta_label
from perp_cli.report.model import MISSING, Cell, Row, Table, ci_text, json_number, number_text
from perp_cli.report.tables import MIN_PAIRS_FOR_VERDICT, Comparison, display_name


def _title(comparison: Comparison, metric_label: str) -> str:
    baselines = [display_name(b) for b in comparison.baselines]
    policies = list(dict.fromkeys(display_name(p) for p, _ in comparison.pairs))
    if len(baselines) == 1:
        return f"Paired difference to {baselines[0]}: {metric_label}"
    who = policies[0] if len(policies) == 1 else "each policy"
    return f"Paired difference of {who} to {' and '.join(baselines)}: {metric_label}"


def _select(comparison: Comparison, diffs: pd.DataFrame) -> pd.DataFrame:
    """The rows of ``diffs`` the comparison holds: its metric, its (policy, baseline) pairs."""
    pairs = set(comparison.pairs)
    wanted = [
        (str(policy), str(baseline)) in pairs
        for policy, baseline in zip(diffs["policy"], diffs["baseline"], strict=True)
    ]
    is_metric = (diffs["metric"] == comparison.metric).to_numpy()
    return diffs.loc[is_metric & pd.Series(wanted).to_numpy()]


def _paper_gap(record: dict, metric: Metric) -> Cell:
    """The paper's difference of means for the record's pair and δ, where it has both."""
    policy, baseline = str(record["policy"]), str(record["baseline"])
    gap = paper.speed_difference(policy, baseline, int(record["delta"]), metric.key)
    if gap is None:
        return Cell(MISSING)
    return Cell(number_text(gap, metric.decimals, signed=True), round(gap, 6))


def paired_table(
    comparison: Comparison, diffs: pd.DataFrame, compare_paper: bool, step_length: float
) -> Table | None:
    """The comparison's table from ``diffs`` (``tables.paired_comparisons``); None where
    ``diffs`` has no row for it."""
    metric = ROLLOUT_METRICS[comparison.metric]
    frame = _select(comparison, diffs)
    if frame.empty:
        return None
    order = {pair: index for index, pair in enumerate(comparison.pairs)}
    records = sorted(
        frame.to_dict("records"),
        key=lambda r: (order[(r["policy"], r["baseline"])], r["delta"]),
    )
    with_paper = compare_paper and metric.key in paper.TABLE_I_FIELDS
    conf = confidence_label(frame)
    columns = ["Policy", "δ", "pairs", f"Δ {metric.label} [{conf} CI]", "verdict"]
    if with_paper:
        columns.append(f"Δ{PAPER_SUFFIX}")
    rows: list[Row] = []
    for record in records:
        mean, low, high = (record[s] / metric.scale for s in ("mean_diff", "ci_low", "ci_high"))
        delta, better = int(record["delta"]), record["verdict"] == "better"
        cells = [
            Cell(delta_label(delta, step_length), delta),
            Cell(str(int(record["n_pairs"])), int(record["n_pairs"])),
            Cell(
                ci_text(mean, low, high, metric.decimals, signed=True),
                json_number(mean),
                json_number(low),
                json_number(high),
                bold=better,
            ),
            Cell(str(record["verdict"]), bold=better),
        ]
        if with_paper:
            cells.append(_paper_gap(record, metric))
        label = f"{display_name(record['policy'])} − {display_name(str(record['baseline']))}"
        rows.append(Row(label, tuple(cells)))
    side = "(higher is better)" if metric.higher_is_better else "(lower is better)"
    footnote = (
        "Paired difference (policy − baseline) over the rollouts with the same episode seed "
        f"where neither collided, with the CI of the mean difference in brackets "
        f"({ci_label(frame)}). The verdict says whether the CI excludes 0 {side}; with fewer "
        f'than {MIN_PAIRS_FOR_VERDICT} pairs there is none ("too few pairs (n)"): so few pairs '
        "give a CI that moves with the resample count."
    )
    if with_paper:
        footnote += (
            " Δ (paper): the difference of the paper's two means (the paper gives no pairs or CIs)."
        )
    title = _title(comparison, metric.label)
    return Table(comparison.key, title, tuple(columns), tuple(rows), footnote)
