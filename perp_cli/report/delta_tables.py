"""The report's tables with a column group per hold length: Table I (and the δ = 1 table),
emissions, collisions and kept rollouts; the per-trait table; and, on several lanes, the
lane changes.

Each builder decides every cell's text and which are bold; a metric's decimals, scale and
label come from its declaration (``names.ROLLOUT_METRICS``). The paper's own numbers
(``paper``) are only ever added as rows labelled "(paper)", never mixed into ours. Nothing here
renders, simulates or reads the artifact store.
"""

from __future__ import annotations

from collections.abc import Sequence

import pandas as pd

from perp_cli.names import LANE_CHANGES, ROLLOUT_METRICS, Metric
from perp_cli.report import paper
from perp_cli.report.common import (
    FEW_KEPT,
    PAPER_SUFFIX,
    Grid,
    Stats,
    baselines_note,
    best_decimals,
    ci_label,
    delta_columns,
    delta_label,
    policy_rows,
)
from perp_cli.report.intervals import bootstrap_mean_ci, cell_rng
from perp_cli.report.model import (
    MISSING,
    Cell,
    Row,
    Table,
    ci_text,
    is_finite,
    json_number,
    number_text,
    std_text,
)
from perp_cli.report.tables import best_per_column, display_name, policy_rank

SPEED = ROLLOUT_METRICS["avg_speed"]
SPEED_STD = ROLLOUT_METRICS["speed_std"]
CO2_G = ROLLOUT_METRICS["co2_g"]
CO2_PAPER = ROLLOUT_METRICS["co2_paper"]

# Table I's heads as the paper prints them (no unit on the std), with the metric's direction.
_TABLE_I_HEADS: dict[str, str] = {"avg_speed": "Avg. speed (m/s)", "speed_std": "Avg. std"}


def _table_i_head(metric: Metric) -> str:
    return f"{_TABLE_I_HEADS[metric.key]} {'↑' if metric.higher_is_better else '↓'}"


def _ci_cell(stats: Stats, metric: Metric, marker: str, bold: bool) -> Cell:
    """A mean with its CI in brackets; bold only where the mean is a number."""
    mean, low, high = (stats[f"{metric.key}_{s}"] for s in ("mean", "ci_low", "ci_high"))
    return Cell(
        ci_text(mean, low, high, metric.decimals) + marker,
        json_number(mean),
        json_number(low),
        json_number(high),
        json_number(stats[f"{metric.key}_std"]),
        bold=bold and is_finite(mean),
    )


def _std_cell(stats: Stats, metric: Metric, bold: bool) -> Cell:
    """A mean ± std at the metric's printed scale; bold only where the mean is a number."""
    mean, std, low, high = (
        stats[f"{metric.key}_{s}"] / metric.scale for s in ("mean", "std", "ci_low", "ci_high")
    )
    text = std_text(mean, std, metric.decimals)
    cell_numbers = (json_number(mean), json_number(low), json_number(high), json_number(std))
    return Cell(text, *cell_numbers, bold and is_finite(mean))


def _paper_speed(ref: paper.SpeedStd) -> list[Cell]:
    return [
        Cell(number_text(ref.avg_speed, SPEED.decimals), ref.avg_speed),
        Cell(number_text(ref.avg_std, SPEED_STD.decimals), ref.avg_std),
    ]


def _paper_co2(ref: paper.MeanStd) -> list[Cell]:
    # the paper gives emissions at its ×10⁸ scale only: no grams
    text = std_text(ref.mean, ref.std, CO2_PAPER.decimals)
    return [Cell(MISSING), Cell(text, ref.mean, std=ref.std)]


def _paper_count(ref: int) -> list[Cell]:
    return [Cell(str(ref), ref)]


def _optimal_rows(grid: Grid, deltas: Sequence[int], optimal_speed: float | None) -> list[Row]:
    """Table I's Optimal rows (ours, v_eq, and the paper's): a speed and no std at every δ."""
    rows: list[Row] = []
    if optimal_speed is not None:
        cells = [Cell(number_text(optimal_speed, SPEED.decimals), json_number(optimal_speed))]
        rows.append(Row("Optimal", tuple((*cells, Cell(MISSING)) * len(deltas))))
    if grid.compare_paper:
        cells = [Cell(number_text(paper.OPTIMAL_SPEED, SPEED.decimals), paper.OPTIMAL_SPEED)]
        label = "Optimal" + PAPER_SUFFIX
        rows.append(Row(label, tuple((*cells, Cell(MISSING)) * len(deltas)), "paper"))
    return rows


