"""The robustness table (design §6.7): each scenario cell's paired gains over no advice.

One row per cell of a robustness study (the ring the policies were judged on): the fleet's
speed under no advice, then each advice's paired difference to no advice on the same
episodes. The advice that learns nothing (OSL, the oracles: one eval) has a bootstrap CI
over rollouts; a trained policy's is the mean over training seeds of each seed's mean
paired difference, with a t CI over seeds, as the claims table reads it. The lane changes
are no advice's, where the ring has several lanes. Pure tables: nothing here simulates or
reads the store.
"""

from __future__ import annotations

from collections.abc import Sequence

import pandas as pd

from perp_cli.names import LANE_CHANGES, LEARNED_POLICIES, POLICIES
from perp_cli.report.model import MISSING, Cell, Row, Table, ci_text
from perp_cli.report.seeds import paired_over_seeds
from perp_cli.report.tables import display_name, paired_differences

#: A cell: its name, the items it sets, what its policies were trained on, its rollouts.
RobustnessCell = tuple[str, str, str, pd.DataFrame]


def _gain(found: pd.DataFrame, policy: str, seeds: bool) -> Cell:
    rows = found.loc[found["policy"] == policy] if not found.empty else found
    if rows.empty:
        return Cell(MISSING)
    r = rows.iloc[0]
    text = ci_text(r.mean_diff, r.ci_low, r.ci_high, 3, signed=True)
    text += f" ({int(r.n_seeds)} seeds)" if seeds else f" ({int(r.n_pairs)} pairs)"
    return Cell(text, float(r.mean_diff), float(r.ci_low), float(r.ci_high))


def robustness_table(
    cells: Sequence[RobustnessCell], delta: int, sources: Sequence[str], banner: str = ""
) -> Table:
    """The table over ``cells`` at ``delta`` (each cell's rollouts with a ``training_seed``
    column, the baselines' eval repeated under every seed)."""
    policies = [p for p in POLICIES if any(p in set(c[3]["policy"]) for c in cells)]
    advice = [p for p in policies if p != "human"]
    gains_heads = tuple(f"{display_name(p)} − no advice" for p in advice)
    columns = ("Judged on", "items", "trained on", "no advice (m/s)", *gains_heads)
    columns += ("lane changes (/veh·h)",)
    rows = []
    for name, items, trained_on, rollouts in cells:
        first = rollouts.loc[rollouts["training_seed"] == rollouts["training_seed"].min()]
        untrained = first.loc[~first["policy"].isin(LEARNED_POLICIES)]
        once = paired_differences(untrained, baseline="human")
        learned = rollouts.loc[rollouts["policy"].isin([*LEARNED_POLICIES, "human"])]
        over_seeds = paired_over_seeds(learned, baseline="human")
        human = first.loc[(first["policy"] == "human") & ~first["collided"].astype(bool)]
        speed = Cell(f"{human['avg_speed'].mean():.3f}", float(human["avg_speed"].mean()))
        gains = [
            _gain(over_seeds, p, True) if p in LEARNED_POLICIES else _gain(once, p, False)
            for p in advice
        ]
        lanes = Cell(MISSING)
        if LANE_CHANGES.key in human.columns:
            value = float(human[LANE_CHANGES.key].mean())
            lanes = Cell(f"{value:.{LANE_CHANGES.decimals}f}", value)
        rows.append(Row(name, (Cell(items), Cell(trained_on), speed, *gains, lanes)))
    footnote = (
        "Each cell: the paired difference (m/s) to no advice on the same episodes, collided "
        "pairs dropped: for the advice that learns nothing, over one eval's rollouts with a "
        "95% bootstrap CI; for a trained policy, the mean over training seeds of each seed's "
        "mean with a 95% t interval over seeds. Trained on: the configs' ring (the policies "
        "judged on another ring without retraining, eval.scenario) or the cell's own (a PCP "
        "trained on that ring, evaluated alone). Lane changes: no advice's, per vehicle-hour. "
        f"From {', '.join(sources)}."
    )
    return Table(
        key="robustness",
        title=f"Robustness: the policies on other rings, δ = {delta}",
        columns=columns,
        rows=tuple(rows),
        footnote=footnote,
        banner=banner,
    )
