"""Aggregates over training seeds: what a sweep's grid says beyond one lucky seed.

Input: the rollouts tables of one eval per (δ, training seed), concatenated with a
``training_seed`` column (the eval's root ``seed``; its PCP, DTI and residuals were trained
from the same root). A training seed is one draw of the whole training pipeline, so the unit
of replication is the seed, not the rollout:

- ``over_seeds``: per (policy, δ), each seed's mean over its kept rollouts, then the mean
  over seeds with a two-sided Student-t CI (n − 1 degrees of freedom; none with one seed);
- ``paired_over_seeds``: per (policy, δ), policy − PCP on the rollouts of each seed's own
  eval (same episode seeds, neither collided), averaged per seed, then over seeds with a
  t CI; the pooled number of pairs is reported beside it, with the t test's p and the
  probability that one seed's policy beats another's on those pairs (``reliability``);
- ``best_of_seeds``: the paper's "best of five" view — per (policy, δ) the seed with the
  highest mean. It is chosen on the evaluation itself, so it is optimistic by construction
  (the paper chose on training), and is labelled so wherever it is shown.

Pure numbers: it never simulates and never formats text.
"""

from __future__ import annotations

import math

import pandas as pd

from perp_cli.report import reliability
from perp_cli.report.intervals import cell_rng, t_interval
from perp_cli.report.tables import HIGHER_IS_BETTER, policy_rank


def _order(frame: pd.DataFrame) -> pd.DataFrame:
    if frame.empty:
        return frame
    rank = frame["policy"].map(policy_rank)
    return frame.assign(_rank=rank).sort_values(["delta", "_rank"]).drop(columns="_rank")


def seed_means(rollouts: pd.DataFrame, metric: str = "avg_speed") -> pd.DataFrame:
    """One row per (policy, δ, training seed): mean over kept rollouts and collisions."""
    records = []
    keys = ["policy", "delta", "training_seed"]
    for (policy, delta, seed), group in rollouts.groupby(keys, sort=False):
        collided = group["collided"].astype(bool).to_numpy()
        kept = group.loc[~collided, metric].to_numpy(dtype=float)
        records.append(
            {
                "policy": str(policy),
                "delta": int(delta),
                "training_seed": int(seed),
                "n_rollouts": len(group),
                "collisions": int(collided.sum()),
                "mean": float(kept.mean()) if kept.size else math.nan,
            }
        )
    return pd.DataFrame.from_records(records, columns=[*keys, "n_rollouts", "collisions", "mean"])


def over_seeds(
    rollouts: pd.DataFrame, metric: str = "avg_speed", confidence: float = 0.95
) -> pd.DataFrame:
    """Per (policy, δ): the mean over training seeds of the per-seed means, with a t CI."""
    per_seed = seed_means(rollouts, metric)
    records = []
    for (policy, delta), group in per_seed.groupby(["policy", "delta"], sort=False):
        means = group["mean"].dropna().to_numpy(dtype=float)
        low, high = t_interval(means, confidence)
        records.append(
            {
                "policy": policy,
                "delta": int(delta),
                "n_seeds": int(group["training_seed"].nunique()),
                "mean": float(means.mean()) if means.size else math.nan,
                "std_over_seeds": float(means.std(ddof=1)) if means.size >= 2 else math.nan,
                "ci_low": low,
                "ci_high": high,
                "collisions": int(group["collisions"].sum()),
                "n_rollouts": int(group["n_rollouts"].sum()),
                "seed_min_mean": float(means.min()) if means.size else math.nan,
                "seed_max_mean": float(means.max()) if means.size else math.nan,
            }
        )
    return _order(pd.DataFrame.from_records(records))


def paired_over_seeds(
    rollouts: pd.DataFrame,
    baseline: str = "pcp",
    metric: str = "avg_speed",
    confidence: float = 0.95,
) -> pd.DataFrame:
    """Per (policy, δ): policy − baseline, paired within each seed's eval, then over seeds."""
    keys = ["delta", "training_seed", "rollout", "seed"]
    base = rollouts.loc[rollouts["policy"] == baseline, [*keys, "collided", metric]]
    records = []
    for (policy, delta), group in rollouts.groupby(["policy", "delta"], sort=False):
        if policy == baseline:
            continue
        pairs = group[[*keys, "collided", metric]].merge(base, on=keys, suffixes=("", "_base"))
        pairs = pairs.loc[~pairs["collided"].astype(bool) & ~pairs["collided_base"].astype(bool)]
        if pairs.empty:
            continue
        pairs = pairs.assign(diff=pairs[metric] - pairs[f"{metric}_base"])
        by_seed = pairs.groupby("training_seed")
        per_seed = by_seed["diff"].mean().to_numpy(dtype=float)
        low, high = t_interval(per_seed, confidence)
        better = HIGHER_IS_BETTER[metric]
        # Each seed's mean of either side on its pairs, oriented so that higher is better.
        side = 1.0 if better else -1.0
        improvement = reliability.probability_of_improvement(
            side * by_seed[metric].mean().to_numpy(dtype=float),
            side * by_seed[f"{metric}_base"].mean().to_numpy(dtype=float),
            rng=cell_rng(0, "improvement", policy, delta, baseline, metric),
            confidence=confidence,
        )
        if math.isnan(low):
            verdict = f"one seed ({len(pairs)} pairs): no CI over seeds"
        elif low > 0:
            verdict = "better" if better else "worse"
        elif high < 0:
            verdict = "worse" if better else "better"
        else:
            verdict = "no significant difference"
        records.append(
            {
                "policy": policy,
                "delta": int(delta),
                "baseline": baseline,
                "n_seeds": int(per_seed.size),
                "n_pairs": len(pairs),
                "mean_diff": float(per_seed.mean()),
                "ci_low": low,
                "ci_high": high,
                "verdict": verdict,
                "p_value": reliability.t_test_p(per_seed),
                "improvement": improvement.value,
                "improvement_low": improvement.low,
                "improvement_high": improvement.high,
            }
        )
    return _order(pd.DataFrame.from_records(records))


def best_of_seeds(rollouts: pd.DataFrame, metric: str = "avg_speed") -> pd.DataFrame:
    """Per (policy, δ): the training seed with the best mean, and that mean (optimistic)."""
    per_seed = seed_means(rollouts, metric).dropna(subset=["mean"])
    if per_seed.empty:
        return per_seed
    ascending = not HIGHER_IS_BETTER[metric]
    ranked = per_seed.sort_values("mean", ascending=ascending, kind="stable")
    best = ranked.groupby(["policy", "delta"], sort=False).head(1)
    return _order(best.reset_index(drop=True))
