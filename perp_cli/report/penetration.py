"""The penetration table: one hold length, evals at several counts of advised cars (design
§1.9), each policy's row per count k.

Each (k, policy) row gives the fleet's average speed with its CI, the fleet speed std, the
advised cars' speed std, the collisions out of the rollouts, the gap to the uniform-flow
speed (``Optimal − avg. speed``) and the paired difference to no advice at the same k (the
``human`` baseline, on the same episode seeds) with its CI and verdict. Pure: it reads the
rollouts it is handed, never the store.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import pandas as pd

from perp_cli.report.common import FEW_KEPT
from perp_cli.report.model import MISSING, Cell, Row, Table, ci_text, number_text
from perp_cli.report.tables import display_name, paired_differences, policy_rank, summarize

COLUMNS = (
    "Policy",
    "k",
    "avg. speed (m/s) ↑",
    "fleet speed std ↓",
    "advised std ↓",
    "collisions",
    "gap to Optimal",
    "Δ to no advice [CI]",
    "verdict",
)


def penetration_summary(
    rollouts_by_k: Mapping[int, pd.DataFrame], **stats
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The summary (``tables.summarize``) and the paired differences to no advice, with a
    column ``advised`` (k) on each, over the rollouts of each k."""
    summaries, diffs = [], []
    for k, rollouts in sorted(rollouts_by_k.items()):
        summaries.append(summarize(rollouts, **stats).assign(advised=k))
        if (rollouts["policy"] == "human").any():
            diffs.append(paired_differences(rollouts, baseline="human", **stats).assign(advised=k))
    diff = pd.concat(diffs, ignore_index=True) if diffs else pd.DataFrame()
    return pd.concat(summaries, ignore_index=True), diff


def penetration_table(
    summary: pd.DataFrame, diffs: pd.DataFrame, optimal_speed: float, delta: int,
    sources: tuple[str, ...] = (), banner: str = "",
) -> Table:  # fmt: skip
    """The table of ``penetration_summary``'s two frames (see the module)."""
    by_key = {}
    if not diffs.empty:
        by_key = {(r["policy"], int(r["advised"])): r for r in diffs.to_dict("records")}
    rows = []
    for policy in sorted(set(summary["policy"]), key=policy_rank):
        for stats in (
            summary.loc[summary["policy"] == policy].sort_values("advised").to_dict("records")
        ):
            k = int(stats["advised"])
            few = int(stats["n_kept"]) < FEW_KEPT
            speed = stats["avg_speed_mean"]
            speed_text = ci_text(speed, stats["avg_speed_ci_low"], stats["avg_speed_ci_high"], 3)
            if few:
                speed_text += f" (n={int(stats['n_kept'])})"
            diff = by_key.get((policy, k))
            collisions = int(stats["collisions"])
            cells = (
                Cell(str(k), k),
                Cell(speed_text, speed, stats["avg_speed_ci_low"], stats["avg_speed_ci_high"]),
                Cell(number_text(stats["fleet_speed_std_mean"], 3), stats["fleet_speed_std_mean"]),
                Cell(number_text(stats["speed_std_mean"], 3), stats["speed_std_mean"]),
                Cell(f"{collisions}/{int(stats['n_rollouts'])}", collisions),
                Cell(number_text(optimal_speed - speed, 3, signed=True), optimal_speed - speed),
                _difference_cell(diff),
                Cell(str(diff["verdict"]) if diff is not None else MISSING),
            )
            rows.append(Row(display_name(policy), cells))
    footnote = (
        f"δ = {delta}; k advised cars spread evenly around the ring, each running the policy "
        "on its own observation with its own trait (the others drive IDM). Avg. speed: every "
        "vehicle's mean speed, over the rollouts without a collision, with its CI of the mean; "
        "fleet speed std: the std across vehicles, averaged over time; advised std: each "
        "advised car's speed std over time, averaged over the cars; collisions: rollouts with "
        "one, out of those run (a rollout ends at its first crash, so each counts once); gap "
        f"to Optimal: the uniform-flow speed {optimal_speed:.3f} m/s minus the avg. speed; Δ "
        "to no advice: the paired difference of avg. speed to no advice at the same k, over "
        "the same episode seeds, with its CI."
    )
    if sources:
        footnote += f" From {', '.join(sources)}."
    title = "Penetration: several advised cars"
    return Table("penetration", title, COLUMNS, tuple(rows), footnote, banner=banner)


def _difference_cell(diff: dict | None) -> Cell:
    if diff is None:
        return Cell(MISSING)
    mean, low, high = diff["mean_diff"], diff["ci_low"], diff["ci_high"]
    return Cell(ci_text(mean, low, high, 3, signed=True), mean, low, high)


CRASH_COLUMNS = (
    "Policy", "δ", "k", "rollout", "episode seed", "sim step", "cars in the collision", "eval"
)  # fmt: skip


def crash_table(evals: Iterable[tuple[str, int, pd.DataFrame]], banner: str = "") -> Table | None:
    """One row per rollout that ended in a collision, naming the cars in it, over ``evals``
    (each its id, its count k and its rollouts). Only an eval with several advised cars
    records the cars (the rollouts table's ``collided_vehicles``); None when none of those
    crashed."""
    crashed = [
        rollouts.loc[rollouts["collided"]].assign(advised=k, eval=eval_id)
        for eval_id, k, rollouts in evals
        if "collided_vehicles" in rollouts.columns
    ]
    crashed = [frame for frame in crashed if not frame.empty]
    if not crashed:
        return None
    frame = pd.concat(crashed, ignore_index=True)
    frame = frame.assign(rank=frame["policy"].map(policy_rank))
    order = ["rank", "delta", "advised", "eval", "rollout"]
    rows = tuple(
        Row(
            display_name(r["policy"]),
            (
                *(Cell(str(r[c]), r[c]) for c in ("delta", "advised", "rollout", "seed")),
                Cell(str(r["collision_step"]), r["collision_step"]),
                Cell(", ".join(str(r["collided_vehicles"]).split()) or MISSING),
                Cell(r["eval"]),
            ),
        )
        for r in frame.sort_values(order).to_dict("records")
    )
    footnote = (
        "Every rollout that ended in a collision, with the sim step after the warm-up and "
        "SUMO's ids of the cars in it: ego and advised_<i> are advised cars, human_<i> drive "
        "IDM. Only evals with several advised cars record the cars."
    )
    title = "Collisions: the cars in each"
    return Table("crashes", title, CRASH_COLUMNS, rows, footnote, banner=banner)