def _few_kept(grid: Grid, deltas: Sequence[int]) -> bool:
    """Whether any evaluated (policy, δ) at ``deltas`` kept some rollouts but fewer than
    ``FEW_KEPT``: its cells carry "(n=k)" and the footnote says why."""
    kept = [stats["n_kept"] for (_, delta), stats in grid.lookup.items() if delta in deltas]
    return any(0 < int(n) < FEW_KEPT for n in kept)


def speed_table(
    grid: Grid, key: str, title: str, deltas: Sequence[int], optimal_speed: float | None
) -> Table:
    """Table I over ``deltas`` (or the δ = 1 table): each policy's average speed and ego speed
    std, mean and CI; bold the best learned policy among those with enough kept rollouts."""
    metrics = (SPEED, SPEED_STD)
    columns, header = delta_columns(deltas, [_table_i_head(m) for m in metrics], grid.step_length)
    rankable = grid.summary.loc[grid.summary["n_kept"] >= FEW_KEPT]
    best = {
        m.key: best_per_column(rankable, f"{m.key}_mean", decimals=best_decimals(m))
        for m in metrics
    }

    def cells(policy: str, delta: int, stats: Stats) -> list[Cell]:
        kept = int(stats["n_kept"])
        marker = f" (n={kept})" if 0 < kept < FEW_KEPT else ""
        return [
            _ci_cell(stats, m, marker, policy in best[m.key].get(delta, frozenset()))
            for m in metrics
        ]

    rows = _optimal_rows(grid, deltas, optimal_speed)
    rows += policy_rows(grid, deltas, len(metrics), cells, paper.speed, _paper_speed)
    footnote = (
        "Mean over the rollouts without a collision, with the CI of the mean in brackets "
        f"({ci_label(grid.summary)}). Avg. speed: mean speed of all vehicles; Avg. std: std "
        "over time of the ego's speed, averaged over rollouts. Optimal: the ring's uniform-flow "
        "speed (no std). "
        f"Bold: the best learned policy per column {baselines_note(grid.policies)}."
    )
    if _few_kept(grid, deltas):
        footnote += (
            f" (n=k): only k rollouts were left without a collision, fewer than {FEW_KEPT}; such "
            "a cell is never bold."
        )
    if grid.compare_paper:
        footnote += (
            " Rows marked (paper) are the paper's numbers, not ours; the paper prints Optimal "
            "and OSL once, and they do not depend on δ."
        )
    return Table(key, title, columns, tuple(rows), footnote, header)


def emissions_table(grid: Grid) -> Table:
    """Each policy's CO2 per rollout in grams and at the paper's ×10⁸, mean ± std; bold the
    lowest learned policy at each, compared as printed."""
    metrics = (CO2_G, CO2_PAPER)
    columns, header = delta_columns(grid.deltas, [m.label for m in metrics], grid.step_length)
    best = {
        m.key: best_per_column(grid.summary, f"{m.key}_mean", decimals=best_decimals(m))
        for m in metrics
    }

    def cells(policy: str, delta: int, stats: Stats) -> list[Cell]:
        return [_std_cell(stats, m, policy in best[m.key].get(delta, frozenset())) for m in metrics]

    rows = policy_rows(grid, grid.deltas, len(metrics), cells, paper.emissions, _paper_co2)
    footnote = (
        "Total CO2 per rollout, mean ± std over the rollouts without a collision (std with "
        "ddof=1). g: Σ CO2 over vehicles and steps × step length; ×10⁸: the paper's unit, "
        "Σ CO2 in mg/s over vehicles and steps with no step-length factor, divided by 10⁸. "
        f"Bold: the lowest learned policy per δ {baselines_note(grid.policies)}."
    )
    if grid.compare_paper:
        footnote += " Rows marked (paper) are the paper's numbers (×10⁸ only), not ours."
    return Table("emissions", "Emissions", columns, tuple(rows), footnote, header)


