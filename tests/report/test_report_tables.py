"""Aggregates of the rollouts table: exclusion of collisions, CIs, paired differences, bold.

The rollouts tables here are synthetic stand-ins for what ``perp eval`` writes (same columns,
made-up numbers): this is pure logic, no simulator involved.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from perp_cli.errors import ArtifactError
from perp_cli.names import DISPLAY_NAMES, LEARNED_POLICIES, RESIDUAL_POLICIES
from perp_cli.report import paper
from perp_cli.report.intervals import bootstrap_mean_ci
from perp_cli.report.tables import (
    COMPARISONS,
    METRICS,
    MIN_PAIRS_FOR_VERDICT,
    POLICY_ORDER,
    VERDICT_BETTER,
    VERDICT_NONE,
    VERDICT_WORSE,
    best_per_column,
    by_trait,
    paired_comparisons,
    paired_differences,
    summarize,
    too_few_pairs,
)

RESAMPLES = 500  # enough for the assertions below, keeps the file fast


def stand_in_rollouts(
    deltas: tuple[int, ...] = (20,),
    rollouts: int = 30,
    shifts: dict[str, float] | None = None,
    seed: int = 1,
) -> pd.DataFrame:
    """A stand-in for the eval stage's rollouts table: common seeds, per-policy speed shifts."""
    shifts = shifts or {
        "human": -1.6,
        "osl": -1.4,
        "fs": -1.0,
        "pi": -0.9,
        "pcp": 0.0,
        "vrp": 0.05,
        "tarp": 0.1,
        "perp": 0.2,
    }
    rng = np.random.default_rng(seed)
    rows = []
    for delta in deltas:
        # what a rollout's seed does to every policy alike: the common part of the pair
        episode_speed = rng.normal(8.0, 0.2, rollouts)
        for policy, shift in shifts.items():
            for rollout in range(rollouts):
                rows.append(
                    {
                        "policy": policy,
                        "delta": delta,
                        "rollout": rollout,
                        "seed": 1000 * delta + rollout,
                        "trait_mu": (-0.5, -0.25, 0.0, 0.25, 0.5)[rollout % 5],
                        "avg_speed": episode_speed[rollout] + shift + rng.normal(0, 0.02),
                        "speed_std": 1.6 + rng.normal(0, 0.1),
                        "fleet_speed_std": 2.0 + rng.normal(0, 0.1),
                        "co2_g": 30_000 + rng.normal(0, 300),
                        "co2_paper": 3.0e8 + rng.normal(0, 3e6),
                        "fuel": 10_000 + rng.normal(0, 100),
                        "collided": False,
                        "collision_step": -1,
                    }
                )
    return pd.DataFrame(rows)


def tiny_rollouts(speeds: list[float], collided: list[bool], policy: str = "pcp") -> pd.DataFrame:
    """A stand-in table for one (policy, δ=20) with exactly the given speeds."""
    count = len(speeds)
    return pd.DataFrame(
        {
            "policy": [policy] * count,
            "delta": [20] * count,
            "rollout": list(range(count)),
            "seed": [100 + i for i in range(count)],
            "trait_mu": [0.0] * count,
            "avg_speed": speeds,
            "speed_std": [1.5] * count,
            "fleet_speed_std": [2.0] * count,
            "co2_g": [30_000.0] * count,
            "co2_paper": [3.0e8] * count,
            "fuel": [1.0] * count,
            "collided": collided,
            "collision_step": [50 if c else -1 for c in collided],
        }
    )


def test_display_names_cover_the_policy_order():
    assert list(DISPLAY_NAMES) == list(POLICY_ORDER)
    assert [DISPLAY_NAMES[p] for p in POLICY_ORDER] == [
        "No advice",
        "OSL",
        "FollowerStopper",
        "PI-Sat",
        "OSL oracle",
        "FS oracle",
        "PCP",
        "V-RP",
        "TA-RP",
        "PeRP",
    ]


