"""Aggregates of the per-rollout evaluation table: means, stds, bootstrap CIs, paired differences.

Input is the rollouts table the eval stage writes, one row per (policy, delta, rollout) with
the columns in ``ROLLOUT_COLUMNS`` (design §6.2). Every policy is evaluated on the same episode
seeds at a δ (common random numbers), so rows pair by (delta, rollout, seed). ``COMPARISONS``
says which paired differences the report shows (residuals − PCP, learned − OSL, learned − no
advice, PeRP − its ablations); ``paired_comparisons`` computes them all.

As in the paper, a rollout that collides is counted and left out of every metric. The std
over rollouts uses ddof=1 (the sample std, what pandas and spreadsheets report; the paper does
not say which it used, and with 100 rollouts the two differ by 0.5 %). Confidence intervals are
bootstrap intervals of the mean (``intervals.bootstrap_mean_ci``), seeded per cell from one
root seed so that a cell's interval does not depend on which other cells are in the table.
Which metrics there are, and which way each is better, is ``names.ROLLOUT_METRICS``.

This module only aggregates numbers; it never simulates and never formats text.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from perp_cli.errors import ArtifactError
from perp_cli.names import (
    DISPLAY_NAMES,
    LEARNED_POLICIES,
    POLICIES,
    RESIDUAL_POLICIES,
    ROLLOUT_METRICS,
)
from perp_cli.report.intervals import CIMethod, bootstrap_mean_ci, cell_rng

POLICY_ORDER: tuple[str, ...] = POLICIES
"""Row order of every table, as in the paper."""

METRICS: tuple[str, ...] = tuple(ROLLOUT_METRICS)
"""The metrics every summary and paired difference covers, in the tables' order."""

HIGHER_IS_BETTER: dict[str, bool] = {
    **{key: metric.higher_is_better for key, metric in ROLLOUT_METRICS.items()},
    "collisions": False,  # a count per (policy, δ), not a metric of one rollout
}

ROLLOUT_COLUMNS: tuple[str, ...] = (
    "policy",
    "delta",
    "rollout",
    "seed",
    "collided",
    *METRICS,
)

VERDICT_BETTER = "better"
VERDICT_WORSE = "worse"
VERDICT_NONE = "no significant difference"
VERDICT_TOO_FEW = "too few pairs"

MIN_PAIRS_FOR_VERDICT = 10
"""The fewest pairs a paired difference needs before it gets a verdict. With n pairs a
bootstrap has few distinct resamples (126 for n = 5), so the CI's end points sit on a handful
of resample means and move with the resample count: the quick preset (5 rollouts, 200
resamples) and the paper scale (2000) could give opposite verdicts on the same data. Small-n
bootstrap intervals also cover less than their nominal confidence. Ten is where BCa's
coverage of a mean is near nominal for the roughly symmetric speed differences we see."""


def display_name(policy: str) -> str:
    """The paper's name for a policy (the short name itself for one perp does not know)."""
    return DISPLAY_NAMES.get(policy, policy)


def policy_rank(policy: str) -> tuple[int, str]:
    """Sort key putting policies in the paper's order, unknown ones after, alphabetically."""
    if policy in POLICY_ORDER:
        return (POLICY_ORDER.index(policy), "")
    return (len(POLICY_ORDER), policy)


def _check_columns(rollouts: pd.DataFrame, needed: tuple[str, ...]) -> None:
    missing = [column for column in needed if column not in rollouts.columns]
    if missing:
        raise ArtifactError(
            f"the rollouts table lacks the column(s) {', '.join(missing)}: it was not written "
            "by this version of `perp eval`; rerun `perp eval`."
        )


def _order_rows(frame: pd.DataFrame) -> pd.DataFrame:
    if frame.empty:
        return frame.reset_index(drop=True)
    ranks = frame["policy"].map(policy_rank)
    order = sorted(range(len(frame)), key=lambda i: (ranks.iloc[i], frame["delta"].iloc[i]))
    return frame.iloc[order].reset_index(drop=True)


