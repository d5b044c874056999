"""The tables over training seeds (``seeds``) in the report's table model, so ``perp sweep``
and ``perp study`` print them through the report's formats like every other table.

- ``over_seeds_table``: per (δ, policy) the mean of per-seed means with its t interval, the
  std over seeds, the worst and best seed and the collisions (the last three for the
  average speed only);
- ``paired_table``: policy − PCP paired within each seed's eval, over seeds, with a verdict;
- ``best_of_seeds_table``: the paper's best-of-seeds view, labelled optimistic.

Pure: the numbers come from ``seeds``, the text from here.
"""

from __future__ import annotations

import pandas as pd

from perp_cli.report import seeds
from perp_cli.report.model import MISSING, Cell, Row, Table, number_text
from perp_cli.report.tables import display_name

#: The training seed of an eval that no seed trained (a study's baselines, evaluated once).
ONE_EVAL = -1


def _interval(r, signed: bool = False) -> str:
    if r.n_seeds < 2:
        return MISSING
    return (
        f"[{r.ci_low:+.3f}, {r.ci_high:+.3f}]" if signed else f"[{r.ci_low:.3f}, {r.ci_high:.3f}]"
    )


def over_seeds_table(
    rollouts: pd.DataFrame, key: str, title: str, metric: str = "avg_speed", confidence=0.95
) -> Table:
    """Per (δ, policy) of ``metric``: the mean of per-seed means [t CI]; for the average
    speed also the spread of the seeds and the collisions."""
    full = metric == "avg_speed"
    columns = ("policy", "δ", "seeds", "mean", "CI")
    if full:
        columns += ("std over seeds", "worst–best seed", "collisions")
    rows = []
    for r in seeds.over_seeds(rollouts, metric, confidence).itertuples():
        cells = [
            Cell(str(r.delta), r.delta),
            Cell(str(r.n_seeds), r.n_seeds),
            Cell(number_text(r.mean, 3), r.mean),
            Cell(_interval(r), None, r.ci_low, r.ci_high),
        ]
        if full:
            spread = MISSING if r.n_seeds < 2 else number_text(r.std_over_seeds, 3)
            cells += [
                Cell(spread, None if r.n_seeds < 2 else r.std_over_seeds),
                Cell(f"{number_text(r.seed_min_mean, 3)}–{number_text(r.seed_max_mean, 3)}"),
                Cell(f"{r.collisions}/{r.n_rollouts}", r.collisions),
            ]
        rows.append(Row(display_name(r.policy), tuple(cells)))
    return Table(key, title, columns, tuple(rows))


def paired_table(rollouts: pd.DataFrame, key: str, title: str, confidence=0.95) -> Table:
    """Policy − PCP, paired within each seed's eval, mean over seeds [t CI] and a verdict."""
    columns = ("policy", "δ", "seeds", "pairs", "mean difference", "CI", "verdict")
    rows = [
        Row(
            display_name(r.policy),
            (
                Cell(str(r.delta), r.delta),
                Cell(str(r.n_seeds), r.n_seeds),
                Cell(str(r.n_pairs), r.n_pairs),
                Cell(number_text(r.mean_diff, 3, signed=True), r.mean_diff),
                Cell(_interval(r, signed=True), None, r.ci_low, r.ci_high),
                Cell(r.verdict),
            ),
        )
        for r in seeds.paired_over_seeds(rollouts, confidence=confidence).itertuples()
    ]
    return Table(key, title, columns, tuple(rows))


def best_of_seeds_table(rollouts: pd.DataFrame, key: str, title: str) -> Table:
    """Per (δ, policy) the seed with the best mean (chosen on this eval: optimistic)."""
    columns = ("policy", "δ", "best seed", "its mean", "collisions")
    rows = [
        Row(
            display_name(r.policy),
            (
                Cell(str(r.delta), r.delta),
                Cell("one eval" if r.training_seed == ONE_EVAL else str(r.training_seed)),
                Cell(number_text(r.mean, 3), r.mean),
                Cell(f"{r.collisions}/{r.n_rollouts}", r.collisions),
            ),
        )
        for r in seeds.best_of_seeds(rollouts).itertuples()
    ]
    return Table(key, title, columns, tuple(rows))