def test_a_colliding_rollout_is_counted_but_left_out_of_every_metric():
    table = tiny_rollouts([8.0, 8.2, 8.4, 0.5], [False, False, False, True])
    row = summarize(table, resamples=RESAMPLES).iloc[0]
    assert (row.n_rollouts, row.n_kept, row.collisions) == (4, 3, 1)
    assert row.avg_speed_mean == pytest.approx(8.2)
    assert row.avg_speed_std == pytest.approx(0.2)  # ddof=1 over 8.0, 8.2, 8.4
    assert 8.0 <= row.avg_speed_ci_low <= 8.2 <= row.avg_speed_ci_high <= 8.4
    assert (row.seed_min, row.seed_max) == (100, 103)


def test_fewer_than_two_kept_rollouts_give_nan_std_and_ci():
    one_kept = summarize(tiny_rollouts([8.0, 1.0], [False, True]), resamples=RESAMPLES).iloc[0]
    assert one_kept.n_kept == 1
    assert one_kept.avg_speed_mean == pytest.approx(8.0)
    assert math.isnan(one_kept.avg_speed_std)
    assert math.isnan(one_kept.avg_speed_ci_low) and math.isnan(one_kept.avg_speed_ci_high)

    none_kept = summarize(tiny_rollouts([1.0, 2.0], [True, True]), resamples=RESAMPLES).iloc[0]
    assert (none_kept.n_kept, none_kept.collisions) == (0, 2)
    assert math.isnan(none_kept.avg_speed_mean)


def test_summary_has_a_row_per_policy_and_delta_in_paper_order():
    table = stand_in_rollouts(deltas=(50, 10), rollouts=12)
    summary = summarize(table.sample(frac=1.0, random_state=3), resamples=RESAMPLES)
    assert list(zip(summary.policy, summary.delta, strict=True)) == [
        (policy, delta)
        for policy in POLICY_ORDER
        if policy in table.policy.values
        for delta in (10, 50)
    ]
    for metric in METRICS:
        for stat in ("mean", "std", "ci_low", "ci_high"):
            assert f"{metric}_{stat}" in summary.columns
    assert (summary.n_rollouts == 12).all()


def test_every_ci_contains_its_mean():
    summary = summarize(stand_in_rollouts(deltas=(10, 20), rollouts=40), resamples=RESAMPLES)
    for metric in METRICS:
        assert (summary[f"{metric}_ci_low"] <= summary[f"{metric}_mean"]).all(), metric
        assert (summary[f"{metric}_mean"] <= summary[f"{metric}_ci_high"]).all(), metric
        assert (summary[f"{metric}_ci_low"] < summary[f"{metric}_ci_high"]).all(), metric


def test_summary_is_seeded_and_a_cell_does_not_depend_on_the_others():
    table = stand_in_rollouts(rollouts=25)
    first = summarize(table, resamples=RESAMPLES, seed=7)
    again = summarize(table, resamples=RESAMPLES, seed=7)
    pd.testing.assert_frame_equal(first, again)
    alone = summarize(table[table.policy == "perp"], resamples=RESAMPLES, seed=7)
    perp_row = first[first.policy == "perp"].reset_index(drop=True)
    pd.testing.assert_frame_equal(alone, perp_row)
    other_seed = summarize(table, resamples=RESAMPLES, seed=8)
    assert not np.allclose(first.avg_speed_ci_low, other_seed.avg_speed_ci_low)


def test_a_table_without_a_metric_column_is_an_artifact_error():
    table = stand_in_rollouts(rollouts=3).drop(columns=["co2_paper"])
    with pytest.raises(ArtifactError, match="co2_paper"):
        summarize(table)


def test_bootstrap_ci_guards_degenerate_samples():
    assert bootstrap_mean_ci(np.array([3.0, 3.0, 3.0])) == (3.0, 3.0)
    assert all(math.isnan(x) for x in bootstrap_mean_ci(np.array([3.0])))
    values = np.random.default_rng(0).normal(5.0, 1.0, 50)
    for method in ("BCa", "percentile"):
        low, high = bootstrap_mean_ci(values, 0.95, RESAMPLES, np.random.default_rng(1), method)
        assert low < values.mean() < high