def summary_columns() -> list[str]:
    """The columns ``summarize`` returns, in order."""
    columns = [
        "policy",
        "delta",
        "n_rollouts",
        "n_kept",
        "collisions",
        "seed_min",
        "seed_max",
        "confidence",
        "resamples",
    ]
    for metric in METRICS:
        columns += [f"{metric}_{stat}" for stat in ("mean", "std", "ci_low", "ci_high")]
    return columns


def summarize(
    rollouts: pd.DataFrame,
    confidence: float = 0.95,
    resamples: int = 2000,
    seed: int = 0,
    method: CIMethod = "BCa",
) -> pd.DataFrame:
    """One row per (policy, delta): counts, seed range and every metric's mean, std and CI.

    ``n_kept`` counts the rollouts without a collision; each metric's ``_mean``, ``_std``
    (ddof=1) and ``_ci_low``/``_ci_high`` (bootstrap CI of the mean at ``confidence``) are
    taken over those only. Fewer than two kept rollouts give a NaN std and CI.
    """
    _check_columns(rollouts, ROLLOUT_COLUMNS)
    records: list[dict[str, object]] = []
    for (policy, delta), group in rollouts.groupby(["policy", "delta"], sort=False):
        collided = group["collided"].astype(bool).to_numpy()
        kept = group.loc[~collided]
        record: dict[str, object] = {
            "policy": str(policy),
            "delta": int(delta),
            "n_rollouts": len(group),
            "n_kept": len(kept),
            "collisions": int(collided.sum()),
            "seed_min": int(group["seed"].min()),
            "seed_max": int(group["seed"].max()),
            "confidence": float(confidence),
            "resamples": int(resamples),
        }
        for metric in METRICS:
            values = kept[metric].to_numpy(dtype=float)
            low, high = bootstrap_mean_ci(
                values, confidence, resamples, cell_rng(seed, policy, delta, metric), method
            )
            record[f"{metric}_mean"] = float(values.mean()) if values.size else float("nan")
            record[f"{metric}_std"] = (
                float(values.std(ddof=1)) if values.size >= 2 else float("nan")
            )
            record[f"{metric}_ci_low"] = low
            record[f"{metric}_ci_high"] = high
        records.append(record)
    return _order_rows(pd.DataFrame.from_records(records, columns=summary_columns()))


def by_trait(rollouts: pd.DataFrame) -> pd.DataFrame:
    """One row per (policy, delta, trait_mu): rollouts, collisions and the kept mean speed.

    The pooled tables average over the rollouts that did not collide, so when collisions
    cluster in some traits (the aggressive drivers, under speed mode 31) two policies'
    means cover different drivers. This breakdown shows what each policy does per driver.
    """
    _check_columns(rollouts, ("policy", "delta", "trait_mu", "collided", "avg_speed"))
    collided = rollouts["collided"].astype(bool)
    frame = rollouts.assign(collided=collided, kept_speed=rollouts["avg_speed"].where(~collided))
    grouped = frame.groupby(["policy", "delta", "trait_mu"], sort=False)
    result = grouped.agg(
        n_rollouts=("collided", "size"),
        collisions=("collided", "sum"),
        avg_speed_mean=("kept_speed", "mean"),
    ).reset_index()
    result["collisions"] = result["collisions"].astype(int)
    result = result.sort_values("trait_mu", kind="stable")
    return _order_rows(result)


def paired_columns() -> list[str]:
    """The columns ``paired_differences`` returns, in order."""
    return [
        "policy",
        "delta",
        "baseline",
        "metric",
        "n_pairs",
        "policy_mean",
        "baseline_mean",
        "mean_diff",
        "ci_low",
        "ci_high",
        "confidence",
        "resamples",
        "verdict",
    ]


def too_few_pairs(n_pairs: int) -> str:
    """The verdict of a paired difference over fewer than ``MIN_PAIRS_FOR_VERDICT`` pairs."""
    return f"{VERDICT_TOO_FEW} ({n_pairs})"


