"""The headroom table: what advice could do on one ego (design §6.6), per driver model and
count of advised cars, each advice's paired gain in average speed over no advice.

A headroom study evaluates advice that learns nothing (OSL, and the oracles that know each
driver's trait) under several driver models, on the same episodes as one eval of no advice;
this module turns those rollouts into the gains (``headroom_gains``) and the table
(``headroom_table``). The first row is the uniform-flow bound: the equilibrium speed v_eq
minus no advice's mean speed, what no advice could ever add on this ring. Pure: it reads the
rollouts it is handed, never the store.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import pandas as pd

from perp_cli.report.model import MISSING, Cell, Row, Table, ci_text, number_text
from perp_cli.report.tables import display_name, paired_differences, policy_rank

#: The gains' columns (``headroom_gains``), one row per (driver, k, policy).
GAIN_COLUMNS = ("driver", "advised", "policy", "mean_diff", "ci_low", "ci_high", "n_pairs",
                "collisions", "n_rollouts")  # fmt: skip


def headroom_gains(cells: Mapping[tuple[str, int], pd.DataFrame], **stats) -> pd.DataFrame:
    """Per (driver cell, k) and advice: the paired difference of average speed to no advice
    (``human``) over the same episodes, with its CI, and the advice's collisions."""
    records = []
    for (driver, k), rollouts in cells.items():
        diffs = paired_differences(rollouts, baseline="human", **stats)
        for r in diffs.to_dict("records"):
            mine = rollouts.loc[rollouts["policy"] == r["policy"]]
            records.append({
                "driver": driver, "advised": k, "policy": r["policy"],
                "mean_diff": r["mean_diff"], "ci_low": r["ci_low"], "ci_high": r["ci_high"],
                "n_pairs": int(r["n_pairs"]), "collisions": int(mine["collided"].sum()),
                "n_rollouts": len(mine),
            })  # fmt: skip
    return pd.DataFrame.from_records(records, columns=GAIN_COLUMNS)


def uniform_flow_bound(no_advice: Mapping[int, pd.DataFrame], optimal_speed: float) -> dict:
    """Per k, v_eq minus no advice's mean average speed (over its rollouts without a crash)."""
    return {
        k: optimal_speed - float(r.loc[~r["collided"], "avg_speed"].mean())
        for k, r in no_advice.items()
    }


def headroom_table(
    gains: pd.DataFrame,
    drivers: Sequence[tuple[str, str]],
    bound: Mapping[int, float],
    optimal_speed: float,
    delta: int,
    sources: Sequence[str] = (),
    banner: str = "",
) -> Table:
    """The table of ``headroom_gains`` for one ego and δ: a row per driver cell and advice,
    a gain column and a collisions column per k (``drivers``: each cell's name and how it
    was set, for the footnote). A gain whose CI lies above 0 is bold: advice helps there."""
    ks = sorted(bound)
    columns = ["Driver", "Advice"]
    for k in ks:
        columns += [f"k={k}: gain (m/s) [CI]", f"k={k}: collisions"]
    rows = [
        Row(
            "Uniform-flow bound",
            (
                Cell("v_eq − no advice"),
                *(c for k in ks for c in (_signed(bound[k]), Cell(MISSING))),
            ),
        )
    ]
    by_key = {(r["driver"], int(r["advised"]), r["policy"]): r for r in gains.to_dict("records")}
    policies = sorted(set(gains["policy"]), key=policy_rank) if not gains.empty else []
    for driver, _ in drivers:
        for policy in policies:
            cells = [Cell(display_name(policy))]
            for k in ks:
                cells += _gain_cells(by_key.get((driver, k, policy)))
            rows.append(Row(driver, tuple(cells)))
    settings = "; ".join(f"{name}: {how}" for name, how in drivers)
    footnote = (
        f"δ = {delta}; k advised cars spread evenly around the ring, each with its own driver "
        "(the others drive IDM). Gain: the paired difference of every vehicle's average speed "
        "to no advice at the same k, over the same episode seeds, the pairs where neither "
        "collided, with its CI; bold where the CI lies above 0. Collisions: rollouts that "
        f"crashed, out of those run. Uniform-flow bound: v_eq = {optimal_speed:.3f} m/s, the "
        "ring's equilibrium speed, minus no advice's speed. The oracles know each driver's "
        "trait, which no deployed advice can: they say what advice could do, not what a "
        f"policy does. Driver cells: {settings}."
    )
    if sources:
        footnote += f" From {', '.join(sources)}."
    title = f"Headroom: what advice could do, δ = {delta}"
    return Table("headroom", title, tuple(columns), tuple(rows), footnote, banner=banner)


def _signed(value: float | None) -> Cell:
    return Cell(number_text(value, 3, signed=True), value)


def _gain_cells(gain: dict | None) -> list[Cell]:
    if gain is None:
        return [Cell(MISSING), Cell(MISSING)]
    mean, low, high = gain["mean_diff"], gain["ci_low"], gain["ci_high"]
    helps = low is not None and low == low and low > 0
    text = ci_text(mean, low, high, 3, signed=True)
    crashed = f"{gain['collisions']}/{gain['n_rollouts']}"
    return [Cell(text, mean, low, high, bold=helps), Cell(crashed, gain["collisions"])]