def test_a_constant_improvement_is_better_and_an_identical_policy_is_not():
    shifts = {"pcp": 0.0, "perp": 0.5, "vrp": 0.0}
    table = stand_in_rollouts(rollouts=30, shifts=shifts)
    # V-RP is PCP's exact copy: every paired difference is 0
    table.loc[table.policy == "vrp", METRICS] = table.loc[table.policy == "pcp", METRICS].to_numpy()
    diffs = paired_differences(table, resamples=RESAMPLES).set_index("policy")
    assert diffs.loc["perp", "mean_diff"] == pytest.approx(0.5, abs=0.02)
    assert diffs.loc["perp", "ci_low"] > 0.0
    assert diffs.loc["perp", "verdict"] == VERDICT_BETTER
    assert diffs.loc["vrp", "mean_diff"] == 0.0
    assert diffs.loc["vrp", "ci_low"] <= 0.0 <= diffs.loc["vrp", "ci_high"]
    assert diffs.loc["vrp", "verdict"] == VERDICT_NONE
    assert "pcp" not in diffs.index
    assert (diffs["n_pairs"] == 30).all()


def test_noisy_policy_without_an_effect_is_no_significant_difference():
    table = stand_in_rollouts(rollouts=40, shifts={"pcp": 0.0, "tarp": 0.0})
    diffs = paired_differences(table, resamples=RESAMPLES)
    assert diffs.verdict.tolist() == [VERDICT_NONE]


def test_for_std_lower_is_better():
    table = stand_in_rollouts(rollouts=30, shifts={"pcp": 0.0, "vrp": 0.0, "tarp": 0.0})
    table.loc[table.policy == "vrp", "speed_std"] += 0.3
    table.loc[table.policy == "tarp", "speed_std"] -= 0.3
    diffs = paired_differences(table, metric="speed_std", resamples=RESAMPLES).set_index("policy")
    assert diffs.loc["vrp", "verdict"] == VERDICT_WORSE
    assert diffs.loc["tarp", "verdict"] == VERDICT_BETTER


def test_pairs_drop_collisions_on_either_side_and_need_the_same_seeds():
    table = stand_in_rollouts(deltas=(10, 20), rollouts=10, shifts={"pcp": 0.0, "perp": 0.5})
    table.loc[(table.policy == "pcp") & (table.delta == 20) & (table.rollout == 0), "collided"] = (
        True
    )
    table.loc[(table.policy == "perp") & (table.delta == 20) & (table.rollout == 1), "collided"] = (
        True
    )
    # PeRP at δ=10 comes from an eval with other seeds: nothing pairs with PCP there
    table.loc[(table.policy == "perp") & (table.delta == 10), "seed"] += 99_999
    diffs = paired_differences(table, resamples=RESAMPLES)
    assert diffs[["policy", "delta", "n_pairs"]].values.tolist() == [["perp", 20, 8]]


def test_a_single_pair_is_too_few():
    table = pd.concat([tiny_rollouts([8.0], [False], "pcp"), tiny_rollouts([8.5], [False], "perp")])
    diffs = paired_differences(table, resamples=RESAMPLES)
    assert diffs.verdict.tolist() == ["too few pairs (1)"] == [too_few_pairs(1)]
    assert diffs.mean_diff.tolist() == [pytest.approx(0.5)]


@pytest.mark.parametrize("resamples", [200, 2000])
def test_below_the_minimum_number_of_pairs_there_is_no_verdict(resamples):
    """A clear 0.5 m/s gain gets "better" from MIN_PAIRS_FOR_VERDICT pairs on, and no verdict
    one pair short, whatever the resample count."""
    assert MIN_PAIRS_FOR_VERDICT == 10
    shifts = {"pcp": 0.0, "perp": 0.5}
    enough = stand_in_rollouts(rollouts=MIN_PAIRS_FOR_VERDICT, shifts=shifts)
    short = stand_in_rollouts(rollouts=MIN_PAIRS_FOR_VERDICT - 1, shifts=shifts)
    assert paired_differences(enough, resamples=resamples).verdict.tolist() == [VERDICT_BETTER]
    few = paired_differences(short, resamples=resamples)
    assert few.verdict.tolist() == [f"too few pairs ({MIN_PAIRS_FOR_VERDICT - 1})"]
    assert np.isfinite(few.ci_low.iloc[0])  # the CI is still there to read; only no verdict
    assert (few.resamples == resamples).all()