def verdict(
    ci_low: float, ci_high: float, higher_is_better: bool, n_pairs: int | None = None
) -> str:
    """Whether a paired difference (policy − baseline) is significantly better, worse or neither.

    With ``n_pairs`` below ``MIN_PAIRS_FOR_VERDICT`` (or no finite CI) there is no verdict:
    "too few pairs (n)".
    """
    few = n_pairs is not None and n_pairs < MIN_PAIRS_FOR_VERDICT
    if few or not (np.isfinite(ci_low) and np.isfinite(ci_high)):
        return too_few_pairs(n_pairs) if n_pairs is not None else VERDICT_TOO_FEW
    if ci_low > 0.0:
        return VERDICT_BETTER if higher_is_better else VERDICT_WORSE
    if ci_high < 0.0:
        return VERDICT_WORSE if higher_is_better else VERDICT_BETTER
    return VERDICT_NONE


def paired_differences(
    rollouts: pd.DataFrame,
    baseline: str = "pcp",
    metric: str = "avg_speed",
    confidence: float = 0.95,
    resamples: int = 2000,
    seed: int = 0,
    method: CIMethod = "BCa",
    policies: Sequence[str] | None = None,
) -> pd.DataFrame:
    """Paired difference (policy − baseline) of one metric per (policy, delta), with its CI.

    A pair is the two rollouts with the same (delta, rollout, seed); pairs where either side
    collided are dropped, as the paper drops colliding rollouts. A (policy, δ) without a single
    seed-matched rollout (another eval's seeds, or no baseline at that δ) is left out; so is
    every policy not in ``policies`` (None: every policy but the baseline). The verdict reads
    the CI: it excludes 0 on the good side ("better"), on the bad side ("worse"), or not ("no
    significant difference"); the good side is per metric (``HIGHER_IS_BETTER``). Fewer than
    ``MIN_PAIRS_FOR_VERDICT`` pairs give "too few pairs (n)".
    """
    if metric not in METRICS:
        raise ValueError(f"unknown metric {metric!r}; expected one of {', '.join(METRICS)}")
    _check_columns(rollouts, ("policy", "delta", "rollout", "seed", "collided", metric))
    higher_is_better = HIGHER_IS_BETTER[metric]
    keys = ["delta", "rollout", "seed"]
    base = rollouts.loc[rollouts["policy"] == baseline, [*keys, "collided", metric]]
    records: list[dict[str, object]] = []
    others = rollouts.loc[rollouts["policy"] != baseline]
    if policies is not None:
        others = others.loc[others["policy"].isin(list(policies))]
    for (policy, delta), group in others.groupby(["policy", "delta"], sort=False):
        pairs = group[[*keys, "collided", metric]].merge(base, on=keys, suffixes=("", "_base"))
        if pairs.empty:
            continue
        clean = pairs.loc[~pairs["collided"].astype(bool) & ~pairs["collided_base"].astype(bool)]
        policy_values = clean[metric].to_numpy(dtype=float)
        base_values = clean[f"{metric}_base"].to_numpy(dtype=float)
        diff = policy_values - base_values
        low, high = bootstrap_mean_ci(
            diff,
            confidence,
            resamples,
            cell_rng(seed, "paired", baseline, policy, delta, metric),
            method,
        )
        empty = diff.size == 0
        records.append(
            {
                "policy": str(policy),
                "delta": int(delta),
                "baseline": baseline,
                "metric": metric,
                "n_pairs": int(diff.size),
                "policy_mean": float("nan") if empty else float(policy_values.mean()),
                "baseline_mean": float("nan") if empty else float(base_values.mean()),
                "mean_diff": float("nan") if empty else float(diff.mean()),
                "ci_low": low,
                "ci_high": high,
                "confidence": float(confidence),
                "resamples": int(resamples),
                "verdict": verdict(low, high, higher_is_better, int(diff.size)),
            }
        )
    return _order_rows(pd.DataFrame.from_records(records, columns=paired_columns()))