def collisions_table(grid: Grid) -> Table:
    """Each policy's count of colliding rollouts per δ; bold the fewest among the learned."""
    columns = ("Policy", *(delta_label(delta, grid.step_length) for delta in grid.deltas))
    best = best_per_column(grid.summary, "collisions")

    def cells(policy: str, delta: int, stats: Stats) -> list[Cell]:
        count = int(stats["collisions"])
        return [Cell(str(count), count, bold=policy in best.get(delta, frozenset()))]

    rows = policy_rows(grid, grid.deltas, 1, cells, paper.collisions, _paper_count)
    footnote = (
        "Number of rollouts with a collision. Bold: the fewest among the learned policies "
        f"{baselines_note(grid.policies)}."
    )
    if grid.compare_paper:
        footnote += (
            f" Rows marked (paper) are the paper's counts out of {paper.ROLLOUTS} rollouts, "
            "not ours."
        )
    return Table("collisions", "Collisions", columns, tuple(rows), footnote)


def kept_table(grid: Grid) -> Table:
    """Each policy's rollouts kept of those run, and the range of episode seeds, per δ."""
    columns, header = delta_columns(grid.deltas, ("kept", "seeds"), grid.step_length)

    def cells(policy: str, delta: int, stats: Stats) -> list[Cell]:
        kept, total = int(stats["n_kept"]), int(stats["n_rollouts"])
        low, high = int(stats["seed_min"]), int(stats["seed_max"])
        return [Cell(f"{kept}/{total}", kept), Cell(f"{low}–{high}", low)]

    rows = policy_rows(grid, grid.deltas, 2, cells)
    footnote = (
        "Rollouts kept after excluding collisions, of those run, and the range of episode seeds "
        "(the same seeds for every policy at a δ: the comparisons are paired)."
    )
    title = "Rollouts kept and episode seeds"
    return Table("rollouts", title, columns, tuple(rows), footnote, header)


def trait_table(traits: pd.DataFrame, step_length: float) -> Table:
    """Per driver trait (``tables.by_trait``): each (policy, δ)'s kept mean speed, then its
    (collisions/rollouts)."""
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
            text = f"{number_text(speed, SPEED.decimals)} {counts}"
            cells.append(Cell(text, json_number(speed)))
        rows.append(Row(display_name(policy), tuple(cells)))
    footnote = (
        "Per driver trait (the offset's mean, m/s): the average speed over the rollouts "
        "without a collision, then (collisions/rollouts). The pooled tables average over "
        "whichever drivers did not collide, so where collisions cluster in some traits this "
        "is the like-for-like view."
    )
    title = "By driver trait: average speed (m/s) and collisions"
    return Table("by_trait", title, tuple(columns), tuple(rows), footnote)


def lane_change_table(
    rollouts: pd.DataFrame, step_length: float, resamples: int, seed: int = 0
) -> Table | None:
    """On a ring of several lanes (a ``lane_changes`` column): each policy's lane changes
    per vehicle-hour per δ, the mean over its rollouts without a collision with a bootstrap
    CI; None on one lane, whose report keeps every byte."""
    if LANE_CHANGES.key not in rollouts.columns:
        return None
    deltas = sorted({int(d) for d in rollouts["delta"]})
    columns = ("Policy", *(delta_label(delta, step_length) for delta in deltas))
    kept = rollouts.loc[~rollouts["collided"].astype(bool)]
    rows: list[Row] = []
    for policy in sorted(set(rollouts["policy"]), key=policy_rank):
        cells = []
        for delta in deltas:
            values = kept.loc[(kept.policy == policy) & (kept.delta == delta), LANE_CHANGES.key]
            if values.empty:
                cells.append(Cell(MISSING))
                continue
            rng = cell_rng(seed, policy, delta, LANE_CHANGES.key)
            low, high = bootstrap_mean_ci(values.to_numpy(float), 0.95, resamples, rng)
            mean = float(values.mean())
            cells.append(Cell(ci_text(mean, low, high, LANE_CHANGES.decimals), json_number(mean)))
        rows.append(Row(display_name(policy), tuple(cells)))
    footnote = (
        "Lane changes of every vehicle per vehicle-hour, over the rollouts without a "
        "collision, with a 95% bootstrap CI of the mean (scenario.lanes > 1; "
        "scenario.advised_lane_change says whether the advised cars change lanes too)."
    )
    return Table("lane_changes", "Lane changes per vehicle-hour", columns, tuple(rows), footnote)