def test_paired_comparisons_hold_every_comparison_the_claims_rest_on():
    table = stand_in_rollouts(deltas=(10, 20), rollouts=12)
    diffs = paired_comparisons(table, resamples=RESAMPLES)
    found = set(zip(diffs.policy, diffs.baseline, diffs.metric, strict=True))
    expected = {(p, "pcp", m) for p in RESIDUAL_POLICIES for m in ("avg_speed", "speed_std")}
    expected |= {(p, b, "avg_speed") for p in LEARNED_POLICIES for b in ("osl", "human")}
    expected |= {("perp", "vrp", "avg_speed"), ("perp", "tarp", "avg_speed")}
    assert found == expected
    assert len(diffs) == 2 * len(expected)  # once per δ
    assert (diffs.resamples == RESAMPLES).all() and (diffs.confidence == 0.95).all()
    # the same cell as on its own: the comparisons are seeded per cell
    alone = paired_differences(table, baseline="human", resamples=RESAMPLES, policies=["perp"])
    mine = diffs[(diffs.baseline == "human") & (diffs.policy == "perp")].reset_index(drop=True)
    pd.testing.assert_frame_equal(alone, mine, check_dtype=False)
    # PeRP sits 0.2 above no advice + 1.6: better; and 0.15 / 0.1 above V-RP / TA-RP
    perp_vs = diffs[diffs.policy == "perp"].set_index(["baseline", "delta"])
    assert (perp_vs.loc["human", "verdict"] == VERDICT_BETTER).all()
    assert perp_vs.loc[("vrp", 20), "mean_diff"] == pytest.approx(0.15, abs=0.03)


def test_paired_comparisons_skip_a_baseline_that_was_not_evaluated():
    table = stand_in_rollouts(rollouts=12)
    without_human = table[table.policy != "human"]
    diffs = paired_comparisons(without_human, resamples=RESAMPLES)
    assert "human" not in set(diffs.baseline) and {"pcp", "osl", "vrp"} <= set(diffs.baseline)
    only_pcp = paired_comparisons(table[table.policy.isin(["pcp", "perp"])], resamples=RESAMPLES)
    assert set(only_pcp.baseline) == {"pcp"} and set(only_pcp.policy) == {"perp"}
    assert paired_comparisons(table[table.policy == "osl"], resamples=RESAMPLES).empty
    assert [c.key for c in COMPARISONS][-2:] == ["paired_human_avg_speed", "paired_perp_avg_speed"]


def test_unknown_metric_is_refused():
    with pytest.raises(ValueError, match="unknown metric"):
        paired_differences(stand_in_rollouts(rollouts=3), metric="reward")


def test_best_per_column_follows_the_papers_bold():
    # the baselines (no advice, OSL, FollowerStopper, PI-Sat) get the best numbers of all
    summary = pd.DataFrame(
        {
            "policy": ["human", "osl", "fs", "pi", "pcp", "vrp", "tarp", "perp"] * 2,
            "delta": [10] * 8 + [20] * 8,
            "avg_speed_mean": [9.9] * 4
            + [7.0, 7.2, 7.1, 7.3]
            + [9.9] * 4
            + [7.5, 7.5004, 7.1, 7.2],
            "speed_std_mean": [0.1] * 4 + [1.4, 1.5, 1.6, 1.7] + [0.1] * 4 + [1.6, 1.5, 1.4, 1.3],
            "collisions": [0] * 4 + [2, 0, 0, 1] + [0] * 4 + [0, 0, 0, 3],
        }
    )
    # no baseline is ever a candidate, however good its numbers
    assert best_per_column(summary, "avg_speed_mean") == {
        10: frozenset({"perp"}),
        20: frozenset({"vrp"}),
    }
    # as printed with 3 decimals, PCP and V-RP tie at δ=20
    assert best_per_column(summary, "avg_speed_mean", decimals=3)[20] == {"pcp", "vrp"}
    assert best_per_column(summary, "speed_std_mean") == {10: {"pcp"}, 20: {"perp"}}
    assert best_per_column(summary, "collisions") == {
        10: {"vrp", "tarp"},
        20: {"pcp", "vrp", "tarp"},
    }
    with pytest.raises(ValueError):
        best_per_column(summary, "delta")