@dataclass(frozen=True)
class Comparison:
    """One paired-difference table: the (policy, baseline) pairs it holds, for one metric."""

    key: str
    metric: str
    pairs: tuple[tuple[str, str], ...]

    @property
    def baselines(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(baseline for _, baseline in self.pairs))


COMPARISONS: tuple[Comparison, ...] = (
    # what the residual adds to the PCP it corrects (the paper's headline)
    Comparison("paired_avg_speed", "avg_speed", tuple((p, "pcp") for p in RESIDUAL_POLICIES)),
    Comparison("paired_speed_std", "speed_std", tuple((p, "pcp") for p in RESIDUAL_POLICIES)),
    # every learned policy against the baselines that learn nothing
    Comparison("paired_osl_avg_speed", "avg_speed", tuple((p, "osl") for p in LEARNED_POLICIES)),
    Comparison(
        "paired_human_avg_speed", "avg_speed", tuple((p, "human") for p in LEARNED_POLICIES)
    ),
    # the paper's claim that the inferred trait is what helps: PeRP against its ablations
    Comparison("paired_perp_avg_speed", "avg_speed", (("perp", "vrp"), ("perp", "tarp"))),
)
"""The paired differences the report shows, in its order. A pair whose policy or baseline
was not evaluated is simply absent."""


def paired_comparisons(
    rollouts: pd.DataFrame,
    comparisons: Sequence[Comparison] = COMPARISONS,
    confidence: float = 0.95,
    resamples: int = 2000,
    seed: int = 0,
    method: CIMethod = "BCa",
) -> pd.DataFrame:
    """Every (policy, baseline, metric, δ) paired difference ``comparisons`` ask for, in one
    frame with ``paired_columns()``; baselines with no rollouts are skipped."""
    present = set(rollouts["policy"])
    wanted: dict[tuple[str, str], list[str]] = {}
    for comparison in comparisons:
        for policy, baseline in comparison.pairs:
            if policy in present and baseline in present:
                policies = wanted.setdefault((baseline, comparison.metric), [])
                if policy not in policies:
                    policies.append(policy)
    frames = [
        paired_differences(
            rollouts, baseline, metric, confidence, resamples, seed, method, policies=policies
        )
        for (baseline, metric), policies in wanted.items()
    ]
    frames = [frame for frame in frames if not frame.empty]
    if not frames:
        return pd.DataFrame(columns=paired_columns())
    return pd.concat(frames, ignore_index=True)


def best_per_column(
    summary: pd.DataFrame,
    column: str,
    policies: tuple[str, ...] = LEARNED_POLICIES,
    decimals: int | None = None,
) -> dict[int, frozenset[str]]:
    """The best policies per δ for one summary column, as the paper's bold marks them.

    ``column`` is ``"collisions"`` (fewest) or ``"<metric>_mean"`` (highest avg speed, lowest
    of the others). Only ``policies`` compete (the learned ones by default: the paper never
    bolds OSL). Ties all count as best, as the paper bolds every 0 in its collisions table;
    with ``decimals`` values are compared as printed. A δ where no candidate has a finite value
    maps to an empty set.
    """
    if column == "collisions":
        higher_is_better = False
    elif column.endswith("_mean") and column[: -len("_mean")] in METRICS:
        higher_is_better = HIGHER_IS_BETTER[column[: -len("_mean")]]
    else:
        raise ValueError(f"no 'best' direction for column {column!r}")
    best: dict[int, frozenset[str]] = {}
    candidates = summary.loc[summary["policy"].isin(policies)]
    for delta, group in candidates.groupby("delta", sort=True):
        values = group[column].astype(float)
        if decimals is not None:
            values = values.round(decimals)
        finite = values[np.isfinite(values)]
        if finite.empty:
            best[int(delta)] = frozenset()
            continue
        target = finite.max() if higher_is_better else finite.min()
        best[int(delta)] = frozenset(
            group.loc[finite.index[(finite == target).to_numpy()], "policy"]
        )
    return best
