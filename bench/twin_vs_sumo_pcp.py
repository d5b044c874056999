"""A twin-trained PCP against a SUMO-trained one, both evaluated in SUMO (design §1.7).

Reads two eval artifacts of the same protocol (same δ, seed, rollouts: so rollout i has the
same seed, trait and start in both) and prints, per policy they share, the mean fleet speed
in each, and for the PCP the paired difference (twin − SUMO) with a t 95% CI over rollouts,
the ratio, and the collisions per 100.

    python bench/twin_vs_sumo_pcp.py SUMO_EVAL_DIR TWIN_EVAL_DIR
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
from scipy import stats


def rollouts(directory: Path) -> dict[str, dict[int, dict]]:
    table = pq.read_table(directory / "rollouts.parquet").to_pylist()
    by_policy: dict[str, dict[int, dict]] = {}
    for row in table:
        by_policy.setdefault(row["policy"], {})[row["rollout"]] = row
    return by_policy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("sumo_eval", type=Path)
    parser.add_argument("twin_eval", type=Path)
    args = parser.parse_args()
    sumo, twin = rollouts(args.sumo_eval), rollouts(args.twin_eval)
    print(f"SUMO-trained: {args.sumo_eval.name}; twin-trained: {args.twin_eval.name}")
    for policy in sorted(set(sumo) & set(twin)):
        shared = sorted(set(sumo[policy]) & set(twin[policy]))
        same_seeds = all(sumo[policy][i]["seed"] == twin[policy][i]["seed"] for i in shared)
        a = np.array([sumo[policy][i]["avg_speed"] for i in shared])
        b = np.array([twin[policy][i]["avg_speed"] for i in shared])
        hits_a = sum(sumo[policy][i]["collided"] for i in shared)
        hits_b = sum(twin[policy][i]["collided"] for i in shared)
        line = (
            f"  {policy:6s} n={len(shared)} (same seeds: {same_seeds}): SUMO-run {a.mean():.3f}, "
            f"twin-run {b.mean():.3f} m/s"
        )
        if policy == "pcp":
            d = b - a
            half = stats.t.ppf(0.975, len(d) - 1) * d.std(ddof=1) / np.sqrt(len(d))
            line += (
                f"; twin − SUMO {d.mean():+.3f} [{d.mean() - half:+.3f}, {d.mean() + half:+.3f}]"
                f" ({b.mean() / a.mean() - 1:+.2%}); collisions per 100: SUMO-trained "
                f"{100 * hits_a / len(shared):.0f}, twin-trained {100 * hits_b / len(shared):.0f}"
            )
        print(line)


if __name__ == "__main__":
    main()