def test_the_papers_numbers_are_complete_and_labelled_by_policy_and_delta():
    for policy in LEARNED_POLICIES:
        for delta in paper.PAPER_DELTAS:
            assert paper.speed(policy, delta) is not None
            assert paper.emissions(policy, delta) is not None
            assert paper.collisions(policy, delta) is not None
    assert paper.speed("perp", 20) == paper.SpeedStd(8.235, 1.588)
    assert paper.speed("osl", 50) == paper.OSL_RESULT == (6.764, 1.768)
    assert paper.emissions("pcp", 10) == paper.MeanStd(3.006, 0.044)
    assert paper.collisions("tarp", 100) == 6
    assert paper.speed("pcp", 30) is None and paper.emissions("osl", 20) is None
    assert paper.OPTIMAL_SPEED == 8.650


def test_by_trait_counts_collisions_and_averages_only_the_kept_rollouts():
    table = pd.concat(
        [
            tiny_rollouts([6.0, 7.0, 9.0, 5.0], [False, False, True, False]),
            tiny_rollouts([4.0, 4.0, 4.0, 4.0], [True] * 4, policy="osl"),
        ],
        ignore_index=True,
    )
    table["trait_mu"] = [-5.0, -5.0, 5.0, 5.0] * 2
    rows = by_trait(table)
    assert rows["policy"].tolist() == ["osl", "osl", "pcp", "pcp"]
    assert rows["trait_mu"].tolist() == [-5.0, 5.0, -5.0, 5.0]
    pcp = rows.loc[rows.policy == "pcp"].set_index("trait_mu")
    assert pcp.loc[-5.0, "avg_speed_mean"] == pytest.approx(6.5)
    assert pcp.loc[5.0, "avg_speed_mean"] == pytest.approx(5.0)  # the colliding 9.0 is out
    assert pcp["collisions"].tolist() == [0, 1] and pcp["n_rollouts"].tolist() == [2, 2]
    osl = rows.loc[rows.policy == "osl"]
    assert osl["collisions"].tolist() == [2, 2] and osl["avg_speed_mean"].isna().all()


def test_every_declared_metric_is_computed_stored_and_summarised():
    """A metric is declared once (``ROLLOUT_METRICS``): a rollout computes it, the rollouts
    table stores it, and the summary and its direction follow from the declaration."""
    from perp_cli.report.tables import HIGHER_IS_BETTER, summary_columns
    from perp_cli.sim.metrics import ROLLOUT_METRICS, rollout_metrics
    from perp_cli.store.table_schemas import ROLLOUTS

    computed = rollout_metrics(np.ones((3, 2)), np.ones(3), step_length=0.1, fuel_per_co2=0.3)
    stored = {column.name for column in ROLLOUTS.columns}
    for key, metric in ROLLOUT_METRICS.items():
        assert key in computed and key in stored and key in METRICS
        assert f"{key}_ci_high" in summary_columns()
        assert HIGHER_IS_BETTER[key] is metric.higher_is_better
        assert metric.label and metric.unit and metric.decimals >= 0 and metric.scale > 0


def test_importing_the_report_never_imports_the_simulator():
    # The report reads tables only: its metric declarations come from names.ROLLOUT_METRICS,
    # so no report module loads SUMO, gymnasium or the env (a fresh process, every module).
    import subprocess
    import sys

    code = (
        "import importlib, pkgutil, sys, perp_cli.report as r\n"
        "for m in pkgutil.iter_modules(r.__path__):\n"
        "    importlib.import_module(f'perp_cli.report.{m.name}')\n"
        "print(' '.join(sorted(m for m in ('libsumo', 'traci', 'gymnasium', 'perp_cli.sim', "
        "'pettingzoo') if m in sys.modules)))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == ""
